"""The studio's floor (host/floor.py): every actor's live view relayed onto one page.

The hub's channels in simulated time, then real servers on loopback: two "daemons" (a hub and
its server each, as a daemon serves them, with tokens the studio chose) and the floor relaying
both, read by a WebSocket client as the page would read it. The daemon behind a relay is found
again on a new port after a restart, and a request for an actor whose daemon is gone is answered
with the reason. The browser and real daemons: tests/host/test_liveview_browser.py."""

from __future__ import annotations

import json
import time
from typing import Any

import pytest
from websockets.sync.client import connect

from suitlink.host.floor import Floor, tag
from suitlink.host.studio import load_studio
from suitlink.host.web import WebHub, WebServer

ACTORS = [{"name": "alice", "id": 1, "offset": [0.0, 0.0]},
          {"name": "bob", "id": 2, "offset": [1.5, 0.0]}]


def test_tag_appends_the_actor_last_so_it_wins() -> None:
    text = tag('{"t":"status","actor":"suit","n":1}', "bob")
    assert json.loads(text) == {"t": "status", "actor": "bob", "n": 1}
    with pytest.raises(ValueError, match="not a JSON object"):
        tag("[1, 2]", "bob")


def test_a_floor_hub_keeps_each_actors_newest_pose_and_paces_each_on_its_own() -> None:
    hub = WebHub("T", max_pose_hz=10, actors=ACTORS)
    page = hub.connect()
    assert page is not None
    msgs, _ = hub.due(page, 0.0)
    assert json.loads(msgs[0])["actors"] == ACTORS
    for k in range(5):  # alice sends five poses, bob one, within one pose period
        hub.publish_pose(tag(json.dumps({"t": "pose", "seq": k}), "alice"), "alice")
    hub.publish_pose(tag(json.dumps({"t": "pose", "seq": 100}), "bob"), "bob")
    got = [json.loads(m) for m in hub.due(page, 1.0)[0]]
    assert {(m["actor"], m["seq"]) for m in got} == {("alice", 4), ("bob", 100)}
    hub.publish_pose(tag(json.dumps({"t": "pose", "seq": 5}), "alice"), "alice")
    msgs, wait = hub.due(page, 1.05)  # alice's next pose waits for her own period only
    assert msgs == [] and wait == pytest.approx(0.05)
    assert [json.loads(m)["seq"] for m in hub.due(page, 1.1)[0]] == [5]
    assert hub.stats()["poses_dropped"] == 4


def test_a_floor_request_names_a_known_actor() -> None:
    hub = WebHub("T", actors=ACTORS)
    page = hub.connect()
    assert page is not None
    refusal = hub.receive(page, json.dumps({"id": 1, "command": "status"}))
    assert refusal is not None and "which actor" in json.loads(refusal)["error"]
    refusal = hub.receive(page, json.dumps({"id": 2, "command": "status", "actor": "carol"}))
    assert refusal is not None and "alice" in json.loads(refusal)["error"]
    assert hub.receive(page, json.dumps({"id": 3, "command": "status", "actor": "bob"})) is None
    assert hub.take_requests("alice") == []
    (req,) = hub.take_requests("bob")
    assert req.actor == "bob" and not req.authorised


class FakeDaemon:
    """What a daemon serves for its live view (its hub and server), at a movable address."""

    def __init__(self, token: str) -> None:
        self.token = token
        self.hub = WebHub(token)
        self.server: WebServer | None = WebServer(self.hub, "127.0.0.1", 0)

    def address(self) -> str | None:
        return None if self.server is None else f"127.0.0.1:{self.server.port}"

    def restart(self) -> None:
        assert self.server is not None
        self.server.close()
        self.hub = WebHub(self.token)
        self.server = WebServer(self.hub, "127.0.0.1", 0)

    def stop(self) -> None:
        if self.server is not None:
            self.server.close()
            self.server = None


def _until(ws: Any, cond: Any, timeout: float = 10.0) -> dict[str, Any]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            msg = json.loads(ws.recv(timeout=0.2))
        except TimeoutError:
            continue
        if cond(msg):
            return msg  # type: ignore[no-any-return]
    raise AssertionError("the floor never sent what was expected")


