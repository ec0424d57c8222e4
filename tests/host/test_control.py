"""The control socket, over real loopback TCP and Unix connections, with the daemon in simulated
time: commands, the token for commands that change state, and what a hostile local client or a
web page can try (floods of connections, HTTP, idle connections, long lines, bad bytes)."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import numpy as np
import pytest

from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.sim import SimulatedCable
from suitlink.fusion.calibration import heading_of
from suitlink.host.control import ControlServer, looks_like_http, read_token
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
    # a command that changes state needs the token first; reading does not
    refused = json.loads(ask(client, daemon, cable, clock, "calibrate gyro 500"))
    assert "auth TOKEN" in refused["error"]
    assert "wrong token" in json.loads(ask(client, daemon, cable, clock, "auth 1234"))["error"]
    token_file = daemon.control.token_file
    assert token_file is not None and token_file.stat().st_mode & 0o777 == 0o600
    token = read_token(token_file)
    assert json.loads(ask(client, daemon, cable, clock, f"auth {token}"))["ok"] == "authorised"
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
    # every series carries the actor (a studio scrapes several daemons)
    assert 'suitlink_streaming{actor="suit"} 1' in metrics
    assert 'suitlink_frames_total{actor="suit"}' in metrics
    assert "error" in json.loads(ask(client, daemon, cable, clock, "calibrate gyro 5"))
    client.close()
    daemon.close()


def test_control_is_loopback_only_unless_allowed() -> None:
    with pytest.raises(ValueError, match="only loopback"):
        ControlServer(("0.0.0.0", 0), lambda line, auth: line)


def _echo_server(**kw: object) -> ControlServer:
    seen: list[tuple[str, bool]] = []

    def handler(line: str, authorised: bool) -> str:
        seen.append((line, authorised))
        return json.dumps({"ok": line, "authorised": authorised})

    server = ControlServer(("127.0.0.1", 0), handler, **kw)  # type: ignore[arg-type]
    server.seen = seen  # type: ignore[attr-defined]
    return server


def _reply(server: ControlServer, client: socket.socket, now: float = 0.0) -> bytes:
    client.setblocking(False)
    buf = b""
    for _ in range(2000):  # bounded polls, no sleeping
        server.poll(now)
        try:
            chunk = client.recv(65536)
        except BlockingIOError:
            continue
        if not chunk:
            return buf
        buf += chunk
        if buf.endswith(b"\n"):
            return buf
    raise AssertionError("no reply")


def test_a_web_page_cannot_command_the_daemon() -> None:
    # What a browser sends for fetch("http://127.0.0.1:9751", {method: "POST",
    # body: "calibrate npose\n"}): a request line and headers before the body.
    server = _echo_server()
    c = socket.create_connection(server.address)  # type: ignore[arg-type]
    c.sendall(b"POST / HTTP/1.1\r\nHost: 127.0.0.1:9751\r\nOrigin: http://evil.example\r\n"
              b"Content-Type: text/plain\r\nContent-Length: 16\r\n\r\ncalibrate npose\n")
    reply = _reply(server, c)
    assert b"not an HTTP server" in reply and server.seen == []  # type: ignore[attr-defined]
    assert server.stats.refused_http == 1 and server.clients == 0
    # a request line alone, arriving in pieces, is refused before it is even complete
    c = socket.create_connection(server.address)  # type: ignore[arg-type]
    c.sendall(b"GET /sta")
    assert b"not an HTTP server" in _reply(server, c)
    for line in (b"GET / HTTP/1.0", b"origin: x", b"PUT /x HTTP/1.1", b"OPTIONS * HTTP/1.1"):
        assert looks_like_http(line), line
    for line in (b"status", b"calibrate npose", b"auth 00ff"):
        assert not looks_like_http(line), line
    server.close()


def test_thousands_of_connections_cannot_break_it() -> None:
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = min(hard, 4096)
    if soft < want:
        resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
    n = min(1100, want - 100)
    if n < 1030:
        pytest.skip(f"only {want} file descriptors allowed: cannot open more than 1024 sockets")
    server = _echo_server(max_clients=8)
    clients = []
    try:
        for _ in range(n):
            clients.append(socket.create_connection(server.address))  # type: ignore[arg-type]
            if len(clients) % 50 == 0:
                server.poll(0.0)
        for _ in range(n // 64 + 5):
            server.poll(0.0)
        # far past select()'s 1024 descriptors: no crash, only max_clients are kept
        assert server.clients == 8 and server.stats.refused_full == n - 8
        assert b"too many control connections" in _reply(server, clients[-1])
        # the kept ones still work, and when they go away newcomers are served again
        clients[0].sendall(b"status\n")
        assert b'"ok": "status"' in _reply(server, clients[0])
        for c in clients[:8]:
            c.close()
        for _ in range(5):
            server.poll(0.0)
        fresh = socket.create_connection(server.address)  # type: ignore[arg-type]
        clients.append(fresh)
        fresh.sendall(b"help\n")
        assert b'"ok": "help"' in _reply(server, fresh)
    finally:
        for c in clients:
            c.close()
        server.close()


def test_idle_long_and_undecodable_clients_are_closed() -> None:
    server = _echo_server(idle_timeout_s=5.0)
    idle = socket.create_connection(server.address)  # type: ignore[arg-type]
    server.poll(0.0)
    server.poll(4.0)
    assert server.clients == 1
    assert b"idle" in _reply(server, idle, now=6.0) and server.clients == 0
    long = socket.create_connection(server.address)  # type: ignore[arg-type]
    long.sendall(b"x" * 5000)
    assert b"longer than 4096" in _reply(server, long)
    bad = socket.create_connection(server.address)  # type: ignore[arg-type]
    bad.sendall(b"\xff\xfe\n")
    assert b"not UTF-8" in _reply(server, bad)
    server.close()
    assert server.token_file is not None and not server.token_file.exists()


def test_the_unix_socket_is_private_and_needs_no_token(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "suitlink.sock"
    seen: list[tuple[str, bool]] = []
    server = ControlServer(path, lambda line, auth: seen.append((line, auth)) or '{"ok": 1}')
    assert path.stat().st_mode & 0o777 == 0o600
    c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    c.connect(str(path))
    c.sendall(b"calibrate npose\n")
    assert b'"ok"' in _reply(server, c) and seen == [("calibrate npose", True)]
    server.close()
    assert not path.exists()


def _true_orientation_pipe(script: str, seed: int, auto_calibrate_s: float):  # type: ignore[no-untyped-def]
    """A pipeline fed a suit's true sensor orientations as ORIENTATION_FRAMEs: (pipe, push)."""
    from suitlink.emulator.router import default_device_info
    from suitlink.emulator.sensors import Suit
    from suitlink.host.pipeline import Pipeline
    from suitlink.protocol import OrientationFrame

    suit = Suit(build_script(script, 100.0), seed=seed)
    pipe = Pipeline(auto_calibrate_s=auto_calibrate_s)
    pipe.configure(default_device_info(100))

    def push(k: int):  # type: ignore[no-untyped-def]
        q = np.round(suit.q_sensor[k] * (1 << 30)).astype(np.int64)
        return pipe.push(OrientationFrame.from_slots(q), k, k * 10_000, None, 0.0)

    return pipe, push


