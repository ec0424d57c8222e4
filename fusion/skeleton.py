"""The 23-segment skeleton: segment order, the 17-sensor map, a body model scaled from the
subject's height, local and global rotations, forward kinematics and Unity's frame.

Segment order and names are Xsens MVN's (the order its network stream uses), so a receiver
written for that stream indexes the same way. Orientations are segment → ENU (w first); a
segment's frame is the body frame (x forward, y left, z up) when the subject stands in the
N-pose, so a segment's origin offset from its parent is fixed in the parent's frame.

Every function takes arrays with any leading shape (frames, subjects) and loops only over the 23
segments, never over samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .quaternion import conj, mul, normalize, rotate

__all__ = [
    "BODY_FACING_NORTH",
    "DERIVED",
    "PARENTS",
    "SEGMENTS",
    "SENSOR_NAMES",
    "SENSOR_SEGMENTS",
    "BodyModel",
    "forward_kinematics",
    "global_rotations",
    "local_rotations",
    "segments_from_sensors",
    "slerp",
    "unity_local_rotation",
    "unity_position",
    "unity_root_rotation",
    "unity_rotation",
]

Array = npt.NDArray[np.float64]

SEGMENTS: tuple[str, ...] = (
    "Pelvis", "L5", "L3", "T12", "T8", "Neck", "Head",
    "RightShoulder", "RightUpperArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand",
    "RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToe",
    "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftToe",
)
_I = {name: i for i, name in enumerate(SEGMENTS)}
#: Parent of each segment (−1: the root). Parents come before their children.
PARENTS: tuple[int, ...] = (
    -1, 0, 1, 2, 3, 4, 5,
    4, 7, 8, 9,
    4, 11, 12, 13,
    0, 15, 16, 17,
    0, 19, 20, 21,
)
#: The 17 sensor slots, in the protocol's placement order, and the segment each one sits on.
SENSOR_NAMES: tuple[str, ...] = (
    "Pelvis", "T8", "Head", "RightShoulder", "RightUpperArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand", "RightUpperLeg",
    "RightLowerLeg", "RightFoot", "LeftUpperLeg", "LeftLowerLeg", "LeftFoot",
)
SENSOR_SEGMENTS: tuple[int, ...] = tuple(_I[n] for n in SENSOR_NAMES)
#: Segments without a sensor: (segment, from, to, fraction) — slerp(from, to, fraction).
DERIVED: tuple[tuple[int, int, int, float], ...] = (
    (_I["L5"], _I["Pelvis"], _I["T8"], 0.25),
    (_I["L3"], _I["Pelvis"], _I["T8"], 0.5),
    (_I["T12"], _I["Pelvis"], _I["T8"], 0.75),
    (_I["Neck"], _I["T8"], _I["Head"], 0.5),
    (_I["RightToe"], _I["RightFoot"], _I["RightFoot"], 0.0),
    (_I["LeftToe"], _I["LeftFoot"], _I["LeftFoot"], 0.0),
)

_SLERP_SEG, _SLERP_A, _SLERP_B = (np.array([d[k] for d in DERIVED if d[1] != d[2]])
                                  for k in range(3))
_SLERP_T = np.array([d[3] for d in DERIVED if d[1] != d[2]])
_COPY_SEG, _COPY_FROM = (np.array([d[k] for d in DERIVED if d[1] == d[2]]) for k in (0, 1))

# Origin of each segment in its parent's frame, N-pose, as a fraction of body height
# (x forward, y left, z up). Proportions after the anthropometric tables of Drillis and Contini
# as given by D. A. Winter, "Biomechanics and Motor Control of Human Movement" (segment lengths
# as fractions of height): thigh 0.245, shank 0.246, upper arm 0.186, forearm 0.146, hand 0.108,
# shoulder width 0.259, hip (greater trochanter) height 0.530, ankle height 0.039, foot 0.152.
_OFFSETS_H = np.array([
    [0.0, 0.0, 0.530],      # Pelvis: the mid-hip point, above the floor
    [0.0, 0.0, 0.040],      # L5
    [0.0, 0.0, 0.050],      # L3
    [0.0, 0.0, 0.050],      # T12
    [0.0, 0.0, 0.060],      # T8
    [0.0, 0.0, 0.100],      # Neck (C7)
    [0.0, 0.0, 0.050],      # Head (skull base)
    [0.0, -0.020, 0.070],   # RightShoulder (sternoclavicular)
    [0.0, -0.110, 0.018],   # RightUpperArm (glenohumeral joint)
    [0.0, 0.0, -0.186],     # RightForeArm (elbow)
    [0.0, 0.0, -0.146],     # RightHand (wrist)
    [0.0, 0.020, 0.070],    # LeftShoulder
    [0.0, 0.110, 0.018],    # LeftUpperArm
    [0.0, 0.0, -0.186],     # LeftForeArm
    [0.0, 0.0, -0.146],     # LeftHand
    [0.0, -0.050, 0.0],     # RightUpperLeg (hip joint)
    [0.0, 0.0, -0.245],     # RightLowerLeg (knee)
    [0.0, 0.0, -0.246],     # RightFoot (ankle)
    [0.110, 0.0, -0.030],   # RightToe (ball of the foot)
    [0.0, 0.050, 0.0],      # LeftUpperLeg
    [0.0, 0.0, -0.245],     # LeftLowerLeg
    [0.0, 0.0, -0.246],     # LeftFoot
    [0.110, 0.0, -0.030],   # LeftToe
])


@dataclass(frozen=True)
class BodyModel:
    """Segment origins in the parent's frame (metres), and the height they were scaled from."""

    height_m: float
    offsets_m: Array  #: (23, 3); row 0 is the pelvis origin above the floor in the N-pose

    @classmethod
    def from_height(cls, height_m: float) -> BodyModel:
        if not (np.isfinite(height_m) and 0.5 <= height_m <= 2.5):
            raise ValueError(f"body height must be between 0.5 and 2.5 m, got {height_m}")
        return cls(float(height_m), _OFFSETS_H * height_m)


