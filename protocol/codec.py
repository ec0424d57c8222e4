"""Framing and the codec: messages to bytes, and bytes (in any chunks) back to messages.

On the wire every frame is ``00 | COBS(header | payload | CRC-32) | 00``. The header is 12 bytes::

    offset size field
    0      1    version   major << 4 | minor
    1      1    msg_type
    2      1    flags     bit 0 RESPONSE, bit 1 SEQ_RESET, others zero
    3      1    reserved  zero on send, ignored on receipt
    4      2    seq       sender's frame counter, mod 2^16
    6      2    ref_seq   with RESPONSE: the seq of the request answered, else 0
    8      4    time_us   sender's clock in µs, mod 2^32

The CRC is ``zlib.crc32`` (CRC-32/ISO-HDLC) of header and payload, appended little-endian, so the
CRC-32 of the whole decoded frame is the constant residue 0x2144DF1C.

:class:`Decoder` never raises for what arrives on the link: it counts what it rejects and returns
every valid frame from the very ``feed`` call that delivers the frame's closing delimiter.

Where the C core is built (suitlink.native), the decoder's hot path — complete, in-order
RAW_FRAMEs — runs in C (native/src/frame.c's checks), a whole chunk per call; every other run of
bytes takes the Python code below, so frames and counters are the same either way (the tests
feed both the same streams).
"""

from __future__ import annotations

import functools
import struct
import zlib
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from enum import IntFlag
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
from cobs import cobs as _cobs_c

from ..native import core as _native
from .catalogue import (
    MESSAGES,
    RAW_ENTRY,
    SENSOR_SLOTS,
    Message,
    MsgType,
    OrientationFrame,
    RawFrame,
)
from .errors import (
    CobsError,
    CrcError,
    EncodeError,
    FrameSizeError,
    PayloadError,
    UnknownMessageError,
    VersionError,
)
from .payload import Malformed, Unknown, decode_payload, encode_payload
from .sequence import SequenceTracker
from .stuffing import decode as cobs_decode
from .stuffing import encode as cobs_encode
from .stuffing import max_encoded_size

__all__ = [
    "CRC_RESIDUE",
    "HEADER",
    "MAX_FRAME",
    "MAX_PAYLOAD",
    "MAX_WIRE",
    "PROTOCOL_MAJOR",
    "PROTOCOL_MINOR",
    "PROTOCOL_VERSION",
    "Batch",
    "Capture",
    "Decoder",
    "DecoderStats",
    "Flags",
    "Frame",
    "decode_capture",
    "decode_frame",
    "encode",
    "encode_frame",
]

PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 0
PROTOCOL_VERSION = PROTOCOL_MAJOR << 4 | PROTOCOL_MINOR

HEADER = struct.Struct("<BBBBHHI")
HEADER_SIZE = HEADER.size
CRC_SIZE = 4
#: Largest decoded frame (header + payload + CRC), in bytes.
MAX_FRAME = 512
MAX_PAYLOAD = MAX_FRAME - HEADER_SIZE - CRC_SIZE
#: Largest stuffed frame between two delimiters.
MAX_WIRE = max_encoded_size(MAX_FRAME)
MIN_WIRE = HEADER_SIZE + CRC_SIZE + 1
CRC_RESIDUE = 0x2144DF1C
_CRC = struct.Struct("<I")
#: pieces from which Decoder.feed takes the C path (benchmarks/decode.py prints the crossover:
#: reads of 8 frames and more are faster there, of 4 or fewer on the Python loop)
_NATIVE_MIN_PIECES = 8
_RAW_HEAD = struct.Struct("<BBBBHHII")  # header + presence mask
_RAW_SIZE = RAW_ENTRY.itemsize
# Slot setters of the frozen RawFrame, for building one without the dataclass __init__ overhead.
_set_mask = RawFrame.__dict__["mask"].__set__
_set_entries = RawFrame.__dict__["entries"].__set__


class Flags(IntFlag):
    RESPONSE = 0x01  #: this frame answers the request whose seq is in ref_seq
    SEQ_RESET = 0x02  #: the sender restarted its counter (first frame after boot or reset)


