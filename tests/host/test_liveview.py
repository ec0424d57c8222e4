"""The live view's server: the hub in simulated time (what each page is sent, how often, what is
dropped for a slow page, which requests are refused), the real server on loopback (the page's
files, the WebSocket with its Origin and Host checks), and the daemon serving both."""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.runner import motion_source, serve
from suitlink.host.daemon import Daemon, DaemonConfig
from suitlink.host.web import STATIC_DIR, WebHub, WebServer
from suitlink.transport import PtyEndpoint

TOKEN = "t0ken"


def _pose(n: int) -> str:
    return json.dumps({"t": "pose", "seq": n})


def _two_pages(hub: WebHub) -> tuple[int, int]:
    """Two pages connected, their hello taken."""
    a, b = hub.connect(), hub.connect()
    assert a is not None and b is not None
    hub.due(a, 0)
    hub.due(b, 0)
    return a, b


def _kinds(msgs: list[str]) -> list[str]:
    return [json.loads(m)["t"] for m in msgs]


# -- the hub, in simulated time ---------------------------------------------------------------

def test_a_page_gets_hello_first_then_the_newest_pose_at_most_at_the_rate() -> None:
    hub = WebHub(TOKEN, max_pose_hz=60)
    c = hub.connect()
    assert c is not None
    msgs, _ = hub.due(c, 0.0)
    hello = json.loads(msgs[0])
    assert hello["t"] == "hello" and len(hello["segments"]) == 23 and len(hello["parents"]) == 23
    assert len(hello["sensors"]) == 17 and hello["schema"] == 1
    t = 0.0
    sent = []
    for k in range(1000):  # 1000 poses a second for a second
        t = k / 1000
        hub.publish_pose(_pose(k))
        msgs, wait = hub.due(c, t)
        sent += [json.loads(m)["seq"] for m in msgs]
        assert wait <= 1 / 60
    assert 59 <= len(sent) <= 61  # the page's rate, not the daemon's
    assert sent == sorted(sent) and sent[-1] >= 983  # always the newest
    st = hub.stats()
    assert st["poses_sent"] == len(sent) and st["poses_sent"] + st["poses_dropped"] <= 1000


def test_a_slow_page_gets_the_newest_pose_not_a_queue() -> None:
    hub = WebHub(TOKEN, max_pose_hz=120)
    fast, slow = hub.connect(), hub.connect()
    assert fast is not None and slow is not None
    hub.due(fast, 0.0)
    hub.due(slow, 0.0)
    for k in range(500):  # the slow page is busy for half a second
        hub.publish_pose(_pose(k))
        hub.due(fast, k / 1000)
    msgs, _ = hub.due(slow, 0.5)
    assert _kinds(msgs) == ["pose"] and json.loads(msgs[0])["seq"] == 499
    assert hub.stats()["poses_dropped"] >= 498  # counted, never held


def test_status_is_coalesced_and_replies_reach_only_their_page() -> None:
    hub = WebHub(TOKEN)
    a, b = _two_pages(hub)
    for k in range(5):
        hub.publish_status(json.dumps({"t": "status", "k": k}))
    msgs, _ = hub.due(a, 1.0)
    assert [json.loads(m).get("k") for m in msgs] == [4]
    assert hub.receive(a, json.dumps({"id": 7, "command": "status"})) is None
    (req,) = hub.take_requests()
    assert (req.client, req.ident, req.line, req.authorised) == (a, 7, "status", False)
    hub.answer(req, {"ok": True, "reply": "fine"})
    got_a, _ = hub.due(a, 1.1)
    got_b, _ = hub.due(b, 1.1)
    assert _kinds(got_a) == ["reply"] and json.loads(got_a[0])["id"] == 7
    assert _kinds(got_b) == ["status"]


@pytest.mark.parametrize(("text", "why"), [
    ("not json", "not JSON"),
    ("[1, 2]", "expected"),
    ('{"id": 1}', "expected"),
    ('{"id": 1, "command": "launch rockets"}', "launch"),
    ('{"id": 1, "command": "calibrate npose"}', "needs the page's token"),
    ('{"id": 1, "command": "heading-reset", "token": "guess"}', "needs the page's token"),
    ('{"id": 1, "command": "status", "pad": "' + "x" * 5000 + '"}', "at most"),
])
def test_requests_that_are_refused_say_why(text: str, why: str) -> None:
    hub = WebHub(TOKEN)
    c = hub.connect()
    assert c is not None
    refusal = hub.receive(c, text)
    assert refusal is not None
    r = json.loads(refusal)
    assert r["t"] == "reply" and r["ok"] is False and why in r["error"]
    assert hub.take_requests() == []


