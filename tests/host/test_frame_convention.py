"""What reaches a consumer, read by readers we did not write: a subject standing in an N-pose,
facing north (Unity's forward) after calibration, arrives as the identity rotation on the root
and on every bone — in the native datagram (parsed here with struct from the layout in
docs/outputs.md) and in VMC (parsed by python-osc)."""

from __future__ import annotations

import socket
import struct

import numpy as np
from pythonosc.osc_bundle import OscBundle

from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.sim import SimulatedCable
from suitlink.host.daemon import Daemon, DaemonConfig
from support.hosting import run_simulated


def _sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _last(s: socket.socket) -> bytes:
    last = b""
    while True:
        try:
            last = s.recv(65536)
        except BlockingIOError:
            return last


def _angle_from_identity_deg(xyzw: np.ndarray) -> np.ndarray:
    w = np.clip(np.abs(xyzw[..., 3]), 0.0, 1.0)
    return np.degrees(2 * np.arccos(w))


def test_an_n_pose_facing_forward_arrives_as_identity() -> None:
    router = Router(lambda r: build_script("npose:8", r), RouterConfig(rate_hz=100, seed=3))
    cable = SimulatedCable(router)
    clock = [0.0]
    native, vmc = _sink(), _sink()
    daemon = Daemon(DaemonConfig("mem://suit", udp=(native.getsockname(),),
                                 vmc=(vmc.getsockname(),)),
                    clock=lambda: clock[0], wall_us=lambda: round(clock[0] * 1e6),
                    link_factory=cable.factory)
    t = 0.0
    for _ in range(20):  # 4 s in steps, draining the sockets so that none overflows
        t = run_simulated(daemon, cable, clock, 0.2, start=t)
        _last(native), _last(vmc)
    run_simulated(daemon, cable, clock, 0.1, start=t)
    got_native, got_vmc = _last(native), _last(vmc)
    assert daemon.pipeline.s2s is not None  # calibrated, and still standing in the N-pose
    # native: magic, version, flags, seq, device µs, host µs, root position, 23 × (x, y, z, w)
    head = struct.Struct("<4sBBHIQQ3f")
    magic, version, flags, *_ = head.unpack_from(got_native)
    assert magic == b"SLK1" and version == 1 and flags & 1  # calibrated
    rot = np.array(struct.unpack_from("<92f", got_native, head.size)).reshape(23, 4)
    assert _angle_from_identity_deg(rot[0]) < 3.0, rot[0]  # the root faces forward
    assert _angle_from_identity_deg(rot).max() < 6.0
    # VMC: the Hips (the root) and every bone, LOCAL rotations (x, y, z, w)
    bones = {m.params[0]: np.array(m.params[4:8]) for m in OscBundle(got_vmc)
             if m.address == "/VMC/Ext/Bone/Pos"}
    assert _angle_from_identity_deg(bones["Hips"]) < 3.0, bones["Hips"]
    assert max(_angle_from_identity_deg(q) for q in bones.values()) < 6.0
    daemon.close()
    native.close()
    vmc.close()
