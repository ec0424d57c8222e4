"""What a hostile device can make the decoder pay: frames whose sequence numbers jump.

Streams of 17-sensor RAW_FRAMEs are decoded in 4 KiB chunks: in order (every frame the next
number), jumping by 2000 each frame (each a gap of 1999, the tracking window of 1024 filled at
once), and reordered (two late frames in every five, starting across the 65535 → 0 wrap).
Reported: frames/s for each and the cost of a frame relative to an in-order one (before the gap
bit set, filling and pruning the window in Python made a jumping frame cost about 30×).

    python benchmarks/sequence.py
"""

from __future__ import annotations

import time

import numpy as np

from suitlink.protocol import Decoder, RawFrame, encode


def stream(seqs: list[int]) -> bytes:
    msg = RawFrame.from_slots(np.zeros((17, 9), np.int16))
    return b"".join(encode(msg, seq=s & 0xFFFF, time_us=i * 1000) for i, s in enumerate(seqs))


def rate(data: bytes, frames: int, repeat: int = 5) -> float:
    best = float("inf")
    for _ in range(repeat):
        d = Decoder()
        t0 = time.perf_counter()
        for i in range(0, len(data), 4096):
            d.feed(data[i:i + 4096])
        best = min(best, time.perf_counter() - t0)
    return frames / best


def main() -> None:
    n = 20_000
    cases = {
        "in order": list(range(n)),
        "jump 2000 every frame": [k * 2000 for k in range(n)],
        "2 of 5 late (from 65533)": [s for k in range(n // 5)
                                 for s in (65533 + 5 * k, 65534 + 5 * k, 1 + 5 * k, 65535 + 5 * k,
                                           5 * k)],
    }
    rates = {name: rate(stream(seqs), len(seqs)) for name, seqs in cases.items()}
    base = rates["in order"]
    print(f"\n17-sensor RAW_FRAMEs, 4 KiB chunks, best of 5 ({n} frames each)\n")
    for name, r in rates.items():
        print(f"{name:<24} {r:>10,.0f} frames/s   cost × {base / r:5.2f} of in-order")


if __name__ == "__main__":
    main()
