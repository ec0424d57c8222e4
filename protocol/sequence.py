"""Sequence numbers and device time: the wrap rules of the spec, and loss accounting.

A sender numbers its frames 0, 1, 2, ... modulo 2^16. A receiver compares a new number with the
newest one it has seen: a forward distance below 2^15 means frames in between are missing; any other
distance means the frame is late (reordered), a duplicate, or — when it is further back than the
tracking window or carries the SEQ_RESET flag — that the sender restarted its counter.

Device time is a u32 count of microseconds that wraps after 2^32 µs (71.6 minutes); it is unwrapped
the same way, by the forward distance modulo 2^32.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["SEQ_MODULUS", "TIME_MODULUS", "SequenceTracker", "TimeUnwrapper", "seq_distance"]

SEQ_MODULUS = 1 << 16
TIME_MODULUS = 1 << 32


def seq_distance(newer: int, older: int) -> int:
    """Forward distance from ``older`` to ``newer`` modulo 2^16, in -2^15 .. 2^15 - 1."""
    d = (newer - older) & 0xFFFF
    return d - SEQ_MODULUS if d >= 0x8000 else d


@dataclass
class SequenceTracker:
    """Counts frames lost, late and duplicated from their sequence numbers.

    ``lost`` is the number of frames currently believed lost: it rises when a gap opens and falls
    when a late frame fills one. A gap older than ``window`` frames is final. The open gaps are
    one integer used as a bit set relative to the newest number (bit ``b`` set: frame
    ``newest - b`` is missing), so every operation costs the same few big-integer steps however
    far a sequence number jumps, and distances are taken modulo 2^16, so a late frame is
    recognised across the 65535 → 0 wrap like anywhere else.
    """

    window: int = 1024
    lost: int = 0
    late: int = 0
    duplicates: int = 0
    resets: int = 0
    newest: int | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.window < 0x8000:
            raise ValueError(f"window must be in 1..32767, got {self.window}")
        #: the open gaps as a bit set: bit b means frame (newest - b) mod 2^16 has not arrived
        self.gaps = 0
        self._keep = ((1 << (self.window + 1)) - 1) & ~1

    def accept(self, seq: int, reset: bool = False) -> bool:
        """Account for frame ``seq``; False means it is a duplicate and must not be processed."""
        newest = self.newest
        if newest is None:
            self._restart(seq)
            return True
        if reset and seq != (newest + 1) & 0xFFFF:
            # A sender that restarted its counter (a consecutive flagged frame is just the next).
            self.resets += 1
            self._restart(seq)
            return True
        d = (seq - newest) & 0xFFFF
        if d == 0:
            self.duplicates += 1
            return False
        if d < 0x8000:
            gap = d - 1
            self.lost += gap
            moved = self.gaps << d if d <= self.window else 0
            self.gaps = (moved | (((1 << min(gap, self.window)) - 1) << 1)) & self._keep
            self.newest = seq
            return True
        back = SEQ_MODULUS - d
        if back > self.window:
            self.resets += 1
            self._restart(seq)
            return True
        bit = 1 << back
        if self.gaps & bit:
            self.gaps &= ~bit
            self.lost -= 1
            self.late += 1
            return True
        self.duplicates += 1
        return False

    @property
    def open_gaps(self) -> int:
        """How many missing frames are still inside the window (late arrivals can fill them)."""
        return self.gaps.bit_count()

    def missing(self) -> list[int]:
        """The missing sequence numbers still inside the window, oldest first."""
        if self.newest is None:
            return []
        g, n = self.gaps, self.newest
        return [(n - b) & 0xFFFF for b in range(self.window, 0, -1) if g >> b & 1]

    def accept_in_order(self, seq: int) -> None:
        """Bookkeeping for an in-order frame whose ``newest`` the caller already set."""
        self.gaps = (self.gaps << 1) & self._keep

    def accept_run(self, count: int, newest: int) -> None:
        """Bookkeeping for ``count`` consecutive in-order frames ending at ``newest`` (what
        ``count`` calls of :meth:`accept` would do; the caller checked they are in order)."""
        self.newest = newest
        if self.gaps:
            self.gaps = (self.gaps << count) & self._keep

    def _restart(self, seq: int) -> None:
        self.newest = seq
        self.gaps = 0


@dataclass
class TimeUnwrapper:
    """Turns wrapping u32 device microseconds into a monotonic count.

    A step backwards of less than half the wrap period is returned as a small negative step (a
    reordered frame), not taken for a wrap, and does not move the reference.
    """

    last_raw: int | None = None
    last: int = 0

    def unwrap(self, time_us: int) -> int:
        if self.last_raw is None:
            self.last_raw = time_us
            self.last = time_us
            return time_us
        d = (time_us - self.last_raw) & 0xFFFFFFFF
        if d >= 0x80000000:
            d -= TIME_MODULUS
        value = self.last + d
        if d > 0:
            self.last_raw = time_us
            self.last = value
        return value

    def reset(self) -> None:
        self.last_raw = None
        self.last = 0
