"""Several suits under `suitlink studio`: the studio file's checks, the supervisor's restarts in
simulated time (fake processes), and real daemons on real ptys where one is killed and the
other streams on undisturbed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from suitlink.host.studio import BACKOFF_MIN_S, Studio, StudioError, Suit, load_studio


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "studio.toml"
    p.write_text(text)
    return p


def test_a_studio_file_gives_each_suit_its_settings_and_its_actors_places(tmp_path) -> None:  # type: ignore[no-untyped-def]
    studio, suits = load_studio(_write(tmp_path, """
[studio]
status_every = 2
rate = 120
record_dir = "takes"
lsl = true

[[suit]]
actor = "alice"
url = "/dev/ttyACM0"
udp = ["127.0.0.1:9763"]

[[suit]]
actor = "bob"
url = "socket://127.0.0.1:5760"
rate = 60
lsl = false
"""))
    assert studio["status_every"] == 2
    a, b = suits
    assert (a.actor, a.ident, b.ident) == ("alice", 1, 2)
    assert a.settings == {"rate": 120, "record_dir": str(Path("takes") / "alice"),
                          "lsl": "alice", "url": "/dev/ttyACM0", "udp": ["127.0.0.1:9763"],
                          "actor": "alice", "actor_id": 1}
    assert b.settings["rate"] == 60 and "lsl" not in b.settings
    assert b.settings["record_dir"] == str(Path("takes") / "bob")


@pytest.mark.parametrize(("text", "why"), [
    ("[[suit]]\nurl = 'x'\n", "actor must be"),
    ("[[suit]]\nactor = 'a b'\nurl = 'x'\n", "actor must be"),
    ("[[suit]]\nactor = 'a'\n", "no url"),
    ("[[suit]]\nactor = 'a'\nurl = 'x'\n[[suit]]\nactor = 'a'\nurl = 'y'\n", "there twice"),
    ("[[suit]]\nactor = 'a'\nurl = 'x'\nflavour = 1\n", "unknown key 'flavour'"),
    ("[[suit]]\nactor = 'a'\nurl = 'x'\nactor_id = 3\n", "unknown key 'actor_id'"),
    ("[studio]\nflavour = 1\n[[suit]]\nactor = 'a'\nurl = 'x'\n", "unknown key 'flavour'"),
    ("[studio]\nrate = 100\n", r"no \[\[suit\]\]"),
    ("[room]\n", "unknown table"),
    ("this is not toml", "studio.toml"),
])
def test_a_bad_studio_file_is_refused_naming_the_suit_and_key(tmp_path, text, why) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(StudioError, match=why):
        load_studio(_write(tmp_path, text))


class FakeProcess:
    def __init__(self) -> None:
        self.code: int | None = None
        self.pid = 4242

    def poll(self) -> int | None:
        return self.code

    def terminate(self) -> None:
        self.code = -15

    def wait(self, timeout: float | None = None) -> int:
        return self.code or 0


def test_a_failing_daemon_is_restarted_alone_with_a_growing_pause(tmp_path) -> None:  # type: ignore[no-untyped-def]
    clock = [0.0]
    started: list[str] = []

    def start(suit: Suit, config: Path) -> FakeProcess:
        started.append(suit.actor)
        assert config.read_text().startswith("url = ")
        return FakeProcess()
    suits = [Suit("alice", 0, {"url": "a"}), Suit("bob", 1, {"url": "b"})]
    studio = Studio(suits, tmp_path, start=start, clock=lambda: clock[0], cores=[0, 1])
    assert studio.poll() == ["alice: daemon started", "bob: daemon started"]
    assert [s.core for s in suits] == [0, 1]
    assert suits[0].settings["control"] == f"unix:{tmp_path / 'alice.sock'}"
    (tmp_path / "alice.log").write_text("suitlink host: the router went away\n")
    pauses = []
    for _ in range(4):  # alice keeps failing at once: 1, 2, 4, 8 s before each new start
        suits[0].process.code = 1
        said = studio.poll()
        assert said and "alice: daemon exited with 1: suitlink host: the router went away" \
            in said[0]
        t_fail = clock[0]
        while suits[0].process is None:
            clock[0] += 0.25
            studio.poll()
        pauses.append(clock[0] - t_fail)
    assert pauses == [1.0, 2.0, 4.0, 8.0]
    assert started.count("bob") == 1 and suits[1].restarts == 0  # bob never noticed
    assert suits[0].restarts == 4
    clock[0] += 11 * BACKOFF_MIN_S  # alice then ran well for a while: the pause starts over
    studio.poll()
    suits[0].process.code = 1
    studio.poll()
    assert suits[0].next_start - clock[0] == BACKOFF_MIN_S
    studio.stop()
    assert all(s.process is None for s in suits)


def _suitlink(*args: str, **kw: object) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "suitlink", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)  # type: ignore[call-overload]


@pytest.mark.realtime
def test_one_suit_killed_the_other_streams_on_and_the_first_comes_back(tmp_path) -> None:  # type: ignore[no-untyped-def]
    emus = [_suitlink("emulate", "--motion", m, "--duration", "40") for m in ("walk", "squat:40")]
    paths = []
    for e in emus:
        assert e.stdout is not None
        paths.append(e.stdout.readline().split(": ", 1)[1].strip())
    studio_file = _write(tmp_path, f"""
