"""Streaming decode throughput: suitlink's decoder beside pymavlink and construct, one run.

Each contender parses a stream of its own frames of about the same size: suitlink RAW_FRAMEs with
17 sensors (346 bytes on the wire), MAVLink 2 FILE_TRANSFER_PROTOCOL messages (266 bytes, the
largest common MAVLink frame) through pymavlink's parser, and the same suitlink frames through the
construct definitions of the spec (protocol/declarative.py). The stream is fed in 4096-byte chunks,
as a serial port delivers it. Prints frames/s, MB/s and the ratios.

    python benchmarks/decode.py [--frames N] [--repeat R] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable

import numpy as np

from suitlink.protocol import Decoder, RawFrame, encode

CHUNK = 4096


def chunks(stream: bytes) -> list[bytes]:
    return [stream[i:i + CHUNK] for i in range(0, len(stream), CHUNK)]


def suitlink_stream(n: int) -> bytes:
    rng = np.random.default_rng(0)
    out = bytearray()
    for i in range(n):
        s = np.zeros((17, 9), np.int64)
        s[:, 0:3] = rng.normal(0, 400, (17, 3))
        s[:, 2] += 2048  # 1 g on z at ±16 g
        s[:, 3:6] = rng.normal(0, 30, (17, 3))
        s[:, 6:9] = rng.normal(0, 250, (17, 3))
        out += encode(RawFrame.from_slots(s), seq=i & 0xFFFF, time_us=(i * 4167) & 0xFFFFFFFF)
    return bytes(out)


def best_of(repeat: int, fn: Callable[[], int]) -> tuple[float, int]:
    best = float("inf")
    count = 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        count = fn()
        best = min(best, time.perf_counter() - t0)
    return best, count


def bench_suitlink(stream: bytes, repeat: int) -> dict[str, float]:
    parts = chunks(stream)

    def run() -> int:
        dec = Decoder()
        n = 0
        for c in parts:
            n += len(dec.feed(c))
        return n

    dt, n = best_of(repeat, run)
    return {"frames": n, "seconds": dt, "frames_per_s": n / dt, "mb_per_s": len(stream) / dt / 1e6,
            "bytes_per_frame": len(stream) / n}


def bench_construct(stream: bytes, repeat: int) -> dict[str, float]:
    from cobs import cobs

    from suitlink.protocol import declarative as D
    from suitlink.protocol.catalogue import MsgType

    raw = D.PAYLOADS[MsgType.RAW_FRAME]
    parts = chunks(stream)

    def run() -> int:
        n = 0
        pending = b""
        for c in parts:
            pieces = (pending + c).split(b"\x00")
            pending = pieces.pop()
            for p in pieces:
                if not p:
                    continue
                body = cobs.decode(p)
                frame = D.frame_body(body)
                raw.parse(frame.signed.value.payload)
                n += 1
        return n

    dt, n = best_of(repeat, run)
    return {"frames": n, "seconds": dt, "frames_per_s": n / dt, "mb_per_s": len(stream) / dt / 1e6,
            "bytes_per_frame": len(stream) / n}


def bench_pymavlink(n_frames: int, repeat: int) -> dict[str, float] | None:
    os.environ.setdefault("MAVLINK20", "1")
    try:
        from pymavlink.dialects.v20 import common as mavlink2
    except ImportError:
        return None
    rng = np.random.default_rng(1)
    sender = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    out = bytearray()
    for _ in range(n_frames):
        payload = rng.integers(0, 256, 251).tolist()
        msg = mavlink2.MAVLink_file_transfer_protocol_message(0, 1, 1, payload)
        out += msg.pack(sender)
    stream = bytes(out)
    parts = chunks(stream)

    def run() -> int:
        mav = mavlink2.MAVLink(None)
        mav.robust_parsing = True
        n = 0
        for c in parts:
            got = mav.parse_buffer(c)
            if got:
                n += len(got)
        return n

    dt, n = best_of(repeat, run)
    return {"frames": n, "seconds": dt, "frames_per_s": n / dt, "mb_per_s": len(stream) / dt / 1e6,
            "bytes_per_frame": len(stream) / n}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=50_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()
    stream = suitlink_stream(args.frames)
    ours = bench_suitlink(stream, args.repeat)
    mav = bench_pymavlink(max(2000, args.frames // 10), max(1, args.repeat // 2))
    con = bench_construct(stream[: len(stream) // 25], max(1, args.repeat // 2))
    print(f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}")
    print(f"{'parser':<34} {'frames/s':>12} {'MB/s':>8} {'bytes/frame':>12}")
    rows = [("suitlink Decoder (RAW_FRAME, 17)", ours), ("pymavlink (MAVLink 2, 254-byte)", mav),
            ("construct (same suitlink frames)", con)]
    for name, r in rows:
        if r is None:
            print(f"{name:<34} {'not installed (pip install .[bench])':>34}")
            continue
        print(f"{name:<34} {r['frames_per_s']:>12,.0f} {r['mb_per_s']:>8.1f} "
              f"{r['bytes_per_frame']:>12.0f}")
    print(f"target: ≥ 300,000 frames/s -> {'met' if ours['frames_per_s'] >= 3e5 else 'MISSED'}")
    result: dict[str, object] = {"suitlink": ours, "pymavlink": mav, "construct": con}
    if mav is not None:
        ratio = ours["frames_per_s"] / mav["frames_per_s"]
        bratio = ours["mb_per_s"] / mav["mb_per_s"]
        print(f"suitlink / pymavlink: {ratio:.1f}× frames/s, {bratio:.1f}× MB/s "
              f"(target ≥ 10× -> {'met' if ratio >= 10 else 'MISSED'})")
        result["ratio_vs_pymavlink_frames"] = ratio
        result["ratio_vs_pymavlink_bytes"] = bratio
    print(f"suitlink / construct: {ours['frames_per_s'] / con['frames_per_s']:.0f}× frames/s")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
