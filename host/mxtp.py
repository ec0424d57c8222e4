"""An Xsens-compatible MXTP stream: type 02, pose as quaternions, 23 segments, so tools that
read Xsens MVN's network streamer can take suitlink as a source.

Big-endian. A 24-byte header — ``"MXTP02"``, u32 sample counter, u8 datagram counter (bit 7:
last datagram of the sample), u8 item count, u32 time code (ms), u8 character id, u8 body
segment count (23), u8 props (0), u8 finger segments (0), 2 reserved bytes, u16 payload size —
then per segment 32 bytes: i32 segment id (1..23, the order of docs/fusion.md, which is MVN's),
f32 position x y z in centimetres and f32 quaternion w x y z, global, in a Z-up right-handed
frame (x east, y north, z up). Layout after Xsens' published network-streamer description (see
ANCHORS).
"""

from __future__ import annotations

import struct

import numpy as np

from ..fusion.skeleton import SEGMENTS, BodyModel, forward_kinematics
from .pipeline import Pose

__all__ = ["HEADER", "decode", "encode"]

HEADER = struct.Struct(">6sIBBIBBBB2sH")
SEGMENT = struct.Struct(">i3f4f")
N_SEG = len(SEGMENTS)


def encode(pose: Pose, seq: int, wall_us: int, model: BodyModel, actor: int = 0) -> bytes:
    pos_cm = forward_kinematics(pose.q_global, model, pose.root_m) * 100.0
    body = b"".join(SEGMENT.pack(i + 1, *pos_cm[i].tolist(), *pose.q_global[i].tolist())
                    for i in range(N_SEG))
    time_ms = (pose.device_time_us // 1000) & 0xFFFFFFFF
    head = HEADER.pack(b"MXTP02", seq & 0xFFFFFFFF, 0x80, N_SEG, time_ms, actor & 0xFF, N_SEG, 0, 0,
                       b"\x00\x00", len(body))
    return head + body


def decode(data: bytes) -> tuple[dict[str, int], np.ndarray, np.ndarray]:
    """(header fields, (23, 3) positions cm, (23, 4) quaternions w first)."""
    if len(data) < HEADER.size or data[:4] != b"MXTP":
        raise ValueError("not an MXTP datagram")
    (ident, sample, dgram, items, time_ms, char, body, props, fingers, _,
     size) = HEADER.unpack_from(data)
    if ident != b"MXTP02":
        raise ValueError(f"MXTP type {ident[4:]!r}, only 02 is understood")
    if size != len(data) - HEADER.size or size != items * SEGMENT.size:
        raise ValueError(f"payload size {size} does not match {items} segments")
    pos = np.empty((items, 3))
    quat = np.empty((items, 4))
    for k in range(items):
        sid, x, y, z, w, qx, qy, qz = SEGMENT.unpack_from(data, HEADER.size + k * SEGMENT.size)
        if sid != k + 1:
            raise ValueError(f"segment {k} has id {sid}")
        pos[k] = (x, y, z)
        quat[k] = (w, qx, qy, qz)
    return ({"sample": sample, "datagram": dgram, "items": items, "time_ms": time_ms,
             "character": char, "segments": body, "props": props, "fingers": fingers},
            pos, quat)