[studio]
status_every = 1
calibration = "none"

[[suit]]
actor = "alice"
url = "{paths[0]}"

[[suit]]
actor = "bob"
url = "{paths[1]}"
""")
    run = tmp_path / "run"
    studio = _suitlink("studio", str(studio_file), "--duration", "8", "--run-dir", str(run),
                       "--stats-json", str(tmp_path / "studio.json"))
    try:
        pid_file = run / "alice.pid"
        end = time.monotonic() + 20
        while not pid_file.exists() and time.monotonic() < end:
            time.sleep(0.1)
        time.sleep(3.0)
        os.kill(int(pid_file.read_text()), signal.SIGKILL)  # alice's daemon dies
        out, err = studio.communicate(timeout=60)
    finally:
        for e in emus:
            e.send_signal(signal.SIGTERM)
            e.communicate(timeout=30)
    assert studio.returncode == 0, err
    final = json.loads((tmp_path / "studio.json").read_text())["suits"]
    alice, bob = final["alice"], final["bob"]
    assert alice["restarts"] == 1 and "exit -9" in alice["exits"][0]
    assert alice["control"] == str(run / "alice.sock")  # where to reach each daemon
    assert alice["status"]["state"] == "streaming"  # back, on the same router
    assert bob["restarts"] == 0 and bob["status"]["link_losses"] == 0
    assert bob["status"]["decoder"]["seq_lost"] == 0 and bob["status"]["frames"] > 450
    assert "alice: daemon exited with -9" in err and "the other suits go on" in err
    assert any(line.split()[1:3] == ["bob", "streaming"] for line in out.splitlines()
               if len(line.split()) > 2)


def test_the_actor_is_in_the_metrics_and_the_datagrams() -> None:
    import numpy as np

    from suitlink.host import mxtp, native
    from suitlink.host.status import prometheus

    st = {"state": "streaming", "frames": 5, "poses": 5, "poses_skipped": 0, "connects": 1,
          "link_losses": 0, "open_failures": 0, "missing_samples": 0,
          "invalid_samples_total": 0, "frames_refused": 0, "device_info_refused_total": 0,
          "detached": [], "health": None, "latency": {"p99_us": 1500.0},
          "decoder": {"seq_lost": 0, "crc_errors": 0, "malformed": 0},
          "outputs": [{"format": "native", "sent": 3, "send_errors": 0}], "actor": "bob"}
    lines = prometheus(st).splitlines()
    assert 'suitlink_streaming{actor="bob"} 1' in lines
    assert 'suitlink_datagrams_sent_total{actor="bob",format="native"} 3' in lines
    assert 'suitlink_latency_us{actor="bob",quantile="p99_us"} 1500.0' in lines
    q = np.tile([1.0, 0, 0, 0], (23, 1))
    one = native.encode(7, 1, 2, 0, np.zeros(3), q)
    two = native.encode(7, 1, 2, 0, np.zeros(3), q, actor=2)
    assert (one[4], two[4], two[6], two[7]) == (1, 2, 23, 2)  # actor 0 stays version 1
    assert native.decode(one).actor == 0 and native.decode(two).actor == 2
    with pytest.raises(ValueError, match=r"0\.\.255"):
        native.encode(7, 1, 2, 0, np.zeros(3), q, actor=256)
    from suitlink.host.pipeline import Pose

    pose = Pose(1, 1000, None, 0.0, q, q, np.zeros(3), True, False, np.ones(17, bool),
                np.zeros(17, np.uint8))
    from suitlink.fusion.skeleton import BodyModel

    head, _, _ = mxtp.decode(mxtp.encode(pose, 1, 0, BodyModel.from_height(1.75), actor=3))
    assert head["character"] == 3


@pytest.mark.realtime
def test_the_demo_runs_several_suits_each_with_its_actor() -> None:
    r = subprocess.run([sys.executable, "-m", "suitlink", "demo", "--suits", "2", "--duration",
                        "6", "--web", "none"], capture_output=True, text=True, timeout=90,
                       check=False)
    assert r.returncode == 0, r.stderr
    final = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(final["suits"]) == {"actor1", "actor2"}
    for actor, entry in final["suits"].items():
        st = entry["status"]
        assert st["actor"] == actor and st["actor_id"] == entry["id"]
        assert entry["live_view"] is None  # --web none: no page, and the studio says so
        assert st["state"] == "streaming" and st["decoder"]["seq_lost"] == 0
    assert final["udp"]["received"] > 100 and final["udp"]["invalid"] == 0
    assert final["udp"]["lost"] == 0  # two actors on one port: each counted on its own
