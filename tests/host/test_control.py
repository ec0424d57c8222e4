"""The control socket, over a real loopback TCP connection, with the daemon in simulated time."""

from __future__ import annotations

import json
import socket

import numpy as np
import pytest

from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.sim import SimulatedCable
from suitlink.fusion.calibration import heading_of
from suitlink.host.control import ControlServer
from suitlink.host.daemon import Daemon, DaemonConfig
from support.hosting import run_simulated


def ask(client: socket.socket, daemon: Daemon, cable: SimulatedCable, clock: list[float],
        line: str) -> str:
    client.sendall(line.encode() + b"\n")
    buf = b""
    for _ in range(200):  # a bounded number of simulated steps, never a sleep
        run_simulated(daemon, cable, clock, 0.005, start=clock[0])
        try:
            buf += client.recv(65536)
        except BlockingIOError:
            continue
        if buf.endswith(b"\n"):
            return buf.decode().strip()
    raise AssertionError(f"no reply to {line!r}")


def test_commands_over_the_control_socket() -> None:
    router = Router(lambda r: build_script("npose:3,turn:4,npose:20", r), RouterConfig(rate_hz=100))
    cable = SimulatedCable(router)
    clock = [0.0]
    daemon = Daemon(DaemonConfig("mem://suit", control=("127.0.0.1", 0)), clock=lambda: clock[0],
                    link_factory=cable.factory)
    assert daemon.control is not None
    client = socket.create_connection(daemon.control.address)
    client.setblocking(False)
    run_simulated(daemon, cable, clock, 2.5)
    status = json.loads(ask(client, daemon, cable, clock, "status"))
    assert status["state"] == "streaming" and status["sensors"] == ["ok"] * 17
    assert "error" in json.loads(ask(client, daemon, cable, clock, "fly"))
    reply = json.loads(ask(client, daemon, cable, clock, "calibrate gyro 500"))
    assert "started" in reply["ok"]
    run_simulated(daemon, cable, clock, 1.0, start=clock[0])
    cal = json.loads(ask(client, daemon, cable, clock, "status"))["calibration"]
    assert cal["state"] == "done" and cal["ok_mask"] == (1 << 17) - 1  # standing still
    # the turn leaves the body facing another way; a heading reset brings it back to north
    run_simulated(daemon, cable, clock, 5.0, start=clock[0])
    assert json.loads(ask(client, daemon, cable, clock, "heading-reset"))["ok"]
    run_simulated(daemon, cable, clock, 0.2, start=clock[0])
    pelvis = daemon.last_pose.q_global[0] if daemon.last_pose else None
    assert pelvis is not None and abs(np.degrees(heading_of(pelvis)) - 90) < 2.0
    metrics = ask(client, daemon, cable, clock, "metrics")
    assert "suitlink_streaming 1" in metrics and "suitlink_frames_total" in metrics
    assert "error" in json.loads(ask(client, daemon, cable, clock, "calibrate gyro 5"))
    client.close()
    daemon.close()


def test_control_is_loopback_only_unless_allowed() -> None:
    with pytest.raises(ValueError, match="only loopback"):
        ControlServer("0.0.0.0", 0, lambda s: s)


def test_t_pose_calibration() -> None:
    # The calibration itself, fed the sensors' true orientations (as ORIENTATION_FRAMEs):
    # calibrated in the T-pose, the body must read as an N-pose once the arms are down.
    from suitlink.emulator.router import default_device_info
    from suitlink.emulator.sensors import Suit
    from suitlink.fusion import quaternion as qt
    from suitlink.host.pipeline import Pipeline
    from suitlink.protocol import OrientationFrame

    suit = Suit(build_script("tpose:6,npose:4", 100.0), seed=2)
    pipe = Pipeline(auto_calibrate_s=1e9)
    pipe.configure(default_device_info(100))

    def push(k: int):  # type: ignore[no-untyped-def]
        q = np.round(suit.q_sensor[k] * (1 << 30)).astype(np.int64)
        return pipe.push(OrientationFrame.from_slots(q), k, k * 10_000, None, 0.0)

    for k in range(300):
        push(k)
    pipe.request_calibration("tpose")
    for k in range(300, 950):
        pose = push(k)
    assert pose is not None and pose.calibrated
    rel = qt.mul(qt.conj(pose.q_global[0]), pose.q_global)
    assert np.degrees(qt.angle_between(rel, np.array([1.0, 0, 0, 0]))).max() < 0.5
    with pytest.raises(ValueError, match="unknown pose"):
        pipe.request_calibration("ipose")


def test_suitlink_ctl_talks_to_a_running_daemon() -> None:
    import signal
    import subprocess
    import sys

    emu = subprocess.Popen([sys.executable, "-m", "suitlink", "emulate", "--pty"],
                           stdout=subprocess.PIPE, text=True)
    assert emu.stdout is not None
    path = emu.stdout.readline().split(": ", 1)[1].strip()
    host = subprocess.Popen([sys.executable, "-m", "suitlink", "host", path, "--control",
                             "127.0.0.1:0", "--status-every", "0", "--duration", "30"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert host.stderr is not None
        address = host.stderr.readline().split(": ", 1)[1].strip()
        replies = []
        for words in (["status"], ["calibrate", "npose"], ["fly"]):
            r = subprocess.run([sys.executable, "-m", "suitlink", "ctl", address, *words],
                               capture_output=True, text=True, timeout=30, check=False)
            assert r.stdout, (words, r.returncode, r.stderr, address)
            replies.append((r.returncode, json.loads(r.stdout)))
        assert replies[0][0] == 0 and "state" in replies[0][1]
        assert replies[1][0] == 0 and "npose" in replies[1][1]["ok"]
        assert replies[2][0] == 1 and "unknown command" in replies[2][1]["error"]
    finally:
        host.send_signal(signal.SIGTERM)
        host.communicate(timeout=30)
        emu.send_signal(signal.SIGTERM)
        emu.communicate(timeout=30)
