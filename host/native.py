"""The native UDP datagram for Unity (docs/outputs.md): one pose, fixed size, checksummed.

Little-endian, 412 bytes::

    0    4  magic b"SLK1"
    4    1  version: 1, or 2 when the datagram names an actor
    5    1  flags: bit 0 calibrated, bit 1 orientations from the router, bit 2 a sensor missing
    6    2  version 1: segment count (23, u16); version 2: segment count (u8), actor id (u8)
    8    4  sequence number (u32, per destination, +1 per datagram)
    12   8  device time of the sample, µs (u64, unwrapped)
    20   8  host time the datagram was sent, µs since the Unix epoch (u64)
    28  12  root position, Unity metres (f32 x, y, z)
    40 368  23 local rotations, Unity frame, f32 (x, y, z, w) — Unity's own order
    408  4  CRC-32 (zlib) of bytes 0..407

Local rotations are parent-relative (the root's is global), in the segment order of
docs/fusion.md, converted to Unity's left-handed Y-up frame. Version 2 differs only in byte 7:
a studio's actor id (1..255). Actor 0 (a single suit) is sent as version 1, so a receiver that
knows only version 1 reads a single suit's datagrams as before.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..fusion.skeleton import SEGMENTS

__all__ = ["DATAGRAM_SIZE", "MAGIC", "NativeDatagram", "NativeError", "decode", "encode"]

MAGIC = b"SLK1"
VERSION = 1
VERSION_ACTOR = 2
_HEAD = struct.Struct("<4sBBHIQQ3f")
N_SEG = len(SEGMENTS)
DATAGRAM_SIZE = _HEAD.size + N_SEG * 16 + 4
FLAG_CALIBRATED = 1
FLAG_FROM_DEVICE = 2
FLAG_SENSOR_MISSING = 4


class NativeError(ValueError):
    """A datagram that is not a valid native pose; says what is wrong."""


@dataclass(frozen=True)
class NativeDatagram:
    seq: int
    device_time_us: int
    host_time_us: int
    flags: int
    root: npt.NDArray[np.float32]  #: (3,) Unity metres
    rotations_xyzw: npt.NDArray[np.float32]  #: (23, 4) Unity order x, y, z, w
    actor: int = 0  #: the studio's actor id (0: a single suit, version 1)


def encode(seq: int, device_time_us: int, host_time_us: int, flags: int,
           root_unity: npt.ArrayLike, q_local_unity_wxyz: npt.ArrayLike, actor: int = 0) -> bytes:
    if not 0 <= actor <= 255:
        raise ValueError(f"actor id {actor} is outside 0..255")
    q = np.asarray(q_local_unity_wxyz, np.float32).reshape(N_SEG, 4)[:, [1, 2, 3, 0]]
    r = np.asarray(root_unity, np.float32).reshape(3)
    version = VERSION_ACTOR if actor else VERSION
    head = _HEAD.pack(MAGIC, version, flags & 0xFF, N_SEG | actor << 8, seq & 0xFFFFFFFF,
                      device_time_us & 0xFFFFFFFFFFFFFFFF, host_time_us & 0xFFFFFFFFFFFFFFFF,
                      *r.tolist())
    body = head + q.astype("<f4").tobytes()
    return body + struct.pack("<I", zlib.crc32(body))


def decode(data: bytes) -> NativeDatagram:
    if len(data) != DATAGRAM_SIZE:
        raise NativeError(f"datagram of {len(data)} bytes, expected {DATAGRAM_SIZE}")
    if data[:4] != MAGIC:
        raise NativeError(f"bad magic {data[:4]!r}")
    (crc,) = struct.unpack_from("<I", data, DATAGRAM_SIZE - 4)
    if zlib.crc32(data[:-4]) != crc:
        raise NativeError("CRC mismatch")
    _, version, flags, count, seq, dev_us, host_us, x, y, z = _HEAD.unpack_from(data)
    actor = 0
    if version == VERSION_ACTOR:
        count, actor = count & 0xFF, count >> 8
    if version not in (VERSION, VERSION_ACTOR) or count != N_SEG:
        raise NativeError(f"version {version} with {count} segments is not understood")
    q = np.frombuffer(data, "<f4", N_SEG * 4, _HEAD.size).reshape(N_SEG, 4)
    return NativeDatagram(seq, dev_us, host_us, flags, np.array([x, y, z], np.float32), q.copy(),
                          actor)
