"""Euler angles exactly as the seed paper defines them (intrinsic Z-Y-X, yaw-pitch-roll).

From the rotation matrix R of an orientation (sensor → earth)::

    roll  = atan2(R32, R33)
    pitch = asin(−R31)
    yaw   = atan2(R21, R11)

which equals scipy's ``Rotation.as_euler("ZYX")`` read as (yaw, pitch, roll). Near pitch ±90°
(gimbal lock) roll and yaw are no longer separable: only their sum or difference is defined. In
the band |pitch| > 89.9° (|R31| > cos 0.1°) the split returned is arbitrary but consistent
(yaw is set to 0, roll is taken from R23 and R22); the rotation they rebuild is exact at ±90°
and within the band's width (0.1°) inside it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .quaternion import from_matrix, to_matrix

__all__ = ["GIMBAL_BAND_RAD", "euler_to_quat", "matrix_to_euler", "quat_to_euler"]

Array = npt.NDArray[np.float64]
#: |pitch| beyond π/2 − this is the gimbal-lock band.
GIMBAL_BAND_RAD = np.radians(0.1)


def matrix_to_euler(r: npt.ArrayLike) -> Array:
    """(..., 3, 3) → (..., 3) [roll, pitch, yaw] in rad."""
    r = np.asarray(r, np.float64)
    r31 = np.clip(r[..., 2, 0], -1.0, 1.0)
    pitch = np.arcsin(-r31)
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    locked = np.abs(r31) > np.cos(GIMBAL_BAND_RAD)
    if np.any(locked):
        # yaw := 0 by convention; roll carries the whole remaining rotation about x
        roll_l = np.arctan2(-r[..., 1, 2], r[..., 1, 1])
        roll = np.where(locked, roll_l, roll)
        yaw = np.where(locked, 0.0, yaw)
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_to_euler(q: npt.ArrayLike) -> Array:
    """(..., 4) w-first quaternions → (..., 3) [roll, pitch, yaw] in rad."""
    return matrix_to_euler(to_matrix(q))


def euler_to_quat(euler_rad: npt.ArrayLike) -> Array:
    """[roll, pitch, yaw] (rad) → quaternion of R = Rz(yaw) · Ry(pitch) · Rx(roll)."""
    e = np.asarray(euler_rad, np.float64)
    cr, sr = np.cos(e[..., 0]), np.sin(e[..., 0])
    cp, sp = np.cos(e[..., 1]), np.sin(e[..., 1])
    cy, sy = np.cos(e[..., 2]), np.sin(e[..., 2])
    r = np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        axis=-2,
    )
    return from_matrix(r)
