"""Deliberate protocol misbehaviour, so a conformance suite can be shown to catch each one.

Applied to the router's output frame by frame (re-encoding what the session produced):

===============  ==============================================================
``bad_crc``      every 25th stream frame goes out with a wrong CRC
``skip_seq``     every 50th stream frame skips a sequence number
``wrong_nack``   BAD_PARAMETER NACKs go out as INTERNAL
``late_reply``   every reply is held back 300 ms
``rate_off``     the sample clock runs 5 % slow (timestamps and pace)
===============  ==============================================================
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from ..protocol import Decoder, encode
from ..protocol.catalogue import Nack, NackCode, OrientationFrame, RawFrame
from ..protocol.codec import Frame
from ..protocol.stuffing import decode as unstuff
from ..protocol.stuffing import encode as stuff

__all__ = ["MISBEHAVIOURS", "Misbehaviour"]

MISBEHAVIOURS = ("bad_crc", "skip_seq", "wrong_nack", "late_reply", "rate_off")


@dataclass
class Misbehaviour:
    kinds: frozenset[str]
    _decoder: Decoder = field(default_factory=lambda: Decoder(keep_unknown=True,
                                                              keep_invalid=True))
    _stream_count: int = 0
    _seq_shift: int = 0
    _held: list[tuple[float, bytes]] = field(default_factory=list)

    @classmethod
    def parse(cls, spec: str) -> Misbehaviour:
        kinds = frozenset(filter(None, (s.strip() for s in spec.split(","))))
        unknown = kinds - set(MISBEHAVIOURS)
        if unknown:
            raise ValueError(f"unknown misbehaviour {sorted(unknown)[0]!r}; choose from "
                             f"{', '.join(MISBEHAVIOURS)}")
        return cls(kinds)

    @property
    def rate_factor(self) -> float:
        return 1.05 if "rate_off" in self.kinds else 1.0

    def apply(self, wire: bytes, t_s: float) -> bytes:
        if not self.kinds - {"rate_off"}:
            return wire
        out = bytearray()
        for fr in self._decoder.feed(wire):
            out += self._one(fr, t_s)
        ready = [d for when, d in self._held if when <= t_s]
        self._held = [(when, d) for when, d in self._held if when > t_s]
        for d in ready:
            out += d
        return bytes(out)

    def _one(self, fr: Frame, t_s: float) -> bytes:
        msg = fr.message
        stream = isinstance(msg, (RawFrame, OrientationFrame))
        if stream:
            self._stream_count += 1
            if "skip_seq" in self.kinds and self._stream_count % 50 == 0:
                self._seq_shift += 1
        if "wrong_nack" in self.kinds and isinstance(msg, Nack) and \
                msg.code == NackCode.BAD_PARAMETER:
            msg = Nack(msg.req_type, int(NackCode.INTERNAL), msg.field_index)
        seq = (fr.seq + self._seq_shift) & 0xFFFF
        data = encode(msg, seq=seq, time_us=fr.time_us, flags=fr.flags,  # type: ignore[arg-type]
                      ref_seq=fr.ref_seq, version=fr.version)
        if "bad_crc" in self.kinds and stream and self._stream_count % 25 == 0:
            raw = bytearray(unstuff(data[1:-1]))
            (crc,) = struct.unpack_from("<I", raw, len(raw) - 4)
            struct.pack_into("<I", raw, len(raw) - 4, crc ^ 0x1)
            data = b"\x00" + stuff(bytes(raw)) + b"\x00"
        if "late_reply" in self.kinds and fr.is_response:
            self._held.append((t_s + 0.3, data))
            return b""
        return data