def slerp(a: npt.ArrayLike, b: npt.ArrayLike, t: npt.ArrayLike) -> Array:
    """Spherical interpolation between unit quaternions (…, 4), the short way round; ``t`` is
    a number or an array broadcasting against the leading shape."""
    qa = np.asarray(a, np.float64)
    qb = np.asarray(b, np.float64)
    t = np.asarray(t, np.float64)[..., None] if np.ndim(t) else np.asarray(t, np.float64)
    dot = np.sum(qa * qb, axis=-1, keepdims=True)
    qb = np.where(dot < 0, -qb, qb)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    s = np.sin(theta)
    small = s < 1e-6
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / np.where(small, 1.0, s))
    wb = np.where(small, t, np.sin(t * theta) / np.where(small, 1.0, s))
    return normalize(wa * qa + wb * qb)


def segments_from_sensors(q_segments17: npt.ArrayLike) -> Array:
    """All 23 segment orientations (…, 23, 4) from the 17 measured ones (…, 17, 4), which are
    segment orientations already (after :class:`~.calibration.SensorToSegment`)."""
    q = np.asarray(q_segments17, np.float64)
    if q.shape[-2:] != (17, 4):
        raise ValueError(f"expected (…, 17, 4) segment orientations, got {q.shape}")
    out = np.empty((*q.shape[:-2], 23, 4))
    out[..., SENSOR_SEGMENTS, :] = q
    # one slerp for every interpolated segment at once, then the copies
    out[..., _SLERP_SEG, :] = slerp(out[..., _SLERP_A, :], out[..., _SLERP_B, :], _SLERP_T)
    out[..., _COPY_SEG, :] = out[..., _COPY_FROM, :]
    return out


