"""Faults on demand, and the count of the damage each one did.

A :class:`FaultPlan` is parsed from a spec such as
``"bitflip=1e-4,junk=0.5,stall=0.3@4,linkdrop=2@10,reboot@20,dropout=5:3-6,magnet=8:10-25"``
(times in seconds since the emulator started, on the host's clock):

=====================  ==============================================================
``bitflip=P``          each byte of a frame body has one bit flipped with probability P
``drop=P``             each byte of a frame body is lost with probability P
``junk=R``             R bursts per second of 1–32 random non-zero bytes between frames
``stall=D@T``          from T, nothing is sent for D s; then all of it at once
``linkdrop=D@T``       from T, the link is down for D s: both directions lost
``reboot@T``           the router power-cycles at T (sequence 0, clock 0, no session)
``dropout=S:T1-T2``    sensor S is out of radio range from T1 to T2
``magnet=S:T1-T2``     a magnet (about 80 µT) sits by sensor S from T1 to T2
``loss=P``             each sensor sample is lost on the radio with probability P
``drift=PPM``          the router's clock runs fast by PPM parts per million
``jitter=US``          the sample instants wander by US µs (standard deviation)
=====================  ==============================================================

Byte faults hit frame bodies only, never the 0x00 delimiters, so each damaged frame costs the
host exactly one frame: what :class:`FaultCounters` says was damaged is what the host must find
missing. Several ``stall``, ``linkdrop``, ``reboot``, ``dropout`` and ``magnet`` items may be
given.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

__all__ = ["FaultCounters", "FaultError", "FaultPlan", "LinkFaults"]


class FaultError(ValueError):
    """A fault spec that cannot be read; names the item and the problem."""


@dataclass(frozen=True)
class Window:
    start_s: float
    end_s: float
    sensor: int = -1

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s


@dataclass(frozen=True)
class FaultPlan:
    bitflip: float = 0.0
    drop: float = 0.0
    junk_per_s: float = 0.0
    loss: float = 0.0
    drift_ppm: float = 0.0
    jitter_us: float = 0.0
    stalls: tuple[Window, ...] = ()
    link_drops: tuple[Window, ...] = ()
    reboots: tuple[float, ...] = ()
    dropouts: tuple[Window, ...] = ()
    magnets: tuple[Window, ...] = ()

    @classmethod
    def parse(cls, spec: str) -> FaultPlan:
        """Read a spec string, or ``@FILE`` for a scenario file with one item per line."""
        if spec.startswith("@"):
            path = Path(spec[1:])
            try:
                text = path.read_text(encoding="utf-8")
            except OSError as e:
                raise FaultError(f"{path}: cannot read the scenario file ({e})") from None
            items = [ln.split("#", 1)[0].strip() for ln in text.splitlines()]
        else:
            items = [s.strip() for s in spec.split(",")]
        kw: dict[str, object] = {}
        lists: dict[str, list[object]] = {"stalls": [], "link_drops": [], "reboots": [],
                                          "dropouts": [], "magnets": []}
        for item in filter(None, items):
            key, sep, value = item.partition("=")
            try:
                if key.startswith("reboot@"):
                    lists["reboots"].append(_seconds(key[7:]))
                elif key in ("bitflip", "drop", "loss"):
                    p = float(value)
                    if not 0 <= p < 1:  # NaN fails this too
                        raise FaultError(f"{item!r}: a probability must be in [0, 1)")
                    kw[key] = p
                elif key == "junk":
                    kw["junk_per_s"] = _nonneg(value, item)
                elif key == "drift":
                    ppm = float(value)
                    if not (np.isfinite(ppm) and abs(ppm) <= 10_000):
                        raise FaultError(f"{item!r}: clock drift must be within ±10000 ppm")
                    kw["drift_ppm"] = ppm
                elif key == "jitter":
                    kw["jitter_us"] = _nonneg(value, item)
                elif key in ("stall", "linkdrop"):
                    dur, at, when = value.partition("@")
                    if not at:
                        raise FaultError(f"{item!r}: expected {key}=SECONDS@TIME")
                    t0, d = _seconds(when), _seconds(dur)
                    lists["stalls" if key == "stall" else "link_drops"].append(
                        Window(t0, t0 + d))
                elif key in ("dropout", "magnet"):
                    s, colon, span = value.partition(":")
                    t1, dash, t2 = span.partition("-")
                    if not (colon and dash):
                        raise FaultError(f"{item!r}: expected {key}=SENSOR:START-END")
                    sensor = int(s)
                    if not 0 <= sensor < 17:
                        raise FaultError(f"{item!r}: sensor must be 0..16")
                    w = Window(_seconds(t1), _seconds(t2), sensor)
                    if w.end_s <= w.start_s:
                        raise FaultError(f"{item!r}: the window ends before it starts")
                    lists["dropouts" if key == "dropout" else "magnets"].append(w)
                else:
                    raise FaultError(f"unknown fault {key!r} in {item!r}")
            except ValueError as e:
                if isinstance(e, FaultError):
                    raise
                raise FaultError(f"{item!r}: {e}") from None
            if not sep and not key.startswith("reboot@"):
                raise FaultError(f"{item!r}: expected NAME=VALUE")
        return cls(**kw, **{k: tuple(v) for k, v in lists.items()})  # type: ignore[arg-type]


def _seconds(text: str) -> float:
    v = float(text)
    if not (np.isfinite(v) and v >= 0):
        raise ValueError(f"time {text!r} must be a non-negative number of seconds")
    return v


def _nonneg(text: str, item: str) -> float:
    v = float(text)
    if not (np.isfinite(v) and v >= 0):
        raise FaultError(f"{item!r}: must not be negative, and finite")
    return v


@dataclass
class FaultCounters:
    """What was injected, to be compared with what the host saw."""

    frames_sent: int = 0  #: frames the router produced (before link faults)
    frames_damaged: int = 0  #: frames with a flipped or dropped byte
    bits_flipped: int = 0
    bytes_dropped: int = 0
    junk_bursts: int = 0
    junk_bytes: int = 0
    stalls: int = 0
    link_drops: int = 0
    frames_lost_link: int = 0  #: frames sent while the link was down
    reboots: int = 0
    radio_lost: int = 0  #: sensor samples lost on the radio (random loss)
    dropout_samples: int = 0  #: sensor samples missing because of a dropout fault
    magnet_samples: int = 0  #: sensor samples taken beside a magnet
    per_sensor_missing: npt.NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(17, np.int64))  #: per slot, either cause

    def as_dict(self) -> dict[str, object]:
        out = asdict(self)
        out["per_sensor_missing"] = self.per_sensor_missing.tolist()
        return out


class LinkFaults:
    """Applies the byte-level faults of a plan to the router's output, counting the damage."""

    def __init__(self, plan: FaultPlan, counters: FaultCounters, seed: int) -> None:
        self.plan = plan
        self.c = counters
        self.rng = np.random.default_rng(seed)
        self._held = bytearray()
        self._stalled: set[int] = set()
        self._dropped: set[int] = set()

    def link_down(self, t_s: float) -> bool:
        for i, w in enumerate(self.plan.link_drops):
            if w.active(t_s):
                if i not in self._dropped:
                    self._dropped.add(i)
                    self.c.link_drops += 1
                return True
        return False

    def apply(self, wire: bytes, t_s: float, dt_s: float) -> bytes:
        """The bytes that reach the link for this slice of time (``dt_s`` long)."""
        p = self.plan
        frames = [b for b in wire.split(b"\x00") if b]
        if self.link_down(t_s):
            self.c.frames_lost_link += len(frames)
            return b""
        out = bytearray()
        for body in frames:
            out += b"\x00" + self._damage(body) + b"\x00"
        if p.junk_per_s and self.rng.random() < p.junk_per_s * dt_s:
            junk = self.rng.integers(1, 256, int(self.rng.integers(1, 33)), dtype=np.uint8)
            out += b"\x00" + junk.tobytes() + b"\x00"
            self.c.junk_bursts += 1
            self.c.junk_bytes += junk.size
        for i, w in enumerate(p.stalls):
            if w.active(t_s):
                if i not in self._stalled:
                    self._stalled.add(i)
                    self.c.stalls += 1
                self._held += out
                return b""
        if self._held:
            out = self._held + out
            self._held = bytearray()
        return bytes(out)

    def _damage(self, body: bytes) -> bytes:
        p = self.plan
        if not (p.bitflip or p.drop):
            return body
        arr = np.frombuffer(body, np.uint8).copy()
        damaged = False
        if p.bitflip:
            hit = np.flatnonzero(self.rng.random(arr.size) < p.bitflip)
            for i in hit:
                bit = np.uint8(1 << int(self.rng.integers(0, 8)))
                if arr[i] == bit:  # never make a delimiter: flip another bit instead
                    bit = np.uint8(0x02 if bit == 0x01 else 0x01)
                arr[i] ^= bit
                self.c.bits_flipped += 1
                damaged = True
        if p.drop:
            keep = self.rng.random(arr.size) >= p.drop
            if not keep.all():
                self.c.bytes_dropped += int((~keep).sum())
                arr = arr[keep]
                damaged = True
        if damaged:
            self.c.frames_damaged += 1
        return arr.tobytes()
