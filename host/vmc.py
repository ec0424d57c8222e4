"""VMC protocol output (OSC over UDP): what existing Unity VMC receivers (EVMC4U and others)
apply to a humanoid avatar without any suitlink code.

One OSC bundle per frame, in the order receivers expect: ``/VMC/Ext/T f`` (seconds),
``/VMC/Ext/OK i`` (1: loaded), ``/VMC/Ext/Root/Pos s f×7`` ("root", position, quaternion) and a
``/VMC/Ext/Bone/Pos s f×7`` per mapped Unity ``HumanBodyBones`` name (local position and
rotation). Units and axes are Unity's: metres, Y up, left-handed, quaternions (x, y, z, w).
Segments without a humanoid bone (L5) fold into the next mapped bone's local rotation.

Rest pose: a receiver writes these local rotations straight into the avatar's bones, so they
are relative to the avatar's rest. ``rest="npose"`` (the default) is for an avatar whose bones
are all aligned to the world with the arms down; ``rest="tpose"`` is for VRM models, whose
normalized bones are the identity in a T-pose (arms level along ±X, palms down): each arm bone's
rotation is taken relative to its T-pose direction, so an N-pose arrives as the arms hanging.
"""

from __future__ import annotations

import struct

import numpy as np
import numpy.typing as npt

from ..fusion.quaternion import conj, mul, rotate
from ..fusion.skeleton import PARENTS, SEGMENTS, BodyModel, unity_local_rotation
from .pipeline import Pose

__all__ = ["BONES", "encode_bundle", "osc_message", "parse_bundle"]

#: suitlink segment → Unity HumanBodyBones
BONES: dict[str, str] = {
    "Pelvis": "Hips", "L3": "Spine", "T12": "Chest", "T8": "UpperChest", "Neck": "Neck",
    "Head": "Head",
    "RightShoulder": "RightShoulder", "RightUpperArm": "RightUpperArm",
    "RightForeArm": "RightLowerArm", "RightHand": "RightHand",
    "LeftShoulder": "LeftShoulder", "LeftUpperArm": "LeftUpperArm",
    "LeftForeArm": "LeftLowerArm", "LeftHand": "LeftHand",
    "RightUpperLeg": "RightUpperLeg", "RightLowerLeg": "RightLowerLeg",
    "RightFoot": "RightFoot", "RightToe": "RightToes",
    "LeftUpperLeg": "LeftUpperLeg", "LeftLowerLeg": "LeftLowerLeg",
    "LeftFoot": "LeftFoot", "LeftToe": "LeftToes",
}
_MAPPED = [SEGMENTS.index(s) for s in BONES]


def _mapped_parent(i: int) -> int:
    p = PARENTS[i]
    while p >= 0 and SEGMENTS[p] not in BONES:
        p = PARENTS[p]
    return p


_ANCESTOR = {i: _mapped_parent(i) for i in _MAPPED}
assert _MAPPED[0] == 0  # the Hips come first: their rotation is the root's own
_CHILDREN = np.array(_MAPPED[1:])
_ANCESTORS = np.array([_ANCESTOR[i] for i in _MAPPED[1:]])
_BODY_TO_UNITY = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
REST_POSES = ("npose", "tpose")


def _t_to_n() -> npt.NDArray[np.float64]:
    """Per mapped bone (Unity axes, w first): the world rotation taking the bone from its
    T-pose rest to its N-pose one — the right arm's 90° down about forward (+x to −y), the
    left arm's the other way; the identity for every other bone."""
    out = np.tile([1.0, 0.0, 0.0, 0.0], (len(_MAPPED), 1))
    h = np.sqrt(0.5)
    for k, i in enumerate(_MAPPED):
        name = SEGMENTS[i]
        if name.endswith(("UpperArm", "ForeArm", "Hand")):
            out[k] = [h, 0.0, 0.0, -h if name.startswith("Right") else h]
    return out


_T_TO_N = _t_to_n()
_T_TO_N_PARENT = _T_TO_N[[_MAPPED.index(a) for a in _ANCESTORS]]


def _pad(b: bytes) -> bytes:
    return b + b"\x00" * (4 - len(b) % 4)


def osc_message(address: str, *args: int | float | str) -> bytes:
    tags = ","
    payload = b""
    for a in args:
        if isinstance(a, str):
            tags += "s"
            payload += _pad(a.encode())
        elif isinstance(a, int):
            tags += "i"
            payload += struct.pack(">i", a)
        else:
            tags += "f"
            payload += struct.pack(">f", a)
    return _pad(address.encode()) + _pad(tags.encode()) + payload