def test_a_state_changing_request_with_the_token_goes_to_the_daemon() -> None:
    hub = WebHub(TOKEN)
    c = hub.connect()
    assert c is not None
    assert hub.receive(c, json.dumps({"id": 2, "command": "calibrate npose 3",
                                      "token": TOKEN})) is None
    (req,) = hub.take_requests()
    assert req.authorised and req.line == "calibrate npose 3"


def test_pages_and_requests_are_bounded() -> None:
    hub = WebHub(TOKEN, max_clients=2, max_pending=3)
    a = hub.connect()
    assert a is not None and hub.connect() is not None and hub.connect() is None
    assert hub.stats()["refused_clients"] == 1
    for k in range(3):
        assert hub.receive(a, json.dumps({"id": k, "command": "help"})) is None
    refusal = hub.receive(a, json.dumps({"id": 9, "command": "help"}))
    assert refusal is not None and "busy" in refusal


# -- the real server on loopback --------------------------------------------------------------

@pytest.fixture
def server():  # type: ignore[no-untyped-def]
    s = WebServer(WebHub(TOKEN), "127.0.0.1", 0)
    yield s
    s.close()


def _get(url: str, host: str | None = None) -> tuple[int, dict[str, str], bytes]:
    req = urllib.request.Request(url, headers={"Host": host} if host else {})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


def test_the_page_and_its_files_are_served_and_nothing_else(server) -> None:  # type: ignore[no-untyped-def]
    base = f"http://127.0.0.1:{server.port}"
    code, headers, body = _get(base + "/")
    assert code == 200 and b"<canvas id=\"view\"" in body
    assert "frame-ancestors 'none'" in headers["Content-Security-Policy"]
    assert headers["X-Frame-Options"] == "DENY"
    code, headers, body = _get(base + "/vendor/three.module.js")
    assert code == 200 and headers["Content-Type"].startswith("text/javascript")
    assert body == (STATIC_DIR / "vendor" / "three.module.js").read_bytes()
    code, _, body = _get(base + "/vendor/three.core.js")  # what three.module.js imports
    assert code == 200 and b"REVISION" in body
    assert _get(base + "/../daemon.py")[0] == 404
    assert _get(base + "/nothing.js")[0] == 404
    # a DNS-rebound name pointing at loopback is not this server
    assert _get(base + "/", host=f"evil.example:{server.port}")[0] == 403
    assert server.url.endswith(f"#token={TOKEN}")


def test_the_socket_is_for_the_pages_own_origin_only(server) -> None:  # type: ignore[no-untyped-def]
    url = f"ws://127.0.0.1:{server.port}/ws"
    with connect(url, origin=f"http://127.0.0.1:{server.port}") as ws:  # type: ignore[arg-type]
        assert json.loads(ws.recv(timeout=5))["t"] == "hello"
        server.hub.publish_pose(_pose(1))
        assert json.loads(ws.recv(timeout=5))["seq"] == 1
        ws.send(json.dumps({"id": 3, "command": "calibrate npose"}))  # no token
        r = json.loads(ws.recv(timeout=5))
        assert r["t"] == "reply" and not r["ok"] and "token" in r["error"]
    for origin in ("http://evil.example", "null", None):
        with pytest.raises(InvalidStatus) as e:
            connect(url, origin=origin, open_timeout=5)  # type: ignore[arg-type]
        assert e.value.response.status_code == 403
    assert server.refused_http >= 3


# -- the daemon serving it, against the emulator on a pty ---------------------------------------

@pytest.mark.realtime
def test_the_daemon_streams_poses_and_status_and_carries_out_a_pages_request() -> None:
    endpoint = PtyEndpoint()
    stop = threading.Event()
    router = Router(motion_source("npose:3,walk:10"), RouterConfig())
    emu = threading.Thread(target=serve, args=(router, endpoint), kwargs={"stop": stop},
                           daemon=True)
    emu.start()
    daemon = Daemon(DaemonConfig(endpoint.path, web=("127.0.0.1", 0), calibration_file=None))
    assert daemon.web is not None
    got: list[dict] = []  # type: ignore[type-arg]
    token = daemon.web.hub.token
    port = daemon.web.port

    def page() -> None:
        with connect(f"ws://127.0.0.1:{port}/ws", origin=f"http://127.0.0.1:{port}") as ws:  # type: ignore[arg-type]
            asked = False
            end = time.monotonic() + 6
            while time.monotonic() < end:
                try:
                    msg = json.loads(ws.recv(timeout=0.2))
                except TimeoutError:
                    continue
                got.append(msg)
                if msg["t"] == "pose" and not asked:
                    asked = True
                    ws.send(json.dumps({"id": 1, "command": "calibrate npose 0",
                                        "token": token}))
                if any(m["t"] == "reply" for m in got) and \
                        sum(m["t"] == "pose" for m in got) > 30:
                    return
    t = threading.Thread(target=page)
    t.start()
    t0 = time.monotonic()
    try:
        while t.is_alive() and time.monotonic() - t0 < 10:
            daemon.step(time.monotonic() - t0, read_timeout_s=0.002)
    finally:
        t.join(timeout=5)
        status = daemon.status()
        daemon.close()
        stop.set()
        emu.join(timeout=5)
        endpoint.close()
    poses = [m for m in got if m["t"] == "pose"]
    assert len(poses) > 20 and len(poses[-1]["joints"]) == 23 and len(poses[-1]["present"]) == 17
    assert any(m["t"] == "status" and m["state"] == "streaming" for m in got)
    (reply,) = [m for m in got if m["t"] == "reply"]
    assert reply["ok"] and reply["id"] == 1 and reply["command"] == "calibrate npose 0"
    assert status["web"]["refused_http"] == 0 and status["web"]["bad_requests"] == 0