class Frame(NamedTuple):
    """A decoded frame: the message and its header fields."""

    message: Message | Unknown | Malformed
    seq: int = 0
    time_us: int = 0
    flags: int = 0
    ref_seq: int = 0
    version: int = PROTOCOL_VERSION

    @property
    def msg_type(self) -> int:
        m = self.message
        return m.msg_type if isinstance(m, (Unknown, Malformed)) else int(m.TYPE)

    @property
    def is_response(self) -> bool:
        return bool(self.flags & Flags.RESPONSE)


# -- encoding ---------------------------------------------------------------------------------------


def _wire(msg_type: int, payload: bytes, seq: int, time_us: int, flags: int, ref_seq: int,
          version: int) -> bytes:
    if len(payload) > MAX_PAYLOAD:
        raise EncodeError(f"payload of {len(payload)} bytes exceeds the {MAX_PAYLOAD}-byte limit")
    try:
        head = HEADER.pack(version, msg_type, flags, 0, seq, ref_seq, time_us)
    except struct.error:
        raise EncodeError(
            f"header field out of range: version={version} type={msg_type} flags={flags} "
            f"seq={seq} ref_seq={ref_seq} time_us={time_us}"
        ) from None
    body = head + payload
    return b"\x00" + cobs_encode(body + _CRC.pack(zlib.crc32(body))) + b"\x00"


def encode(
    message: Message,
    *,
    seq: int = 0,
    time_us: int = 0,
    flags: int = 0,
    ref_seq: int = 0,
    version: int = PROTOCOL_VERSION,
) -> bytes:
    """One frame on the wire, with its leading and trailing delimiter.

    Raises :class:`EncodeError` naming the field that is out of range.
    """
    return _wire(int(message.TYPE), encode_payload(message), seq, time_us, flags, ref_seq, version)


def encode_frame(frame: Frame) -> bytes:
    """:func:`encode` for a :class:`Frame` (header fields taken from it)."""
    m = frame.message
    if isinstance(m, (Unknown, Malformed)):
        return _wire(m.msg_type, m.payload, frame.seq, frame.time_us, frame.flags, frame.ref_seq,
                     frame.version)
    return encode(m, seq=frame.seq, time_us=frame.time_us, flags=frame.flags,
                  ref_seq=frame.ref_seq, version=frame.version)


def encode_raw(payload: bytes, msg_type: int, *, seq: int = 0, time_us: int = 0, flags: int = 0,
               ref_seq: int = 0, version: int = PROTOCOL_VERSION) -> bytes:
    """Frame an arbitrary payload (for tests and conformance vectors of unknown or bad messages)."""
    return _wire(msg_type, payload, seq, time_us, flags, ref_seq, version)


# -- strict decoding of one frame ------------------------------------------------------------------


def _split_body(stuffed: bytes) -> bytes:
    n = len(stuffed)
    if n < MIN_WIRE:
        raise FrameSizeError(f"frame of {n} stuffed bytes is shorter than the minimum {MIN_WIRE}")
    if n > MAX_WIRE:
        raise FrameSizeError(f"frame of {n} stuffed bytes is longer than the maximum {MAX_WIRE}")
    body = cobs_decode(stuffed)
    if len(body) < HEADER_SIZE + CRC_SIZE:
        raise FrameSizeError(f"decoded frame of {len(body)} bytes is shorter than header and CRC")
    if zlib.crc32(body) != CRC_RESIDUE:
        got = _CRC.unpack_from(body, len(body) - CRC_SIZE)[0]
        want = zlib.crc32(body[:-CRC_SIZE])
        raise CrcError(f"CRC-32 is 0x{got:08X}, header and payload give 0x{want:08X}")
    return body


def decode_frame(wire: bytes | bytearray | memoryview) -> Frame:
    """Decode exactly one frame (delimiters optional) or raise a :class:`ProtocolError`."""
    data = bytes(wire).strip(b"\x00")
    if b"\x00" in data:
        raise CobsError("more than one frame, or a zero byte inside the frame")
    body = _split_body(data)
    version, msg_type, flags, _, seq, ref_seq, time_us = HEADER.unpack_from(body)
    if version >> 4 != PROTOCOL_MAJOR:
        raise VersionError(
            f"frame speaks protocol {version >> 4}.{version & 15}, this is {PROTOCOL_MAJOR}.x"
        )
    payload = body[HEADER_SIZE:-CRC_SIZE]
    message = decode_payload(msg_type, payload, allow_trailing=(version & 15) > PROTOCOL_MINOR)
    return Frame(message, seq, time_us, flags, ref_seq, version)


