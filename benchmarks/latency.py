"""Host-side latency: from a frame's bytes arriving on the link to its UDP datagram leaving.

``suitlink emulate --pty`` runs as its own process at 17 × 240 Hz and then 17 × 1000 Hz; the
daemon (:class:`suitlink.host.daemon.Daemon`, this process) reads the pty, fuses, builds the
skeleton and sends a native datagram for every frame (UDP rate = sensor rate) to a local socket.
The daemon stamps each frame when its read returns and each datagram when it has been sent;
the difference is the figure (p50, p99, max), with the frames lost on the way. Beside it, the
floor: the same bytes written into a bare pty and read out of it, timed the same way.

Target: p99 ≤ 1 ms host-side at 1000 Hz, no frames dropped.

    python benchmarks/latency.py [--seconds S] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
from rig import emulator_on_pty, udp_sink

from suitlink.host.daemon import Daemon, DaemonConfig
from suitlink.protocol import RawFrame, encode
from suitlink.transport import PtyEndpoint


def daemon_latency(rate: int, seconds: float) -> dict[str, float]:
    sink = udp_sink()
    emu, path = emulator_on_pty(rate, "npose:2,walk:30")
    daemon = Daemon(DaemonConfig(path, rate_hz=rate, udp=(sink.getsockname(),),
                                 udp_rate_hz=float(rate)))
    t0 = time.monotonic()
    warm = None
    try:
        while True:
            now = time.monotonic() - t0
            daemon.step(now, read_timeout_s=0.002)
            while True:  # keep the sink drained
                try:
                    sink.recv(2048)
                except BlockingIOError:
                    break
            if warm is None and daemon.stats.poses > rate:  # one second in: start counting
                warm = now
                daemon.stats.latency_us.clear()
                daemon.stats.latency_us = type(daemon.stats.latency_us)(maxlen=rate * 120)
                lost0 = daemon.session.decoder.stats.seq_lost
                frames0 = daemon.stats.frames
            if warm is not None and now - warm >= seconds:
                break
            if now > seconds + 30:
                raise SystemExit("the daemon never streamed")
    finally:
        emu.send_signal(signal.SIGTERM)
        emu.communicate(timeout=30)
        daemon.close()
        sink.close()
    lat = np.array(daemon.stats.latency_us)
    return {"rate_hz": rate, "frames": daemon.stats.frames - frames0,
            "lost": daemon.session.decoder.stats.seq_lost - lost0,
            "p50_us": float(np.percentile(lat, 50)), "p99_us": float(np.percentile(lat, 99)),
            "max_us": float(lat.max())}


def pty_floor(n: int = 5000) -> dict[str, float]:
    """A RAW_FRAME's bytes through a bare pty: written at the master, read at the slave."""
    frame = encode(RawFrame.from_slots(np.zeros((17, 9))), seq=1, time_us=0)
    ep = PtyEndpoint()
    fd = os.open(ep.path, os.O_RDWR | os.O_NOCTTY)
    out = []
    try:
        for _ in range(n):
            t = time.perf_counter()
            ep.write(frame)
            got = 0
            while got < len(frame):
                got += len(os.read(fd, 4096))
            out.append((time.perf_counter() - t) * 1e6)
    finally:
        os.close(fd)
        ep.close()
    a = np.array(out)
    return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
            "max_us": float(a.max())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    floor = pty_floor()
    size = len(encode(RawFrame.from_slots(np.zeros((17, 9))), seq=0, time_us=0))
    print(f"bare pty, one {size}-byte frame: "
          f"p50 {floor['p50_us']:.0f} µs, p99 {floor['p99_us']:.0f} µs, max {floor['max_us']:.0f} µs")
    results = {"pty_floor": floor}
    for rate in (240, 1000):
        r = daemon_latency(rate, args.seconds)
        results[f"daemon_{rate}"] = r
        print(f"daemon at 17 × {rate} Hz: p50 {r['p50_us']:.0f} µs, p99 {r['p99_us']:.0f} µs, "
              f"max {r['max_us']:.0f} µs; {r['frames']} frames, {r['lost']} lost")
    r = results["daemon_1000"]
    ok = r["p99_us"] <= 1000 and r["lost"] == 0
    verdict = "met" if ok else f"MISSED (p99 {r['p99_us']:.0f} µs, {r['lost']} lost)"
    print(f"target: p99 ≤ 1 ms host-side at 1000 Hz, no frames dropped — {verdict}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
