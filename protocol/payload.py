"""Payload codecs derived from the catalogue's field tables.

Every message except the two stream frames is encoded and decoded by walking its ``FIELDS``; the
stream frames have hand-written codecs that map the payload straight onto a numpy structured array.
Nothing here knows about framing.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .catalogue import (
    MAX_SENSORS,
    MESSAGES,
    DeviceInfo,
    Field,
    Message,
    OrientationFrame,
    RawFrame,
    Record,
)
from .errors import EncodeError, PayloadError, UnknownMessageError

__all__ = ["Malformed", "Unknown", "decode_payload", "encode_payload", "fixed_size"]

_U32 = struct.Struct("<I")


@dataclass(frozen=True, slots=True)
class Unknown:
    """A frame of a type outside the catalogue (kept only when a decoder is asked to)."""

    msg_type: int
    payload: bytes


@dataclass(frozen=True, slots=True)
class Malformed:
    """A known message type whose payload failed to decode (kept only when asked to)."""

    msg_type: int
    payload: bytes
    error: PayloadError


def _item_struct(f: Field) -> struct.Struct:
    from .catalogue import SCALAR_FORMATS

    return struct.Struct("<" + SCALAR_FORMATS[f.wire] * (1 if f.prefixed or f.text else f.count))


def _record_struct(rec: type[Record]) -> struct.Struct:
    from .catalogue import SCALAR_FORMATS

    return struct.Struct("<" + "".join(SCALAR_FORMATS[f.wire] * f.count for f in rec.FIELDS))


def fixed_size(cls: type[Message]) -> int | None:
    """Payload size of a message with only fixed fields, else None."""
    size = 0
    for f in cls.FIELDS:
        if f.prefixed or f.text or f.record is not None:
            return None
        size += _item_struct(f).size
    return size


# -- encoding ---------------------------------------------------------------------------------------


def _check(cls_name: str, f: Field, value: Any) -> None:
    why = f.check_item(value)
    if why is not None:
        raise EncodeError(f"{cls_name}: {why}")


def _encode_record(rec: Record) -> bytes:
    values: list[Any] = []
    for f in rec.FIELDS:
        v = getattr(rec, f.name)
        _check(type(rec).__name__, f, v)
        values.append(v)
    return _record_struct(type(rec)).pack(*values)


def encode_payload(message: Message) -> bytes:
    """The payload bytes of ``message``; raise :class:`EncodeError` for an out-of-range field."""
    if isinstance(message, (RawFrame, OrientationFrame)):
        return _encode_stream(message)
    cls = type(message)
    name = cls.__name__
    invariant = _invariant(message)
    if invariant is not None:
        raise EncodeError(f"{name}: {invariant}")
    out = bytearray()
    for f in cls.FIELDS:
        value = getattr(message, f.name)
        st = _item_struct(f)
        if f.text:
            if not isinstance(value, str):
                raise EncodeError(f"{name}: {f.name} must be text, got {value!r}")
            raw = value.encode("utf-8")
            if len(raw) > f.max_items:
                raise EncodeError(f"{name}: {f.name} is {len(raw)} bytes, at most {f.max_items}")
            out.append(len(raw))
            out += raw
        elif f.prefixed:
            items = tuple(value)
            if len(items) > f.max_items:
                raise EncodeError(f"{name}: {f.name} has {len(items)} items, at most {f.max_items}")
            out.append(len(items))
            for item in items:
                if f.record is not None:
                    if not isinstance(item, f.record):
                        raise EncodeError(f"{name}: {f.name} items must be {f.record.__name__}")
                    out += _encode_record(item)
                else:
                    _check(name, f, item)
                    out += st.pack(item)
        elif f.count > 1:
            items = tuple(value)
            if len(items) != f.count:
                raise EncodeError(f"{name}: {f.name} needs {f.count} items, got {len(items)}")
            for item in items:
                _check(name, f, item)
            out += st.pack(*items)
        else:
            _check(name, f, value)
            out += st.pack(value)
    return bytes(out)


def _encode_stream(message: RawFrame | OrientationFrame) -> bytes:
    mask = message.mask
    if not isinstance(mask, int) or not 0 <= mask <= 0xFFFFFFFF:
        raise EncodeError(f"{type(message).__name__}: mask={mask!r} is not a u32")
    entries = message.entries
    if entries.dtype != message.ENTRY:
        raise EncodeError(f"{type(message).__name__}: entries must have dtype {message.ENTRY}")
    if entries.shape != (mask.bit_count(),):
        raise EncodeError(
            f"{type(message).__name__}: mask has {mask.bit_count()} bits set "
            f"but there are {entries.shape} entries"
        )
    return _U32.pack(mask) + entries.tobytes()


def _invariant(message: Message) -> str | None:
    if isinstance(message, DeviceInfo) and len(message.placements) != message.sensor_count:
        return (
            f"sensor_count={message.sensor_count} but {len(message.placements)} placements "
            "are listed"
        )
    return None


# -- decoding ---------------------------------------------------------------------------------------


def _bad_length(cls: type[Message] | type[Record], why: str) -> PayloadError:
    msg_type = int(getattr(cls, "TYPE", 0))
    return PayloadError(f"{cls.__name__}: {why}", msg_type=msg_type, bad_length=True)


def _bad_value(cls: type[Message], index: int, why: str) -> PayloadError:
    return PayloadError(
        f"{cls.__name__}: {why}", msg_type=int(cls.TYPE), bad_length=False, field_index=index
    )


def _decode_generic(cls: type[Message], payload: bytes, allow_trailing: bool) -> Message:
    values: dict[str, Any] = {}
    pos = 0
    n = len(payload)
    for index, f in enumerate(cls.FIELDS):
        st = _item_struct(f)
        if f.text or f.prefixed:
            if pos >= n:
                raise _bad_length(cls, f"payload ends before the count of {f.name}")
            count = payload[pos]
            pos += 1
            if count > f.max_items:
                raise _bad_value(cls, index, f"{f.name} has {count} items, at most {f.max_items}")
            if f.text:
                if pos + count > n:
                    raise _bad_length(cls, f"{f.name} claims {count} bytes, {n - pos} left")
                try:
                    values[f.name] = payload[pos : pos + count].decode("utf-8")
                except UnicodeDecodeError as exc:
                    raise _bad_value(cls, index, f"{f.name} is not UTF-8: {exc}") from None
                pos += count
                continue
            if f.record is not None:
                rst = _record_struct(f.record)
                need = count * rst.size
                if pos + need > n:
                    raise _bad_length(cls, f"{f.name} claims {count} records, {n - pos} bytes left")
                records = []
                for _ in range(count):
                    raw = rst.unpack_from(payload, pos)
                    pos += rst.size
                    for rf, rv in zip(f.record.FIELDS, raw, strict=True):
                        why = rf.check_item(rv)
                        if why is not None:
                            raise _bad_value(cls, index, f"{f.name}: {why}")
                    records.append(f.record(*raw))
                values[f.name] = tuple(records)
                continue
            need = count * st.size
            if pos + need > n:
                raise _bad_length(cls, f"{f.name} claims {count} items, {n - pos} bytes left")
            items = struct.unpack_from("<" + st.format[1:] * count, payload, pos)
            pos += need
        else:
            if pos + st.size > n:
                raise _bad_length(cls, f"payload is {n} bytes, too short for {f.name}")
            items = st.unpack_from(payload, pos)
            pos += st.size
        for item in items:
            why = f.check_item(item)
            if why is not None:
                raise _bad_value(cls, index, why)
        if f.prefixed or f.count > 1:
            values[f.name] = tuple(items)
        else:
            values[f.name] = items[0]
    if pos != n and not allow_trailing:
        raise _bad_length(cls, f"payload is {n} bytes, the message takes {pos}")
    message = cls(**values)
    invariant = _invariant(message)
    if invariant is not None:
        raise _bad_value(cls, 255, invariant)
    return message


def _decoder_for_stream(
    cls: type[RawFrame] | type[OrientationFrame],
) -> Callable[[bytes, bool], Message]:
    entry = cls.ENTRY
    size = entry.itemsize

    def decode(payload: bytes, allow_trailing: bool) -> Message:
        n = len(payload)
        if n < 4:
            raise _bad_length(cls, f"payload is {n} bytes, too short for the presence mask")
        mask = _U32.unpack_from(payload)[0]
        count = mask.bit_count()
        need = 4 + count * size
        if n != need and not (allow_trailing and n > need):
            raise _bad_length(
                cls, f"mask has {count} bits set, so the payload is {need} bytes, not {n}"
            )
        if count > MAX_SENSORS:  # pragma: no cover - a u32 mask cannot exceed it
            raise _bad_length(cls, "too many entries")
        entries = np.frombuffer(payload, entry, count, 4)
        return cls(mask=mask, entries=entries)

    return decode


def _generic_decoder(cls: type[Message]) -> Callable[[bytes, bool], Message]:
    def decode(payload: bytes, allow_trailing: bool) -> Message:
        return _decode_generic(cls, payload, allow_trailing)

    return decode


_GENERIC: dict[int, Callable[[bytes, bool], Message]] = {
    int(RawFrame.TYPE): _decoder_for_stream(RawFrame),
    int(OrientationFrame.TYPE): _decoder_for_stream(OrientationFrame),
}
for _t, _cls in MESSAGES.items():
    _GENERIC.setdefault(_t, _generic_decoder(_cls))


def decode_payload(msg_type: int, payload: bytes, *, allow_trailing: bool = False) -> Message:
    """Decode the payload of a message of type ``msg_type``.

    ``allow_trailing`` accepts bytes after the last known field: the rule for frames whose minor
    protocol version is newer than ours (newer minors may only append fields).
    Raises :class:`UnknownMessageError` or :class:`PayloadError`.
    """
    decoder = _GENERIC.get(msg_type)
    if decoder is None:
        raise UnknownMessageError(msg_type)
    return decoder(bytes(payload), allow_trailing)

