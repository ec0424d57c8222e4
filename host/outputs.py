"""Where poses go: UDP destinations, rate-limited, never blocking, never raising.

:class:`UdpOutput` owns one socket and sends each pose it is given to every destination, at most
``rate_hz`` times a second (the newest pose wins; older ones are dropped and counted). A
destination that is unreachable, refuses or does not exist costs a counted send error, never an
exception and never a stall.
"""

from __future__ import annotations

import socket
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

from ..fusion.skeleton import BodyModel
from . import mxtp, native, vmc
from .addresses import parse_address
from .pipeline import Pose

#: encoder(pose, sequence, wall-clock µs, body model) → datagram
Encoder = Callable[[Pose, int, int, BodyModel], bytes]


def encode_native(pose: Pose, seq: int, wall_us: int, model: BodyModel, actor: int = 0) -> bytes:
    root, rot = pose.unity()
    flags = (native.FLAG_CALIBRATED if pose.calibrated else 0) | \
        (native.FLAG_FROM_DEVICE if pose.from_device else 0) | \
        (native.FLAG_SENSOR_MISSING if not pose.present.all() else 0)
    return native.encode(seq, pose.device_time_us, wall_us, flags, root, rot, actor)


FORMATS: dict[str, tuple[Encoder, int]] = {
    "native": (encode_native, 9750),
    "vmc": (vmc.encode_bundle, 39539),
    "vmc-tpose": (partial(vmc.encode_bundle, rest="tpose"), 39539),  # for VRM avatars
    "mxtp": (mxtp.encode, 9763),
}

__all__ = ["FORMATS", "OutputStats", "UdpOutput", "make_outputs", "parse_address"]


@dataclass
class OutputStats:
    sent: int = 0
    send_errors: int = 0
    skipped: int = 0  #: poses not sent because the output rate is lower than the sample rate


class UdpOutput:
    """Datagrams of one format (native, vmc, mxtp) to one or more destinations."""

    def __init__(self, destinations: list[tuple[str, int]], rate_hz: float = 60.0,
                 fmt: str = "native", model: BodyModel | None = None, actor: int = 0) -> None:
        if fmt not in FORMATS:
            raise ValueError(f"unknown output format {fmt!r}; choose from {', '.join(FORMATS)}")
        self.format = fmt
        self.encoder = FORMATS[fmt][0]
        if actor and fmt in ("native", "mxtp"):  # the formats with a field for it
            self.encoder = partial(self.encoder, actor=actor)  # type: ignore[call-arg]
        self.model = model or BodyModel.from_height(1.75)
        if not destinations:
            raise ValueError("an output needs at least one destination")
        if not 0 < rate_hz <= 2000:
            raise ValueError(f"output rate {rate_hz} Hz is outside (0, 2000]")
        self.destinations = destinations
        self.name = f"{fmt} " + ",".join(f"{h}:{pt}" for h, pt in destinations)
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        # one socket per destination: an ICMP "port unreachable" from one destination is
        # reported on the next send of the socket it came to, and must not cost another one
        self.socks = [self._socket() for _ in destinations]
        self.stats = OutputStats()
        self._seq = 0
        self._next_s = 0.0

    def on_pose(self, pose: Pose, now_s: float, wall_us: int) -> bool:
        return self.offer(pose, now_s, wall_us)

    def offer(self, pose: Pose, now_s: float, wall_us: int) -> bool:
        """Send ``pose`` if this output is due at ``now_s``; True if it went out."""
        if now_s < self._next_s:
            self.stats.skipped += 1
            return False
        self._next_s = max(self._next_s + self.period_s, now_s - self.period_s)
        data = self.encoder(pose, self._seq, wall_us, self.model)
        self._seq += 1
        for sock, dest in zip(self.socks, self.destinations, strict=True):
            try:
                sock.sendto(data, dest)
                self.stats.sent += 1
            except OSError:  # unreachable, refused, buffer full: counted, never fatal
                self.stats.send_errors += 1
        return True

    @staticmethod
    def _socket() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        return s

    def close(self) -> None:
        for s in self.socks:
            s.close()


def make_outputs(destinations: dict[str, tuple[tuple[str, int], ...]], rate_hz: float,
                 model: BodyModel, actor: int = 0) -> list[UdpOutput]:
    """One output per format that has destinations (``{"native": (...), "vmc": ..., ...}``);
    ``actor`` (a studio's actor id) goes into the formats that carry one (native, MXTP)."""
    return [UdpOutput(list(dests), rate_hz, fmt, model, actor)
            for fmt, dests in destinations.items() if dests]