# -- the incremental decoder -----------------------------------------------------------------------


@dataclass
class DecoderStats:
    """What a :class:`Decoder` has seen. Every byte fed ends up counted in exactly one place
    (``frame_bytes``, ``junk_bytes``, ``crc_errors``' frames, or the pending buffer)."""

    frames: int = 0  #: valid frames (CRC and version good), whatever their type
    frame_bytes: int = 0  #: stuffed bytes of valid frames
    crc_errors: int = 0  #: well-formed COBS of plausible size whose CRC failed
    crc_error_bytes: int = 0
    junk_bytes: int = 0  #: bytes between delimiters that could not be a frame
    oversize: int = 0  #: runs longer than the maximum frame, discarded
    version_errors: int = 0  #: valid frames of another major version, skipped
    unknown_types: int = 0  #: valid frames of a type not in the catalogue, skipped
    malformed: int = 0  #: known types whose payload did not decode, skipped
    seq_lost: int = 0  #: frames missing by sequence number (net of late arrivals)
    seq_late: int = 0  #: frames that arrived after a later one
    seq_duplicates: int = 0  #: frames seen twice, dropped
    seq_resets: int = 0  #: the sender restarted its counter

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@functools.cache
def _full_frame_dtype(slots: int) -> np.dtype[Any]:
    """A whole decoded RAW_FRAME with every one of ``slots`` sensors present."""
    return np.dtype([
        ("head", "<u4"),  # version, msg_type, flags, reserved
        ("seq", "<u2"), ("ref_seq", "<u2"), ("time_us", "<u4"), ("mask", "<u4"),
        ("entries", RAW_ENTRY, (slots,)), ("crc", "<u4"),
    ])


@dataclass(frozen=True)
class Batch:
    """What :meth:`Decoder.feed_batch` returns: complete RAW_FRAMEs as arrays, the rest as frames.

    ``entries`` is (n, slots) of :data:`RAW_ENTRY` (fields ``acc``, ``gyr``, ``mag``, ``status``);
    ``other`` holds every other frame (other messages, RAW_FRAMEs with sensors missing), in order.
    """

    entries: npt.NDArray[Any]
    seq: npt.NDArray[np.uint16]
    time_us: npt.NDArray[np.uint32]
    flags: npt.NDArray[np.uint8]
    other: tuple[Frame, ...]

    def __len__(self) -> int:
        return len(self.entries)

    def samples(self) -> npt.NDArray[np.int16]:
        """(n, slots, 9) int16: acc xyz, gyr xyz, mag xyz."""
        e = self.entries
        return np.concatenate([e["acc"], e["gyr"], e["mag"]], axis=-1)

    @classmethod
    def empty(cls, slots: int) -> Batch:
        return cls(np.zeros((0, slots), RAW_ENTRY), np.zeros(0, np.uint16), np.zeros(0, np.uint32),
                   np.zeros(0, np.uint8), ())

    @classmethod
    def from_frames(cls, frames: list[Frame], slots: int) -> Batch:
        full = (1 << slots) - 1
        raw = [f for f in frames if isinstance(f.message, RawFrame) and f.message.mask == full]
        other = tuple(f for f in frames
                      if not (isinstance(f.message, RawFrame) and f.message.mask == full))
        if not raw:
            return cls(np.zeros((0, slots), RAW_ENTRY), np.zeros(0, np.uint16),
                       np.zeros(0, np.uint32), np.zeros(0, np.uint8), other)
        blob = b"".join(f.message.entries.tobytes() for f in raw)  # type: ignore[union-attr]
        entries = np.frombuffer(blob, RAW_ENTRY).reshape(len(raw), slots)
        return cls(entries, np.array([f.seq for f in raw], np.uint16),
                   np.array([f.time_us for f in raw], np.uint32),
                   np.array([f.flags for f in raw], np.uint8), other)


