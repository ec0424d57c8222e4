"""A real-time host for link tests: the protocol's HostSession over any Link, until enough
stream frames have arrived (a deadline, never a sleep)."""

from __future__ import annotations

import time

from suitlink.protocol import RawFrame
from suitlink.protocol.host_session import HostConfig, HostSession, StreamFrame
from suitlink.transport import Link


def stream(link: Link, frames: int, rate: int = 100,
           deadline_s: float = 20.0) -> tuple[list[StreamFrame], HostSession]:
    host = HostSession(HostConfig(rate_hz=rate, stream_on_connect=True))
    got: list[StreamFrame] = []
    t0 = time.monotonic()
    host.connect(0.0)
    while len(got) < frames:
        now = time.monotonic() - t0
        assert now < deadline_s, f"only {len(got)} frames in {deadline_s} s"
        out = host.data_to_send()
        if out:
            link.write(out)
        data = link.read(65536, timeout_s=0.01)
        got += [e for e in host.receive_data(data, now) + host.tick(now)
                if isinstance(e, StreamFrame) and isinstance(e.frame.message, RawFrame)]
    return got, host


def run_simulated(daemon, cable, clock: list[float], seconds: float,  # type: ignore[no-untyped-def]
                  start: float = 0.0, dt: float = 0.005) -> float:
    """Step a daemon and a SimulatedCable together on one simulated clock; returns the end time."""
    t = start
    for _ in range(round(seconds / dt)):
        t += dt
        clock[0] = t
        cable.advance(t)
        daemon.step(t)
    return t
