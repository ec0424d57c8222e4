"""``euler6``: the seed paper's Euler-angle EKF, kept as a baseline.

State ``x = [roll, pitch, yaw, roll_rate, pitch_rate, yaw_rate]`` (rad, rad/s), as in the paper:

* predict ``x⁻ = F x``, ``P⁻ = F P Fᵀ + Q`` with the constant-rate model
  ``F = [[I, dt·I], [0, I]]``;
* then each new measurement in turn, ``K = P⁻Hᵀ(H P⁻ Hᵀ + R)⁻¹``, ``x = x⁻ + K(z − h(x⁻))``,
  ``P = (I − K H) P⁻``: the accelerometer ``z = [AX, AY, AZ]`` against gravity rotated into the
  sensor frame, the gyroscope against the rate states, the magnetometer against the earth field
  (norm and dip taken from the first sample) rotated into the sensor frame.

Like the paper, it reads the gyroscope's body rates as Euler-angle rates. That is only right
near level; as pitch approaches ±90° the two part ways (the Euler rates diverge) and roll and yaw
become inseparable, so this filter fails there. That failure is the point of keeping it: the
multiplicative EKF of :mod:`.ekf` has none. H is the measurement Jacobian, evaluated numerically.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .ekf import GRAVITY_M_S2, initial_orientation
from .euler import euler_to_quat, quat_to_euler

__all__ = ["Euler6", "Euler6Params"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Euler6Params:
    angle_process: float = 1e-4  #: Q on the angles per step, rad²
    rate_process: float = 0.5  #: Q on the rates per step, (rad/s)²
    acc_noise_m_s2: float = 0.5  #: R of each accelerometer axis is this squared
    gyr_noise_rad_s: float = 0.01
    mag_noise: float = 2.0  #: R of each magnetometer axis (same unit as the field) squared


def _gravity_in_sensor(x: Array) -> Array:
    r, p = x[..., 0], x[..., 1]
    out: Array = GRAVITY_M_S2 * np.stack([-np.sin(p), np.sin(r) * np.cos(p),
                                          np.cos(r) * np.cos(p)], -1)
    return out


def _field_in_sensor(x: Array, field_enu: Array) -> Array:
    from .quaternion import rotate_inverse

    q = euler_to_quat(x[..., :3])
    return rotate_inverse(q, field_enu)


def _jacobian(fn: object, x: Array, eps: float = 1e-6) -> Array:
    f0 = fn(x)  # type: ignore[operator]
    cols = []
    for j in range(3):
        dx = np.zeros_like(x)
        dx[..., j] = eps
        cols.append((fn(x + dx) - f0) / eps)  # type: ignore[operator]
    jac = np.zeros((*x.shape[:-1], f0.shape[-1], 6))
    jac[..., :3] = np.stack(cols, -1)
    return jac


class Euler6:
    """The baseline for N sensors."""

    def __init__(self, n: int, params: Euler6Params | None = None) -> None:
        self.n = n
        self.params = params or Euler6Params()
        self.x = np.zeros((n, 6))
        self.p = np.tile(np.eye(6) * 0.1, (n, 1, 1))
        self.field_enu = np.zeros((n, 3))
        self.initialised = np.zeros(n, bool)

    def _update(self, z: Array, h: Array, jac: Array, r: float, use: npt.NDArray[np.bool_]) -> None:
        s = jac @ self.p @ jac.transpose(0, 2, 1) + np.eye(z.shape[-1]) * r
        k = self.p @ jac.transpose(0, 2, 1) @ np.linalg.inv(s)
        k[~use] = 0.0
        self.x = self.x + np.einsum("nij,nj->ni", k, z - h)
        self.p = (np.eye(6) - k @ jac) @ self.p

    def step(self, gyr_rad_s: npt.ArrayLike, acc_m_s2: npt.ArrayLike,
             mag: npt.ArrayLike | None, dt_s: float) -> Array:
        p = self.params
        gyr = np.asarray(gyr_rad_s, np.float64).reshape(self.n, 3)
        acc = np.asarray(acc_m_s2, np.float64).reshape(self.n, 3)
        m = None if mag is None else np.asarray(mag, np.float64).reshape(self.n, 3)
        if not np.all(self.initialised):
            fresh = ~self.initialised & np.all(np.isfinite(acc), axis=1)
            if np.any(fresh):
                mm = m[fresh] if m is not None else np.tile([0.0, 1.0, 0.0], (fresh.sum(), 1))
                q0 = initial_orientation(acc[fresh], mm)
                self.x[fresh, :3] = quat_to_euler(q0)
                if m is not None:
                    from .quaternion import rotate

                    self.field_enu[fresh] = rotate(q0, m[fresh])
                self.initialised |= fresh
        f = np.eye(6)
        f[:3, 3:] = np.eye(3) * dt_s
        self.x = self.x @ f.T
        q = np.diag([p.angle_process] * 3 + [p.rate_process] * 3)
        self.p = f @ self.p @ f.T + q
        ok = self.initialised
        use = ok & np.all(np.isfinite(acc), axis=1)
        self._update(np.nan_to_num(acc), _gravity_in_sensor(self.x),
                     _jacobian(_gravity_in_sensor, self.x), p.acc_noise_m_s2**2, use)
        jg = np.zeros((self.n, 3, 6))
        jg[:, :, 3:] = np.eye(3)
        use = ok & np.all(np.isfinite(gyr), axis=1)
        self._update(np.nan_to_num(gyr), self.x[:, 3:], jg, p.gyr_noise_rad_s**2, use)
        if m is not None:
            fe = self.field_enu

            def field(x: Array) -> Array:
                return _field_in_sensor(x, fe)

            use = ok & np.all(np.isfinite(m), axis=1)
            self._update(np.nan_to_num(m), field(self.x), _jacobian(field, self.x),
                         p.mag_noise**2, use)
        self.x[:, :3] = (self.x[:, :3] + np.pi) % (2 * np.pi) - np.pi
        self.p = 0.5 * (self.p + self.p.transpose(0, 2, 1))
        return euler_to_quat(self.x[:, :3])