class Decoder:
    """Incremental, sans-IO frame decoder.

    ``feed(chunk)`` returns the frames completed by ``chunk``. The result never depends on how the
    stream is split into chunks. Memory is bounded: at most :data:`MAX_WIRE` bytes are kept between
    calls. ``keep_unknown`` and ``keep_invalid`` also return frames of unknown type and frames whose
    payload is malformed (as :class:`Unknown` / :class:`Malformed`), for a device that must answer
    them with a NACK; by default they are counted and skipped.
    """

    def __init__(self, *, keep_unknown: bool = False, keep_invalid: bool = False,
                 track_sequence: bool = True, seq_window: int = 1024,
                 native: bool | None = None) -> None:
        #: the hot path runs in the C core (default: wherever it is built)
        self.native = _native is not None if native is None else native and _native is not None
        #: reads of fewer pieces than this take the Python loop in :meth:`feed`
        self.native_min_pieces = _NATIVE_MIN_PIECES
        self._scratch = (np.empty(64, np.uint16), np.empty(64, np.uint32), np.empty(64, np.uint8))
        self._stats = DecoderStats()
        self.sequence = SequenceTracker(window=seq_window)
        self._seq_before = (0, 0, 0, 0)  # lost, late, duplicates, resets of trackers reset away
        self._keep_unknown = keep_unknown
        self._keep_invalid = keep_invalid
        self._track = track_sequence
        self._pending = b""
        self._discarding = False

    @property
    def stats(self) -> DecoderStats:
        """The counters, with the sequence figures brought up to date."""
        st = self._stats
        tr = self.sequence
        lost, late, dups, resets = self._seq_before
        st.seq_lost, st.seq_late, st.seq_duplicates, st.seq_resets = (
            lost + tr.lost, late + tr.late, dups + tr.duplicates, resets + tr.resets)
        return st

    @property
    def pending(self) -> int:
        """Bytes held back waiting for their closing delimiter."""
        return len(self._pending)

    def reset(self) -> None:
        """Forget partial input and sequence history (after the link was reopened); the
        counters, the sequence figures included, go on."""
        self._pending = b""
        self._discarding = False
        tr = self.sequence
        lost, late, dups, resets = self._seq_before
        self._seq_before = (lost + tr.lost, late + tr.late, dups + tr.duplicates,
                            resets + tr.resets)
        self.sequence = SequenceTracker(window=tr.window)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """The frames completed by ``data``, in order."""
        out: list[Frame] = []
        pieces = self._split(data)
        if pieces:
            # a read of a few frames (a low-latency host) is faster on the Python loop, whose
            # per-call cost is lower; from _NATIVE_MIN_PIECES on, the C path wins
            if self.native and len(pieces) >= self.native_min_pieces:
                self._decode_native(pieces, SENSOR_SLOTS, out, None)
            else:
                self._decode_pieces(pieces, out)
        return out

    def feed_batch(self, data: bytes | bytearray | memoryview, slots: int = SENSOR_SLOTS) -> Batch:
        """Like :meth:`feed`, but RAW_FRAMEs with all ``slots`` sensors come back as one array.

        The common case — a run of complete, in-order RAW_FRAMEs — is checked and decoded with a
        handful of numpy calls for the whole chunk. Anything else in the chunk (other messages,
        frames with sensors missing, CRC failures, gaps) makes the chunk take the per-frame path;
        the result and every counter are the same either way.
        """
        pieces = self._split(data)
        if not pieces:
            return Batch.empty(slots)
        if self.native:
            batch = self._decode_native(pieces, slots, [], [])
            assert batch is not None
            return batch
        pieces = [p for p in pieces if p]
        fast = self._fast_batch(pieces, slots)
        if fast is not None:
            return fast
        out: list[Frame] = []
        self._decode_pieces(pieces, out)
        return Batch.from_frames(out, slots)

    def _fast_batch(self, pieces: list[bytes], slots: int) -> Batch | None:
        """The whole chunk as one array, or None if anything in it needs the per-frame path."""
        if not pieces:
            return Batch.empty(slots)
        dtype = _full_frame_dtype(slots)
        try:
            bodies = list(map(_cobs_c.decode, pieces))
        except _cobs_c.DecodeError:
            return None
        if set(map(len, bodies)) != {dtype.itemsize}:
            return None
        if set(map(zlib.crc32, bodies)) != {CRC_RESIDUE}:
            return None
        rows = np.frombuffer(b"".join(bodies), dtype)
        # version 1.0, RAW_FRAME, no flags (the reserved byte is ignored), every sensor present
        head = rows["head"] & 0x00FFFFFF
        if not (np.all(head == 0x9010) and np.all(rows["mask"] == (1 << slots) - 1)):
            return None
        seq = rows["seq"]
        tracker = self.sequence if self._track else None
        if tracker is not None:
            newest = tracker.newest
            if newest is None or tracker.gaps:
                return None
            first, last = int(seq[0]), int(seq[-1])
            n = len(seq)
            if first != (newest + 1) & 0xFFFF or last != (newest + n) & 0xFFFF:
                return None
            if n > 1 and not np.all(((seq[1:].astype(np.int32) - seq[:-1]) & 0xFFFF) == 1):
                return None
            tracker.newest = last
        stats = self._stats
        stats.frames += len(pieces)
        stats.frame_bytes += sum(map(len, pieces))
        return Batch(rows["entries"], seq, rows["time_us"], (rows["head"] >> 16).astype(np.uint8),
                     ())

    def _decode_native(self, pieces: list[bytes], slots: int, out: list[Frame],
                       batch_other: list[Frame] | None) -> Batch | None:
        """The pieces through the C hot path, each run it does not take through
        :meth:`_decode_pieces`. Frames go to ``out`` in order; with ``batch_other`` (a batch),
        complete RAW_FRAMEs are gathered into one array instead and the rest go there."""
        assert _native is not None
        scan = _native.scan_raw
        n = len(pieces)
        entries = np.empty((n, slots), RAW_ENTRY)  # fresh: the frames returned are views of it
        if batch_other is None:  # header fields are read out as ints: scratch arrays will do
            if len(self._scratch[0]) < n:
                self._scratch = (np.empty(2 * n, np.uint16), np.empty(2 * n, np.uint32),
                                 np.empty(2 * n, np.uint8))
            seq, time_us, flags = self._scratch
        else:
            seq, time_us, flags = np.empty(n, np.uint16), np.empty(n, np.uint32), np.empty(n, np.uint8)
        stats = self._stats
        tracker = self.sequence if self._track else None
        full = (1 << slots) - 1
        row = i = 0
        while i < n:
            newest = -1 if tracker is None else tracker.newest
            if newest is not None:
                i, count, nbytes, last = scan(pieces, i, newest, slots, entries, seq, time_us,
                                              flags, row)
                if count:
                    stats.frames += count
                    stats.frame_bytes += nbytes
                    if tracker is not None:
                        tracker.accept_run(count, last)
                    if batch_other is None:
                        self._emit_raw(entries, seq, time_us, flags, row, count, full, out)
                    row += count
                if i >= n:
                    break
            # a run the C path leaves to Python: junk, another message, a gap, a first frame
            got: list[Frame] = []
            self._decode_pieces(pieces[i:i + 1], got)
            i += 1
            if batch_other is None:
                out += got
                continue
            for fr in got:
                m = fr.message
                if isinstance(m, RawFrame) and m.mask == full:
                    entries[row] = m.entries
                    seq[row], time_us[row], flags[row] = fr.seq, fr.time_us, fr.flags
                    row += 1
                else:
                    batch_other.append(fr)
        if batch_other is None:
            return None
        return Batch(entries[:row], seq[:row], time_us[:row], flags[:row], tuple(batch_other))

    @staticmethod
    def _emit_raw(entries: npt.NDArray[Any], seq: npt.NDArray[np.uint16],
                  time_us: npt.NDArray[np.uint32], flags: npt.NDArray[np.uint8], row: int,
                  count: int, mask: int, out: list[Frame]) -> None:
        new = object.__new__
        tuple_new = tuple.__new__
        append = out.append
        end = row + count
        for e, sq, t, fl in zip(entries[row:end], seq[row:end].tolist(),
                                time_us[row:end].tolist(), flags[row:end].tolist(), strict=True):
            msg = new(RawFrame)
            _set_mask(msg, mask)
            _set_entries(msg, e)
            append(tuple_new(Frame, (msg, sq, t, fl, 0, PROTOCOL_VERSION)))

    def _split(self, data: bytes | bytearray | memoryview) -> list[bytes] | None:
        """Complete pieces between delimiters; keeps the unfinished tail (bounded)."""
        if not data:
            return None
        chunk = bytes(data)
        if b"\x00" not in chunk:
            if self._discarding:
                self._stats.junk_bytes += len(chunk)
                return None
            pending = self._pending + chunk
            if len(pending) > MAX_WIRE:
                self._stats.junk_bytes += len(pending)
                self._stats.oversize += 1
                self._pending = b""
                self._discarding = True
            else:
                self._pending = pending
            return None
        pieces = (self._pending + chunk).split(b"\x00") if self._pending else chunk.split(b"\x00")
        tail = pieces.pop()
        if self._discarding:
            first = pieces[0]
            if first:
                self._stats.junk_bytes += len(first)
            pieces[0] = b""
            self._discarding = False
        if len(tail) > MAX_WIRE:
            self._stats.junk_bytes += len(tail)
            self._stats.oversize += 1
            tail = b""
            self._discarding = True
        self._pending = tail
        return pieces

    def _decode_pieces(self, pieces: list[bytes], out: list[Frame]) -> None:
        # The hot loop: RAW_FRAMEs are decoded inline; everything else goes through _slow().
        stats = self._stats
        crc32 = zlib.crc32
        cobs_dec = _cobs_c.decode
        cobs_err = _cobs_c.DecodeError
        unpack = _RAW_HEAD.unpack_from
        frombuffer = np.frombuffer
        tracker = self.sequence if self._track else None
        new = object.__new__
        tuple_new = tuple.__new__
        append = out.append
        for piece in pieces:
            n = len(piece)
            if n < 37 or n > MAX_WIRE:  # 37: the smallest stuffed RAW_FRAME (header, mask, CRC)
                if piece:
                    self._slow(piece, out)
                continue
            try:
                body = cobs_dec(piece)
            except cobs_err:
                stats.junk_bytes += n
                continue
            if crc32(body) != CRC_RESIDUE:
                stats.crc_errors += 1
                stats.crc_error_bytes += n
                continue
            version, msg_type, flags, _, seq, ref_seq, time_us, mask = unpack(body)
            if msg_type != 0x90 or version != PROTOCOL_VERSION:
                self._valid(body, n, out)
                continue
            count = mask.bit_count()
            if len(body) - 20 != count * _RAW_SIZE:
                self._valid(body, n, out)
                continue
            stats.frames += 1
            stats.frame_bytes += n
            if tracker is not None:
                # In-order frames (nearly all of them) take the fast path; the rest the tracker.
                if seq == ((tracker.newest or 0) + 1) & 0xFFFF and tracker.newest is not None \
                        and not flags & 2:
                    tracker.newest = seq
                    if tracker.gaps:
                        tracker.accept_in_order(seq)
                elif not tracker.accept(seq, bool(flags & 2)):
                    continue
            msg = new(RawFrame)
            _set_mask(msg, mask)
            _set_entries(msg, frombuffer(body, RAW_ENTRY, count, 16))
            append(tuple_new(Frame, (msg, seq, time_us, flags, ref_seq, version)))

    def _slow(self, piece: bytes, out: list[Frame]) -> None:
        """Any piece the hot loop did not take: check size, COBS and CRC, then :meth:`_valid`."""
        stats = self._stats
        n = len(piece)
        if n < MIN_WIRE or n > MAX_WIRE:
            stats.junk_bytes += n
            if n > MAX_WIRE:
                stats.oversize += 1
            return
        try:
            body = _cobs_c.decode(piece)
        except _cobs_c.DecodeError:
            stats.junk_bytes += n
            return
        if len(body) < HEADER_SIZE + CRC_SIZE or zlib.crc32(body) != CRC_RESIDUE:
            stats.crc_errors += 1
            stats.crc_error_bytes += n
            return
        self._valid(body, n, out)

    def _valid(self, body: bytes, n: int, out: list[Frame]) -> None:
        """A frame whose CRC is good: version, sequence, then the payload."""
        stats = self._stats
        version, msg_type, flags, _, seq, ref_seq, time_us = HEADER.unpack_from(body)
        if version >> 4 != PROTOCOL_MAJOR:
            stats.version_errors += 1
            stats.junk_bytes += n
            return
        stats.frames += 1
        stats.frame_bytes += n
        if self._track and not self.sequence.accept(seq, bool(flags & Flags.SEQ_RESET)):
            return
        payload = body[HEADER_SIZE:-CRC_SIZE]
        msg: Message
        try:
            msg = decode_payload(msg_type, payload, allow_trailing=(version & 15) > PROTOCOL_MINOR)
        except UnknownMessageError:
            stats.unknown_types += 1
            if self._keep_unknown:
                out.append(Frame(Unknown(msg_type, payload), seq, time_us, flags, ref_seq, version))
            return
        except PayloadError as exc:
            stats.malformed += 1
            if self._keep_invalid:
                out.append(
                    Frame(Malformed(msg_type, payload, exc), seq, time_us, flags, ref_seq, version)
                )
            return
        out.append(Frame(msg, seq, time_us, flags, ref_seq, version))


