"""Quaternions, stated once: **w first** ``[w, x, y, z]``, Hamilton product, unit norm.

A quaternion ``q`` used as an orientation rotates vectors from a sensor (or segment) frame into
the earth frame: ``v_earth = q ⊗ v_sensor ⊗ q*``; its matrix is ``R(q)`` with
``v_earth = R @ v_sensor``. The earth frame is East-North-Up (ENU) unless a function says
otherwise. Every function takes arrays of shape (..., 4) / (..., 3) and broadcasts.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = [
    "IDENTITY",
    "angle_between",
    "conj",
    "from_axis_angle",
    "from_matrix",
    "from_rotvec",
    "mul",
    "normalize",
    "rotate",
    "rotate_inverse",
    "to_matrix",
    "to_rotvec",
]

Array = npt.NDArray[np.float64]
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def mul(a: npt.ArrayLike, b: npt.ArrayLike) -> Array:
    """Hamilton product a ⊗ b (apply b, then a)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    # a ⊗ b = L(a) b, with L(a) gathered from a in one call (numpy's cost is per call)
    left = a[..., _L_IDX] * _L_SGN
    out: Array = np.matmul(left, b[..., None])[..., 0]
    return out


_L_IDX = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_L_SGN = np.array([[1, -1, -1, -1], [1, 1, -1, 1], [1, 1, 1, -1], [1, -1, 1, 1]], np.float64)


def conj(q: npt.ArrayLike) -> Array:
    out: Array = np.asarray(q, np.float64) * np.array([1.0, -1.0, -1.0, -1.0])
    return out


def normalize(q: npt.ArrayLike) -> Array:
    q = np.asarray(q, np.float64)
    out: Array = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return out


def rotate(q: npt.ArrayLike, v: npt.ArrayLike) -> Array:
    """R(q) @ v: a sensor-frame vector in the earth frame."""
    q = np.asarray(q, np.float64)
    v = np.asarray(v, np.float64)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * _cross(u, v)
    out: Array = v + w * t + _cross(u, t)
    return out


def _cross(a: Array, b: Array) -> Array:
    """a × b over the last axis, broadcasting (np.cross is slow on small arrays)."""
    a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2]
    b1, b2, b3 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1], axis=-1)


def rotate_inverse(q: npt.ArrayLike, v: npt.ArrayLike) -> Array:
    """R(q)ᵀ @ v: an earth-frame vector in the sensor frame."""
    return rotate(conj(q), v)


def from_axis_angle(axis: npt.ArrayLike, angle_rad: npt.ArrayLike) -> Array:
    axis = np.asarray(axis, np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle_rad, np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def from_rotvec(rv: npt.ArrayLike) -> Array:
    """exp of a rotation vector (axis × angle, rad); exact for small angles too."""
    rv = np.asarray(rv, np.float64)
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle, with its series near zero
    k = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0),
                 0.5 - angle**2 / 48.0)
    return np.concatenate([np.cos(half), k * rv], axis=-1)


def to_rotvec(q: npt.ArrayLike) -> Array:
    """log of a unit quaternion as a rotation vector, angle in [0, π]."""
    q = np.asarray(q, np.float64)
    q = np.where(q[..., :1] < 0, -q, q)
    s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    k = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return k * q[..., 1:]


def to_matrix(q: npt.ArrayLike) -> Array:
    q = normalize(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def from_matrix(m: npt.ArrayLike) -> Array:
    """Unit quaternion (w ≥ 0) of a rotation matrix (Shepperd's method, branch per element)."""
    m = np.asarray(m, np.float64)
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = np.stack(
        [
            np.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                      m[..., 1, 0] - m[..., 0, 1]], -1),
            np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - tr,
                      m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                      1 + 2 * m[..., 1, 1] - tr, m[..., 1, 2] + m[..., 2, 1]], -1),
            np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                      m[..., 1, 2] + m[..., 2, 1], 1 + 2 * m[..., 2, 2] - tr], -1),
        ],
        axis=-2,
    )
    diag = np.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = normalize(q)
    return np.where(q[..., :1] < 0, -q, q)


def angle_between(a: npt.ArrayLike, b: npt.ArrayLike) -> Array:
    """Rotation angle (rad) of a ⊗ b*, in [0, π]."""
    d = np.abs(np.sum(normalize(a) * normalize(b), axis=-1))
    out: Array = 2.0 * np.arccos(np.clip(d, 0.0, 1.0))
    return out