@pytest.mark.realtime
def test_the_floor_relays_every_actor_and_their_requests() -> None:
    alice, bob = FakeDaemon("alice-token"), FakeDaemon("bob-token")
    floor = Floor("127.0.0.1", 0, [("alice", 1, (0.0, 0.0), alice.address, alice.token),
                                   ("bob", 2, (1.5, 0.0), bob.address, bob.token)])
    port = floor.server.port
    try:
        with connect(f"ws://127.0.0.1:{port}/ws", origin=f"http://127.0.0.1:{port}",  # type: ignore[arg-type]
                     proxy=None) as ws:
            hello = json.loads(ws.recv(timeout=5))
            assert hello["t"] == "hello" and [a["name"] for a in hello["actors"]] == \
                ["alice", "bob"] and hello["actors"][1]["offset"] == [1.5, 0.0]

            def publish(seq: int) -> None:
                alice.hub.publish_pose(json.dumps({"t": "pose", "seq": seq}))
                bob.hub.publish_pose(json.dumps({"t": "pose", "seq": 1000 + seq}))
                bob.hub.publish_status(json.dumps({"t": "status", "actor": "suit", "n": seq}))

            seen: dict[str, dict[str, Any]] = {}
            end = time.monotonic() + 10
            seq = 0
            while len(seen) < 3 and time.monotonic() < end:  # until the relays are connected
                seq += 1
                publish(seq)
                try:
                    m = json.loads(ws.recv(timeout=0.1))
                except TimeoutError:
                    continue
                seen[f"{m['t']} {m.get('actor')}"] = m
            assert set(seen) == {"pose alice", "pose bob", "status bob"}, seen
            assert seen["pose bob"]["seq"] >= 1000 and seen["pose alice"]["seq"] < 1000
            assert seen["status bob"]["actor"] == "bob"  # the floor's name, not the daemon's

            # a state-changing request with the floor's token reaches bob's daemon with bob's
            ws.send(json.dumps({"id": 7, "command": "calibrate npose 3", "actor": "bob",
                                "token": floor.hub.token}))
            end = time.monotonic() + 5
            while not (reqs := bob.hub.take_requests()) and time.monotonic() < end:
                time.sleep(0.02)
            (req,) = reqs
            assert req.line == "calibrate npose 3" and req.authorised
            assert alice.hub.take_requests() == []
            bob.hub.answer(req, {"ok": True, "command": req.line, "reply": "counting down"})
            reply = _until(ws, lambda m: m["t"] == "reply")
            assert reply == {"t": "reply", "id": 7, "ok": True, "command": "calibrate npose 3",
                             "reply": "counting down", "actor": "bob"}
            # without the floor's token it is refused by the floor, never forwarded
            ws.send(json.dumps({"id": 8, "command": "heading-reset", "actor": "alice"}))
            reply = _until(ws, lambda m: m["t"] == "reply")
            assert reply["id"] == 8 and not reply["ok"] and "token" in reply["error"]

            # bob's daemon restarts on another port: the relay finds it there
            old = bob.address()
            bob.restart()
            assert bob.address() != old
            end = time.monotonic() + 10
            while time.monotonic() < end:
                bob.hub.publish_pose(json.dumps({"t": "pose", "seq": 5000}))
                try:
                    m = json.loads(ws.recv(timeout=0.1))
                except TimeoutError:
                    continue
                if m.get("actor") == "bob" and m.get("seq") == 5000:
                    break
            else:
                raise AssertionError("bob's restarted daemon was never relayed")

            # alice's daemon is gone: her request is answered with the reason
            alice.stop()
            time.sleep(0.3)
            ws.send(json.dumps({"id": 9, "command": "status", "actor": "alice"}))
            reply = _until(ws, lambda m: m["t"] == "reply" and m["id"] == 9)
            assert not reply["ok"] and reply["actor"] == "alice" and "alice" in reply["error"]
        stats = floor.stats()
        assert stats["relays"]["bob"]["connects"] == 2
    finally:
        floor.close()
        alice.stop()
        bob.stop()


def test_the_studio_file_places_actors_and_serves_their_pages_on_loopback(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "studio.toml"
    path.write_text('[studio]\nweb = "0.0.0.0:8760"\n'
                    '[[suit]]\nactor = "alice"\nurl = "tcp://10.0.0.5:7000"\n'
                    '[[suit]]\nactor = "bob"\nurl = "tcp://10.0.0.6:7000"\nfloor = [0, 3.0]\n')
    _, suits = load_studio(path)
    assert [s.floor for s in suits] == [(0.0, 0.0), (0.0, 3.0)]
    # the floor has the studio's address; each daemon serves loopback only, for the floor
    assert all(s.settings["web"] == "127.0.0.1:0" for s in suits)
    path.write_text('[[suit]]\nactor = "alice"\nurl = "tcp://10.0.0.5:7000"\nfloor = "left"\n')
    with pytest.raises(ValueError, match=r"alice.*floor must be \[east, north\]"):
        load_studio(path)
