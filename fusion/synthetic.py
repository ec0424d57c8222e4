"""Ideal IMU readings from a known orientation trajectory: the oracle for filter tests and the
source of the fixed-point test vectors. Pure numpy and seeded; no sensor model beyond white noise
and a constant bias (the emulator carries the realistic ones)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .ekf import GRAVITY_M_S2
from .quaternion import conj, from_rotvec, mul, normalize, rotate_inverse, to_rotvec

__all__ = ["EARTH_FIELD_UT", "ImuTrace", "imu_from_rates", "rates_from_orientations"]

Array = npt.NDArray[np.float64]
#: A mid-latitude field in ENU, µT: 49 µT at 65° dip (central Europe).
EARTH_FIELD_UT = np.array([0.0, 49.0 * np.cos(np.radians(65.0)), -49.0 * np.sin(np.radians(65.0))])


@dataclass(frozen=True)
class ImuTrace:
    q_true: Array  #: (T, 4) sensor → ENU
    gyr_rad_s: Array  #: (T, 3)
    acc_m_s2: Array  #: (T, 3)
    mag_ut: Array  #: (T, 3)
    dt_s: float


def rates_from_orientations(q: Array, dt_s: float) -> Array:
    """Body angular rates (rad/s) by the device's convention (docs/emulator.md): sample t is the
    rate over the interval that ends at t, the one that carried q[t − 1] to q[t]; the first
    repeats the second."""
    d = mul(conj(q[:-1]), q[1:])
    w = to_rotvec(d) / dt_s
    return np.concatenate([w[:1], w], axis=0)


def imu_from_rates(rates_rad_s: Array, dt_s: float, q0: Array | None = None, *,
                   gyr_noise: float = 0.0, gyr_bias: Array | None = None, acc_noise: float = 0.0,
                   mag_noise: float = 0.0, lin_acc_enu: Array | None = None,
                   field_enu: Array | None = None, seed: int = 0) -> ImuTrace:
    """Integrate body rates from ``q0`` and produce what an ideal IMU would read. Rate sample k
    is the device's: the rate over the interval that ends at sample k (docs/emulator.md), so
    ``q[k] = q[k − 1] ⊗ exp(rates[k] · dt)`` and a filter that integrates sample k reaches
    ``q[k]`` (sample 0 only sets the start)."""
    rng = np.random.default_rng(seed)
    t = rates_rad_s.shape[0]
    q = np.zeros((t, 4))
    q[0] = normalize(q0 if q0 is not None else np.array([1.0, 0.0, 0.0, 0.0]))
    for k in range(1, t):
        q[k] = normalize(mul(q[k - 1], from_rotvec(rates_rad_s[k] * dt_s)))
    g = np.array([0.0, 0.0, GRAVITY_M_S2])
    f_enu = np.tile(g, (t, 1)) + (0 if lin_acc_enu is None else lin_acc_enu)
    field = EARTH_FIELD_UT if field_enu is None else field_enu
    acc = rotate_inverse(q, f_enu) + acc_noise * rng.standard_normal((t, 3))
    mag = rotate_inverse(q, np.broadcast_to(field, (t, 3))) + mag_noise * rng.standard_normal((t, 3))
    bias = np.zeros(3) if gyr_bias is None else gyr_bias
    gyr = rates_rad_s + bias + gyr_noise * rng.standard_normal((t, 3))
    return ImuTrace(q, gyr, acc, mag, dt_s)
