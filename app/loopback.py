"""``suitlink loopback``: a host session and a device session talking through the real codec over
an in-memory link, in simulated time — the protocol end to end, with no hardware and no I/O."""

from __future__ import annotations

import json
import random
from dataclasses import asdict, dataclass

import numpy as np

from .emulator.router import default_device_info
from .protocol import RawFrame
from .protocol.device_session import DeviceSession
from .protocol.host_session import HostConfig, HostSession, StreamFrame


@dataclass(frozen=True)
class LoopbackReport:
    seconds: float
    rate_hz: int
    frames_sent: int
    frames_received: int
    frames_dropped_by_link: int
    host_counted_lost: int
    bytes_on_link: int
    host_state: str
    decoder: dict[str, int]


def run_loopback(seconds: float, rate_hz: int, loss: float, seed: int) -> LoopbackReport:
    if not 0 <= loss < 1:
        raise ValueError(f"loss must be in [0, 1), got {loss}")
    if seconds <= 0:
        raise ValueError(f"seconds must be > 0, got {seconds}")
    rng = random.Random(seed)
    gen = np.random.default_rng(seed)
    dev = DeviceSession(default_device_info(serial=1))
    host = HostSession(HostConfig(rate_hz=rate_hz, stream_on_connect=True))
    dt = 1.0 / rate_hz
    t = 0.0
    host.connect(t)
    sent = received = dropped = nbytes = 0
    for _ in range(int(seconds * rate_hz)):
        t += dt
        now_us = int(t * 1e6)
        dev.receive_data(host.data_to_send(), now_us)
        dev.tick(now_us)
        if dev.streaming:
            samples = gen.integers(-2000, 2000, (17, 9))
            dev.send(RawFrame.from_slots(samples), now_us)
            sent += 1
        wire = dev.data_to_send()
        kept = bytearray()
        for piece in wire.split(b"\x00"):
            if not piece:
                continue
            if rng.random() < loss:
                dropped += 1
                continue
            kept += b"\x00" + piece + b"\x00"
        nbytes += len(kept)
        for event in host.receive_data(bytes(kept), t) + host.tick(t):
            if isinstance(event, StreamFrame):
                received += 1
    stats = host.decoder.stats
    return LoopbackReport(seconds, rate_hz, sent, received, dropped, stats.seq_lost, nbytes,
                          host.state.value, stats.as_dict())


def format_report(r: LoopbackReport, as_json: bool) -> str:
    if as_json:
        return json.dumps(asdict(r), indent=2)
    return (
        f"host state      {r.host_state}\n"
        f"stream frames   sent {r.frames_sent}, received {r.frames_received}\n"
        f"link            dropped {r.frames_dropped_by_link} frames (all types), "
        f"{r.bytes_on_link} bytes delivered\n"
        f"host counted    {r.host_counted_lost} lost by sequence number, "
        f"{r.decoder['crc_errors']} CRC errors, {r.decoder['junk_bytes']} junk bytes"
    )
