"""VMC and MXTP outputs: read by an independent OSC library and by the MXTP layout, in process
and end to end from the emulator over a pty."""

from __future__ import annotations

import json
import signal
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
from pythonosc.osc_bundle import OscBundle

from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.sim import SimulatedCable
from suitlink.fusion import quaternion as qt
from suitlink.fusion.skeleton import SEGMENTS
from suitlink.host import mxtp, vmc
from suitlink.host.daemon import Daemon, DaemonConfig
from suitlink.host.listen import Listener
from support.hosting import run_simulated


def sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def drain(s: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(s.recv(65536))
        except BlockingIOError:
            return out


def run_daemon(seconds: float, **outputs: tuple[tuple[str, int], ...]) -> Daemon:
    router = Router(lambda r: build_script("npose:2,walk:6", r), RouterConfig(rate_hz=100))
    cable = SimulatedCable(router)
    clock = [0.0]
    daemon = Daemon(DaemonConfig("mem://suit", **outputs), clock=lambda: clock[0],  # type: ignore[arg-type]
                    link_factory=cable.factory)
    run_simulated(daemon, cable, clock, seconds)
    return daemon


def test_vmc_bundles_read_by_python_osc() -> None:
    rx = sink()
    daemon = run_daemon(4.0, vmc=(rx.getsockname(),))
    datagrams = drain(rx)
    assert 200 <= len(datagrams) <= 245
    bundle = OscBundle(datagrams[-1])
    msgs = [(m.address, m.params) for m in bundle]
    assert [a for a, _ in msgs[:3]] == ["/VMC/Ext/T", "/VMC/Ext/OK", "/VMC/Ext/Root/Pos"]
    bones = {p[0]: p[1:] for a, p in msgs if a == "/VMC/Ext/Bone/Pos"}
    assert set(bones) == set(vmc.BONES.values())
    for name, v in bones.items():
        assert len(v) == 7 and abs(np.linalg.norm(v[3:]) - 1) < 1e-5, name
    # the Hips' rotation is the pelvis' global one, in Unity's axes (x, y, z, w)
    pose = daemon.last_pose
    assert pose is not None
    _, rot = pose.unity()
    hips = np.array(bones["Hips"][3:])
    assert min(np.abs(hips - rot[0][[1, 2, 3, 0]]).max(),
               np.abs(hips + rot[0][[1, 2, 3, 0]]).max()) < 0.05  # one or two frames apart
    assert vmc.parse_bundle(datagrams[-1]) == [(a, list(p)) for a, p in msgs]
    rx.close()


def test_mxtp_datagrams_follow_the_layout() -> None:
    rx = sink()
    daemon = run_daemon(3.0, mxtp=(rx.getsockname(),))
    datagrams = drain(rx)
    assert len(datagrams) > 120
    d = datagrams[-1]
    assert d[:6] == b"MXTP02" and len(d) == 24 + 23 * 32
    (payload,) = struct.unpack_from(">H", d, 22)
    assert payload == 23 * 32
    head, pos, quat = mxtp.decode(d)
    assert head["segments"] == 23 and head["datagram"] & 0x80
    ids = [struct.unpack_from(">i", d, 24 + 32 * k)[0] for k in range(23)]
    assert ids == list(range(1, 24))
    i_head = SEGMENTS.index("Head")
    assert 140 < pos[i_head, 2] < 175  # the head about 1.5 m up, in cm, Z up
    samples = [mxtp.decode(x)[0]["sample"] for x in datagrams]
    assert samples == list(range(samples[0], samples[0] + len(samples)))
    pose = daemon.last_pose
    assert pose is not None
    err = np.degrees(qt.angle_between(quat, pose.q_global)).max()
    assert err < 5.0  # the last datagram is at most a frame or two old
    rx.close()


@pytest.mark.realtime
def test_end_to_end_vmc_and_mxtp_over_a_pty() -> None:
    lv, lm = Listener("127.0.0.1", 0, "vmc"), Listener("127.0.0.1", 0, "mxtp")
    emu = subprocess.Popen([sys.executable, "-m", "suitlink", "emulate", "--pty", "--motion",
                            "npose:2,walk:10"], stdout=subprocess.PIPE, text=True)
    assert emu.stdout is not None
    path = emu.stdout.readline().split(": ", 1)[1].strip()
    host = subprocess.Popen([sys.executable, "-m", "suitlink", "host", path, "--vmc",
                             f"127.0.0.1:{lv.address[1]}", "--mxtp", f"127.0.0.1:{lm.address[1]}",
                             "--duration", "5", "--status-every", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 40
        while host.poll() is None and time.monotonic() < deadline:
            lv.poll(0.02)
            lm.poll(0.02)
        out, err = host.communicate(timeout=30)
        lv.poll(0.1)
        lm.poll(0.1)
    finally:
        emu.send_signal(signal.SIGTERM)
        emu.communicate(timeout=30)
    assert host.returncode == 0, err
    status = json.loads(out.strip().splitlines()[-1])
    assert {o["format"] for o in status["outputs"]} == {"vmc", "mxtp"}
    sv, sm = lv.stats.summary(), lm.stats.summary()
    # (the rate achieved is a benchmark figure; here: both streams flowed, valid, none lost)
    assert sv["received"] > 50 and sv["invalid"] == 0
    assert sm["received"] > 50 and sm["invalid"] == 0 and sm["lost"] == 0
    assert "LeftLowerLeg" in lv.bones
    lv.close()
    lm.close()
