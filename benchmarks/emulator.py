"""The emulator's pace: 17 sensors at 1000 Hz in real time over a pty, and its mem-mode speed.

1. pty: ``suitlink emulate --pty`` runs as its own process; this process is the host (the
   protocol's HostSession over pyserial), asks for 1000 Hz and streams for ``--seconds``. Reports
   the achieved frame rate, frames lost, and the emulator's CPU use (from /proc, user + system,
   as a share of one core).
2. mem: the router alone in simulated time (no I/O, no clock): simulated seconds per wall
   second, i.e. how many times faster than real time it produces 17-sensor frames at 1000 Hz.

Target: 1000 Hz sustained in real time on one core over the pty.

    python benchmarks/emulator.py [--seconds S] [--json FILE]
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

from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.protocol import RawFrame
from suitlink.protocol.host_session import HostConfig, HostSession, StreamFrame
from suitlink.transport import open_link

RATE = 1000


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def over_pty(seconds: float) -> dict[str, float]:
    proc = subprocess.Popen([sys.executable, "-m", "suitlink", "emulate", "--pty", "--rate",
                             str(RATE), "--motion", "npose:2,walk:30"], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None
    path = proc.stdout.readline().split(": ", 1)[1].strip()
    host = HostSession(HostConfig(rate_hz=RATE, stream_on_connect=True))
    frames = 0
    first_t = None
    cpu0 = wall0 = 0.0
    try:
        with open_link(path) as link:
            t0 = time.monotonic()
            host.connect(0.0)
            while True:
                now = time.monotonic() - t0
                out = host.data_to_send()
                if out:
                    link.write(out)
                for e in host.receive_data(link.read(1 << 16, timeout_s=0.002), now) + \
                        host.tick(now):
                    if isinstance(e, StreamFrame) and isinstance(e.frame.message, RawFrame):
                        if first_t is None:
                            first_t, cpu0, wall0 = now, cpu_seconds(proc.pid), time.monotonic()
                        frames += 1
                if first_t is not None and now - first_t >= seconds:
                    break
                if now > seconds + 20:
                    raise SystemExit("the emulator never started streaming")
            cpu = cpu_seconds(proc.pid) - cpu0
            wall = time.monotonic() - wall0
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=30)
    return {"frames_per_s": frames / wall, "seq_lost": host.decoder.stats.seq_lost,
            "crc_errors": host.decoder.stats.crc_errors, "cpu_share": cpu / wall,
            "seconds": wall}


def in_memory(seconds: float) -> dict[str, float]:
    router = Router(lambda r: build_script("npose:2,walk:30", r), RouterConfig(rate_hz=RATE))
    host = HostSession(HostConfig(rate_hz=RATE, stream_on_connect=True))
    host.connect(0.0)
    t, dt, frames = 0.0, 0.01, 0
    w0 = time.perf_counter()
    while t < seconds:
        t += dt
        router.receive(host.data_to_send(), t)
        router.advance(t)
        for e in host.receive_data(router.data_to_send(t), t) + host.tick(t):
            frames += isinstance(e, StreamFrame)
    wall = time.perf_counter() - w0
    return {"times_real_time": seconds / wall, "frames": frames, "wall_s": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    pty = over_pty(args.seconds)
    mem = in_memory(args.seconds)
    print(f"pty, {RATE} Hz asked: {pty['frames_per_s']:.1f} frames/s over {pty['seconds']:.1f} s, "
          f"{pty['seq_lost']} lost, {pty['crc_errors']} CRC errors; emulator CPU "
          f"{pty['cpu_share']:.0%} of one core")
    print(f"mem (router + host session, no I/O): {mem['times_real_time']:.2f}× real time at "
          f"{RATE} Hz ({mem['frames']} frames in {mem['wall_s']:.1f} s)")
    ok = pty["frames_per_s"] >= 0.99 * RATE and pty["seq_lost"] == 0 and pty["cpu_share"] <= 1.0
    print(f"target: 17 sensors at {RATE} Hz in real time on one core over a pty — "
          f"{'met' if ok else 'MISSED'}")
    if args.json:
        args.json.write_text(json.dumps({"pty": pty, "mem": mem}, indent=1))


if __name__ == "__main__":
    main()
