"""Streaming decode throughput: suitlink's decoder beside pymavlink and construct, one run.

Each contender parses a stream of its own frames of about the same size: suitlink RAW_FRAMEs with
17 sensors (346 bytes on the wire), MAVLink 2 FILE_TRANSFER_PROTOCOL messages (266 bytes, the
largest common MAVLink frame) through pymavlink's parser — as installed (CRC in fastcrc's native
code) and with its pure-Python CRC (the configuration of the published ~23 k messages/s) — and the
same suitlink frames through the construct definitions of the spec (protocol/declarative.py).

Streams are fed in chunks of 4096 bytes (what a pty or USB-serial read returns) and of 65536 bytes
(a host that reads whatever has accumulated). suitlink is measured through ``Decoder.feed`` (one
Frame object per frame) and ``Decoder.feed_batch`` (complete RAW_FRAMEs as one numpy array per
chunk), each on the C core and on the pure-Python core, and through the C decoder alone
(native/src/frame.c, every frame delivered to a C callback: what a firmware or a C host gets,
one call for the whole stream). Best of ``--repeat`` runs. Prints frames/s, MB/s and the ratios.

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


def chunks(stream: bytes, size: int | None = None) -> list[bytes]:
    size = size or CHUNK
    return [stream[i:i + size] for i in range(0, len(stream), size)]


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


def bench_c_decoder(stream: bytes, repeat: int) -> dict[str, float] | None:
    from suitlink.native import core

    if core is None:
        return None
    parts = chunks(stream)

    def run() -> int:
        count, _, _ = core.decode_stream(parts, False)
        return int(count)

    dt, n = best_of(repeat, run)
    return {"frames": n, "seconds": dt, "frames_per_s": n / dt, "mb_per_s": len(stream) / dt / 1e6,
            "bytes_per_frame": len(stream) / n}


def bench_suitlink(stream: bytes, repeat: int, batch: bool = False,
                   native: bool = True) -> dict[str, float]:
    parts = chunks(stream)

    def run() -> int:
        dec = Decoder(native=native)
        feed = dec.feed_batch if batch else dec.feed
        n = 0
        for c in parts:
            n += len(feed(c))
        assert dec.stats.frames == n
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


def bench_pymavlink(n_frames: int, repeat: int, native_crc: bool) -> dict[str, float] | None:
    os.environ.setdefault("MAVLINK20", "1")
    try:
        from pymavlink.dialects.v20 import common as mavlink2
    except ImportError:
        return None
    fast_crc = mavlink2.x25crc
    if not native_crc:
        mavlink2.x25crc = mavlink2._x25crc_slow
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
    mavlink2.x25crc = fast_crc
    return {"frames": n, "seconds": dt, "frames_per_s": n / dt, "mb_per_s": len(stream) / dt / 1e6,
            "bytes_per_frame": len(stream) / n}


def bench_small_reads(stream: bytes, repeat: int) -> dict[str, dict[str, float]]:
    """µs per frame through ``Decoder.feed`` in reads of k frames, both cores: where the C path,
    whose per-call cost is higher, starts to win (``Decoder.native_min_pieces``)."""
    size = len(stream) // (stream.count(b"\x00") // 2)  # every frame has two delimiters
    out: dict[str, dict[str, float]] = {}
    for k in (1, 2, 4, 8, 16):
        reads = [stream[i:i + k * size] for i in range(0, min(len(stream), 4000 * size), k * size)]
        row = {}
        for label, native in (("C core", True), ("pure", False)):
            def run(native: bool = native, reads: list[bytes] = reads) -> int:
                dec = Decoder(native=native)
                dec.native_min_pieces = 1  # the C path for every read, to see its cost
                return sum(len(dec.feed(r)) for r in reads)

            dt, n = best_of(repeat, run)
            row[label] = dt / n * 1e6
        out[str(k)] = row
    return out


def main() -> int:
    global CHUNK
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=50_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()
    stream = suitlink_stream(args.frames)
    print(f"machine: {platform.machine()}, Python {platform.python_version()}, "
          f"{os.cpu_count()} cores")
    result: dict[str, object] = {}
    for size in (4096, 65536):
        CHUNK = size
        ours = bench_suitlink(stream, args.repeat)
        ours_b = bench_suitlink(stream, args.repeat, batch=True)
        pure = bench_suitlink(stream, args.repeat, native=False)
        pure_b = bench_suitlink(stream, args.repeat, batch=True, native=False)
        c_dec = bench_c_decoder(stream, args.repeat)
        mav = bench_pymavlink(max(5000, args.frames // 5), args.repeat, native_crc=True)
        mav_py = bench_pymavlink(2000, 1, native_crc=False)
        con = bench_construct(stream[: len(stream) // 25], 1)
        if not Decoder().native:
            print("# the C core is not built (or SUITLINK_PURE_PYTHON is set): the 'C core' rows "
                  "are the pure-Python ones")
        rows = [("Decoder.feed_batch, C core", ours_b), ("Decoder.feed, C core", ours),
                ("Decoder.feed_batch, pure", pure_b), ("Decoder.feed, pure", pure),
                ("C decoder alone, per frame", c_dec),
                ("pymavlink, native CRC (fastcrc)", mav), ("pymavlink, pure-Python CRC", mav_py),
                ("construct (same suitlink frames)", con)]
        print(f"\nchunks of {size} bytes")
        print(f"{'parser':<34} {'frames/s':>12} {'MB/s':>8} {'bytes/frame':>12}")
        for name, r in rows:
            if r is None:
                print(f"{name:<34} not available (pip install '.[bench]', or the C core)")
                continue
            print(f"{name:<34} {r['frames_per_s']:>12,.0f} {r['mb_per_s']:>8.1f} "
                  f"{r['bytes_per_frame']:>12.0f}")
        entry: dict[str, object] = {"feed": ours, "feed_batch": ours_b, "feed_pure": pure,
                                    "feed_batch_pure": pure_b, "c_decoder": c_dec,
                                    "pymavlink": mav, "pymavlink_pure_python_crc": mav_py,
                                    "construct": con}
        if c_dec is not None:
            ok = c_dec["frames_per_s"] >= 1e6
            print(f"target ≥ 1,000,000 frames/s per frame (C decoder): "
                  f"{c_dec['frames_per_s']:,.0f} — {'met' if ok else 'MISSED'}")
        if mav is not None and mav_py is not None:
            for label, ref in (("native CRC", mav), ("pure-Python CRC", mav_py)):
                ratio = ours_b["frames_per_s"] / ref["frames_per_s"]
                bratio = ours_b["mb_per_s"] / ref["mb_per_s"]
                print(f"feed_batch (C core) / pymavlink ({label}): {ratio:.1f}× frames/s, "
                      f"{bratio:.1f}× MB/s (target ≥ 10×: {'met' if ratio >= 10 else 'MISSED'})")
                entry[f"ratio_frames_vs_pymavlink_{label.split()[0].lower()}"] = ratio
        print(f"suitlink feed / construct: {ours['frames_per_s'] / con['frames_per_s']:.0f}×")
        result[str(size)] = entry
    small = bench_small_reads(stream, args.repeat)
    print("\nDecoder.feed in reads of k frames, µs per frame (the C path forced for every read)")
    print(f"{'k':>4} {'C core':>10} {'pure':>10}")
    for k, row in small.items():
        print(f"{k:>4} {row['C core']:>10.2f} {row['pure']:>10.2f}")
    result["small_reads_us_per_frame"] = small
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