def test_t_pose_calibration() -> None:
    # The calibration itself, fed the sensors' true orientations (as ORIENTATION_FRAMEs):
    # calibrated in the T-pose, the body must read as an N-pose once the arms are down.
    from suitlink.fusion import quaternion as qt

    pipe, push = _true_orientation_pipe("tpose:6,npose:4", 2, 1e9)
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


def test_a_t_pose_taken_in_an_n_pose_is_refused_with_the_reason() -> None:
    from suitlink.host.status import status_line

    # the usual N-pose calibration at the start, after 1.5 s
    pipe, push = _true_orientation_pipe("npose:4,tpose:6", 5, 1.5)
    for k in range(300):
        push(k)
    first = pipe.s2s
    assert first is not None
    pipe.request_calibration("tpose")  # but the subject still stands in the N-pose
    push(300)
    assert pipe.s2s is first and pipe.stats.calibration_failures == 1
    assert pipe.calibration_error is not None and "T-pose refused" in pipe.calibration_error
    assert "from vertical" in status_line(3.0, {"state": "streaming", "frames": 1, "poses": 1,
                                                "connects": 1, "calibration_error":
                                                pipe.calibration_error,
                                                "decoder": {"seq_lost": 0, "crc_errors": 0}})
    for k in range(301, 700):  # now the arms go up
        push(k)
    pipe.request_calibration("tpose")
    push(700)
    assert pipe.s2s is not first and pipe.calibration_error is None


@pytest.mark.realtime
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


def test_ctl_starts_without_numpy_and_names_an_unreachable_daemon() -> None:
    import subprocess
    import sys

    code = ("import sys; from suitlink.cli import main; rc = main(['ctl', '127.0.0.1:1', "
            "'status']); print('numpy' in sys.modules, rc)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       check=False)
    assert r.stdout.split() == ["False", "2"], r
    assert r.stderr.startswith("suitlink ctl: 127.0.0.1:1: ") and "Traceback" not in r.stderr


def test_recordings_start_and_stop_by_command_and_read_back(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from suitlink.formats.bvh import parse_bvh
    from suitlink.formats.capture import CONFIG, ROUTER, read_capture
    from suitlink.formats.take import load_take

    router = Router(lambda r: build_script("npose:3,walk:20", r), RouterConfig(rate_hz=100))
    cable = SimulatedCable(router)
    clock = [0.0]
    daemon = Daemon(DaemonConfig("mem://suit", record_dir=tmp_path / "takes"),
                    clock=lambda: clock[0], link_factory=cable.factory,
                    wall_us=lambda: 1_800_000_000_000_000 + int(clock[0] * 1e6))
    run_simulated(daemon, cable, clock, 2.0)
    assert "no bvh recording" in json.loads(daemon.command("record stop bvh"))["error"]
    for kind in ("bvh", "capture", "poses"):
        assert "recording" in json.loads(daemon.command(f"record start {kind}"))["ok"]
    again = json.loads(daemon.command("record start bvh"))
    assert "already running" in again["error"]
    paths = daemon.status()["recordings"]
    assert all(paths[k] is not None and str(tmp_path) in paths[k] for k in paths)
    run_simulated(daemon, cable, clock, 2.0, start=clock[0])
    stopped = json.loads(daemon.command("record stop all"))["ok"]
    assert "BVH: " in stopped and "capture: " in stopped and "poses: " in stopped
    assert daemon.status()["recordings"] == {"bvh": None, "capture": None, "poses": None}
    # each file reads back in its own format: about 2 s of a 100 Hz stream
    bvh = parse_bvh(Path(paths["bvh"]).read_text(), paths["bvh"])
    assert 150 <= bvh.data.shape[0] <= 210
    cap = read_capture(Path(paths["capture"]))
    kinds = [kind for _, kind, _ in cap.chunks]
    assert kinds[0] == CONFIG and kinds.count(ROUTER) > 50  # a replay can configure from it
    take = load_take(Path(paths["poses"]))
    assert 150 <= len(take["seq"]) <= 210
    assert "usage" in json.loads(daemon.command("record start video"))["error"]
    daemon.close()