# -- the page's own logic, under Node ---------------------------------------------------------

@pytest.mark.skipif(shutil.which("node") is None, reason="Node.js is not installed: the page's "
                    "state tests need it (apt-get install nodejs)")
def test_the_pages_state_logic_under_node() -> None:
    tests = Path(__file__).resolve().parents[1] / "web"
    run = subprocess.run(["node", "--test", *map(str, sorted(tests.glob("*.test.mjs")))],
                         capture_output=True, text=True, timeout=120, check=False)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "# fail 0" in run.stdout and "# pass 0" not in run.stdout


def test_a_pose_is_encoded_on_a_pages_thread_once_for_all_pages() -> None:
    hub = WebHub(TOKEN)
    a, b = _two_pages(hub)
    calls = []

    def encode() -> str:
        calls.append(1)
        return _pose(5)
    hub.publish_pose(encode)
    assert calls == []  # the publisher did not encode
    (m1,), _ = hub.due(a, 1.0)
    (m2,), _ = hub.due(b, 1.0)
    assert m1 == m2 == _pose(5) and calls == [1]


def test_the_emulators_truth_rides_with_the_next_pose() -> None:
    hub = WebHub(TOKEN, max_pose_hz=100)
    c = hub.connect()
    assert c is not None
    hub.due(c, 0)
    hub.publish_truth(lambda: json.dumps({"t": "truth", "seq": 1}))
    assert hub.due(c, 0.5)[0] == []  # no pose yet: nothing to go with
    hub.publish_pose(_pose(1))
    msgs, _ = hub.due(c, 1.0)
    assert _kinds(msgs) == ["pose", "truth"]
    hub.publish_pose(_pose(2))
    msgs, _ = hub.due(c, 2.0)
    assert _kinds(msgs) == ["pose"]  # the same truth is not sent twice


def test_the_truth_is_drawn_in_the_poses_frame_at_its_pelvis() -> None:
    import numpy as np

    from suitlink.fusion.quaternion import from_axis_angle
    from suitlink.fusion.skeleton import BodyModel, forward_kinematics
    from suitlink.host.pipeline import Pose
    from suitlink.host.web import truth_message

    model = BodyModel.from_height(1.75)
    q = np.tile([1.0, 0, 0, 0], (23, 1))
    world = from_axis_angle([0, 0, 1], np.pi / 2)  # the heading reset turned the world 90°
    pose = Pose(1, 0, None, 0.0, q, q, np.array([1.0, 2.0, 0.9]), True, False,
                np.ones(17, bool), np.zeros(17, np.uint8), world=world)
    msg = json.loads(truth_message(1, 0, q, pose, model))
    joints = np.array(msg["joints"])
    np.testing.assert_allclose(joints[0], [1.0, 2.0, 0.9])
    want = forward_kinematics(np.tile(world, (23, 1)), model, pose.root_m)
    np.testing.assert_allclose(joints, want, atol=1e-4)


def test_a_page_may_ask_for_fewer_poses_but_not_more() -> None:
    hub = WebHub(TOKEN, max_pose_hz=100)
    slow, greedy = hub.connect(max_pose_hz=10), hub.connect(max_pose_hz=1000)
    assert slow is not None and greedy is not None
    sent = {slow: 0, greedy: 0}
    for k in range(1000):  # 1 s of poses at 1 kHz
        hub.publish_pose(_pose(k))
        for c in sent:
            msgs, _ = hub.due(c, k / 1000)
            sent[c] += _kinds(msgs).count("pose")
    assert sent[slow] == 10 and sent[greedy] in (99, 100)  # the hub's own pace (float steps)


def test_a_bad_page_rate_is_refused_with_the_reason(server) -> None:  # type: ignore[no-untyped-def]
    url = f"ws://127.0.0.1:{server.port}/ws?max_pose_hz=fast"
    with pytest.raises(InvalidStatus) as e:
        connect(url, origin=f"http://127.0.0.1:{server.port}", open_timeout=5)  # type: ignore[arg-type]
    assert e.value.response.status_code == 400
    assert b"max_pose_hz='fast'" in e.value.response.body