# -- batch decoding of a whole capture -------------------------------------------------------------


@dataclass(frozen=True)
class Capture:
    """Every RAW_FRAME of a byte capture as arrays, one row per frame.

    ``samples`` is (N, slots, 9) int16 in the order acc xyz, gyr xyz, mag xyz; absent sensors are
    zero with ``present`` False.
    """

    samples: npt.NDArray[np.int16]
    status: npt.NDArray[np.uint8]
    present: npt.NDArray[np.bool_]
    seq: npt.NDArray[np.uint16]
    time_us: npt.NDArray[np.uint32]
    orientation: npt.NDArray[np.int32]  #: (M, slots, 4) Q1.30 of every ORIENTATION_FRAME
    orientation_time_us: npt.NDArray[np.uint32]
    other: tuple[Frame, ...]  #: every other message, in order
    stats: DecoderStats


def decode_capture(data: bytes | Iterable[bytes], slots: int = SENSOR_SLOTS) -> Capture:
    """Decode a whole capture (bytes, or an iterable of chunks) into arrays.

    Frames whose mask is complete (the common case) are gathered and viewed through one structured
    dtype in a single numpy call; frames with sensors missing are scattered one by one.
    """
    decoder = Decoder()
    chunks = [data] if isinstance(data, (bytes, bytearray, memoryview)) else data
    raw: list[Frame] = []
    orient: list[Frame] = []
    other: list[Frame] = []
    for chunk in chunks:
        for fr in decoder.feed(chunk):
            m = fr.message
            if isinstance(m, RawFrame):
                raw.append(fr)
            elif isinstance(m, OrientationFrame):
                orient.append(fr)
            else:
                other.append(fr)
    n = len(raw)
    full = (1 << slots) - 1
    samples = np.zeros((n, slots, 9), np.int16)
    status = np.zeros((n, slots), np.uint8)
    present = np.zeros((n, slots), bool)
    seq = np.fromiter((f.seq for f in raw), np.uint16, n)
    time_us = np.fromiter((f.time_us for f in raw), np.uint32, n)
    is_full = np.array([f.message.mask == full for f in raw], dtype=np.bool_)  # type: ignore[union-attr]
    idx_full = np.flatnonzero(is_full)
    if idx_full.size:
        blob = b"".join(raw[i].message.entries.tobytes() for i in idx_full)  # type: ignore[union-attr]
        e = np.frombuffer(blob, RAW_ENTRY).reshape(idx_full.size, slots)
        samples[idx_full, :, 0:3] = e["acc"]
        samples[idx_full, :, 3:6] = e["gyr"]
        samples[idx_full, :, 6:9] = e["mag"]
        status[idx_full] = e["status"]
        present[idx_full] = True
    for i in np.flatnonzero(np.logical_not(is_full)):
        m = raw[i].message
        assert isinstance(m, RawFrame)
        samples[i], status[i], present[i] = m.to_slots(slots)
    q = np.zeros((len(orient), slots, 4), np.int32)
    for j, fr in enumerate(orient):
        m = fr.message
        assert isinstance(m, OrientationFrame)
        q[j, m.slots] = m.entries["quat"]
    ot = np.fromiter((f.time_us for f in orient), np.uint32, len(orient))
    return Capture(samples, status, present, seq, time_us, q, ot, tuple(other), decoder.stats)


def message_types() -> dict[int, str]:
    """Type id → name, for tools."""
    return {int(t): MsgType(t).name for t in MESSAGES}