def _bundle(messages: list[bytes]) -> bytes:
    out = _pad(b"#bundle") + struct.pack(">Q", 1)  # time tag 1: immediately
    for m in messages:
        out += struct.pack(">i", len(m)) + m
    return out


def _local_offsets(model: BodyModel) -> dict[int, npt.NDArray[np.float64]]:
    """Each mapped bone's origin relative to its mapped parent, N-pose, Unity axes (metres)."""
    out = {}
    for i in _MAPPED:
        off = np.zeros(3)
        j = i
        while j != _ANCESTOR[i] and j > 0:
            off += model.offsets_m[j]
            j = PARENTS[j]
        out[i] = _BODY_TO_UNITY @ off
    return out


def _t_pose_offsets(offsets: dict[int, npt.NDArray[np.float64]]) -> dict[int, npt.NDArray[np.float64]]:
    """The same offsets with the arms raised: a bone whose parent is an arm bone sits along
    the parent's T-pose direction."""
    out = dict(offsets)
    for k, i in enumerate(_MAPPED[1:]):
        out[i] = rotate(conj(_T_TO_N_PARENT[k]), offsets[i])
    return out


_OFFSET_CACHE: dict[tuple[float, str], dict[int, npt.NDArray[np.float64]]] = {}


def encode_bundle(pose: Pose, seq: int, wall_us: int, model: BodyModel,
                  rest: str = "npose") -> bytes:
    key = (model.height_m, rest)
    if key not in _OFFSET_CACHE:
        n_pose = _local_offsets(model)
        _OFFSET_CACHE[key] = _t_pose_offsets(n_pose) if rest == "tpose" else n_pose
    offsets = _OFFSET_CACHE[key]
    root_pos, rot = pose.unity()
    # loaded, and the calibration state: 3 calibrated, 0 not yet (normal mode)
    msgs = [osc_message("/VMC/Ext/T", pose.device_time_us / 1e6),
            osc_message("/VMC/Ext/OK", 1, 3 if pose.calibrated else 0, 0)]
    msgs.append(osc_message("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))
    # every bone's rotation relative to its nearest mapped ancestor, in one call
    g = pose.q_global
    local = unity_local_rotation(mul(conj(g[_ANCESTORS]), g[_CHILDREN]))
    if rest == "tpose":  # relative to the T-pose rests: T2N(parent)⁻¹ · local · T2N(bone)
        local = mul(mul(conj(_T_TO_N_PARENT), local), _T_TO_N[1:])
    elif rest != "npose":
        raise ValueError(f"VMC rest pose {rest!r}: npose or tpose")
    for k, i in enumerate(_MAPPED):
        p, q = (root_pos, rot[0]) if i == 0 else (offsets[i], local[k - 1])
        msgs.append(osc_message("/VMC/Ext/Bone/Pos", BONES[SEGMENTS[i]], *(float(v) for v in p),
                                float(q[1]), float(q[2]), float(q[3]), float(q[0])))
    return _bundle(msgs)


def parse_bundle(data: bytes) -> list[tuple[str, list[object]]]:
    """Our own reader (the tests also read with python-osc): [(address, args), ...]."""
    if not data.startswith(b"#bundle\x00"):
        raise ValueError("not an OSC bundle")
    pos = 16
    out = []
    while pos < len(data):
        (size,) = struct.unpack_from(">i", data, pos)
        pos += 4
        out.append(_parse_message(data[pos:pos + size]))
        pos += size
    return out


def _string(data: bytes, pos: int) -> tuple[str, int]:
    end = data.index(b"\x00", pos)
    return data[pos:end].decode(), (end // 4 + 1) * 4


def _parse_message(m: bytes) -> tuple[str, list[object]]:
    addr, pos = _string(m, 0)
    tags, pos = _string(m, pos)
    args: list[object] = []
    for t in tags[1:]:
        if t == "s":
            s, pos = _string(m, pos)
            args.append(s)
        elif t == "i":
            args.append(struct.unpack_from(">i", m, pos)[0])
            pos += 4
        elif t == "f":
            args.append(struct.unpack_from(">f", m, pos)[0])
            pos += 4
        else:
            raise ValueError(f"OSC type tag {t!r} not understood")
    return addr, args