def local_rotations(q_global: npt.ArrayLike) -> Array:
    """Parent-relative rotations (…, 23, 4): ``local = conj(parent) ⊗ global``; the root's is
    its global one."""
    g = np.asarray(q_global, np.float64)
    parents = np.array(PARENTS[1:])
    out = np.empty_like(g)
    out[..., 0, :] = g[..., 0, :]
    out[..., 1:, :] = mul(conj(g[..., parents, :]), g[..., 1:, :])
    return out


def global_rotations(q_local: npt.ArrayLike) -> Array:
    """The inverse of :func:`local_rotations`."""
    lo = np.asarray(q_local, np.float64)
    out = np.empty_like(lo)
    out[..., 0, :] = lo[..., 0, :]
    for i in range(1, len(SEGMENTS)):
        out[..., i, :] = mul(out[..., PARENTS[i], :], lo[..., i, :])
    return out


_PARENT_OF_CHILD = np.array(PARENTS[1:])


def forward_kinematics(q_global: npt.ArrayLike, model: BodyModel,
                       root_m: npt.ArrayLike | None = None) -> Array:
    """Segment origins (…, 23, 3) in metres, ENU, with the pelvis at ``root_m`` (default: its
    N-pose height above the origin)."""
    g = np.asarray(q_global, np.float64)
    # every bone's offset rotated by its parent's rotation at once, then summed down the tree
    bones = rotate(g[..., _PARENT_OF_CHILD, :], model.offsets_m[1:])
    pos = np.empty((*g.shape[:-1], 3))
    pos[..., 0, :] = model.offsets_m[0] if root_m is None else np.asarray(root_m, np.float64)
    for i in range(1, len(SEGMENTS)):
        pos[..., i, :] = pos[..., PARENTS[i], :] + bones[..., i - 1, :]
    return pos


# Unity is left-handed and Y-up. With the body facing north after a heading reset, Unity's
# x (right) is east, y (up) is up and z (forward) is north: the ENU axes y and z swap. A swap is
# a reflection, so a rotation's axis (a pseudovector) also changes sign.

def unity_position(p_enu: npt.ArrayLike) -> Array:
    """ENU metres (…, 3) → Unity (x, y, z) metres."""
    p = np.asarray(p_enu, np.float64)
    return p[..., [0, 2, 1]].copy()


def unity_rotation(q_enu: npt.ArrayLike) -> Array:
    """ENU rotation (…, 4) w first → the same rotation in Unity's axes, still w first
    (Unity's ``Quaternion(x, y, z, w)`` takes elements 1, 2, 3, 0)."""
    q = np.asarray(q_enu, np.float64)
    return np.stack([q[..., 0], -q[..., 1], -q[..., 3], -q[..., 2]], axis=-1)


#: the body frame (x forward, y left, z up) → ENU of a subject facing north: what the avatar's
#: bind pose is in Unity, facing +z (Unity's forward is north)
BODY_FACING_NORTH = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])


def unity_root_rotation(q_root_enu: npt.ArrayLike) -> Array:
    """The root segment's global rotation (body → ENU, …, 4) as the root bone's rotation in
    Unity, w first: by the same rule as every other bone, with the world as its parent — a body
    facing north, which is the avatar's bind pose facing +z. A subject in the N-pose facing
    north gives the identity."""
    q = np.asarray(q_root_enu, np.float64)
    return unity_local_rotation(mul(conj(BODY_FACING_NORTH), q))


def unity_local_rotation(q_local: npt.ArrayLike) -> Array:
    """A parent-relative rotation (…, 4), expressed in the parent segment's axes (the body frame
    x forward, y left, z up), → the same rotation in Unity's axes (x right, y up, z forward),
    still w first: (w, y, −z, −x). This is what a bone's ``localRotation`` takes when the
    avatar's bind pose is the N-pose with every bone aligned to the world."""
    q = np.asarray(q_local, np.float64)
    return np.stack([q[..., 0], q[..., 2], -q[..., 3], -q[..., 1]], axis=-1)
