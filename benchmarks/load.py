"""The daemon under CPU load: does it keep up, and does it say so when it does not?

``suitlink emulate --pty`` serves 17 sensors at 240 Hz and then 1000 Hz as its own process; the
daemon (this process) reads it, fuses, and sends native UDP at 60 datagrams/s to a local socket.
Each rate runs twice in the same run: on a quiet machine (the anchor) and with one busy process
per core competing for the CPU. Reported per run: frames read and lost, poses per frame (below 1
when a backlog is fused but only its newest frame posed), the UDP rate received against the 60/s
configured, latency p50/p99 (link read → datagram sent), link losses, and the daemon's own
health verdict: the warnings its status line and metrics carried.

    python benchmarks/load.py [--seconds S] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from rig import emulator_on_pty, udp_sink

from suitlink.host.daemon import Daemon, DaemonConfig

UDP_RATE = 60.0


def busy(n: int) -> list[subprocess.Popen[bytes]]:
    """``n`` processes that only burn CPU (one per core), stopped by the caller."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def run(rate: int, seconds: float, load: bool) -> dict[str, object]:
    sink = udp_sink()
    emu, path = emulator_on_pty(rate, "npose:2,walk:60")
    daemon = Daemon(DaemonConfig(path, rate_hz=rate, udp=(sink.getsockname(),),
                                 udp_rate_hz=UDP_RATE))
    hogs = busy(os.cpu_count() or 2) if load else []
    received = 0
    warnings: list[str] = []
    behind_windows = 0
    windows = 0
    t0 = time.monotonic()
    start: dict[str, float] | None = None
    next_health = 0.0
    try:
        while True:
            now = time.monotonic() - t0
            daemon.step(now, read_timeout_s=0.002)
            while True:
                try:
                    sink.recv(2048)
                    received += start is not None
                except BlockingIOError:
                    break
            if start is None and daemon.stats.frames > rate:  # one second in: start counting
                st = daemon.status()
                start = {"t": now, "frames": st["frames"], "poses": st["poses"],
                         "lost": st["decoder"]["seq_lost"], "losses": st["link_losses"]}
                daemon.stats.latency_us = type(daemon.stats.latency_us)(maxlen=rate * 200)
                daemon.check_health(now)
                next_health = now + 1.0
            if start is not None and now >= next_health:  # what the status line would say
                next_health += 1.0
                h = daemon.check_health(now)
                windows += 1
                behind_windows += bool(h["behind"])
                warnings += [w for w in h["warnings"] if w not in warnings][:3]
            if start is not None and now - start["t"] >= seconds:
                break
            if now > seconds + 30:
                raise SystemExit("the daemon never streamed")
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
        emu.send_signal(signal.SIGTERM)
        emu.communicate(timeout=30)
        st = daemon.status()
        daemon.close()
        sink.close()
    assert start is not None
    elapsed = now - start["t"]
    lat = np.array(daemon.stats.latency_us)
    frames = st["frames"] - start["frames"]
    poses = st["poses"] - start["poses"]
    return {"rate_hz": rate, "load": "busy" if load else "quiet", "seconds": round(elapsed, 1),
            "frames": frames, "lost": st["decoder"]["seq_lost"] - start["lost"],
            "poses_per_frame": round(poses / max(frames, 1), 3),
            "udp_rate_hz": round(received / elapsed, 1), "udp_configured_hz": UDP_RATE,
            "p50_ms": round(float(np.percentile(lat, 50)) / 1000, 3) if lat.size else None,
            "p99_ms": round(float(np.percentile(lat, 99)) / 1000, 3) if lat.size else None,
            "link_losses": st["link_losses"] - start["losses"],
            "windows_behind": f"{behind_windows}/{windows}", "warnings": warnings[:4]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    results = [run(rate, args.seconds, load) for rate in (240, 1000) for load in (False, True)]
    print(f"\nthe daemon at 17 sensors, native UDP at {UDP_RATE:g}/s; busy = one CPU-bound "
          f"process per core ({os.cpu_count()} cores)\n")
    head = (f"{'rate':>6} {'load':>6} {'frames':>7} {'lost':>5} {'pose/fr':>8} {'UDP/s':>6} "
            f"{'p50 ms':>7} {'p99 ms':>8} {'drops':>6} {'behind':>7}")
    print(head)
    for r in results:
        print(f"{r['rate_hz']:>6} {r['load']:>6} {r['frames']:>7} {r['lost']:>5} "
              f"{r['poses_per_frame']:>8} {r['udp_rate_hz']:>6} {r['p50_ms']!s:>7} "
              f"{r['p99_ms']!s:>8} {r['link_losses']:>6} {r['windows_behind']:>7}")
    for r in results:
        for w in r["warnings"]:  # type: ignore[attr-defined]
            print(f"  {r['rate_hz']} Hz {r['load']}: the daemon said: {w}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
