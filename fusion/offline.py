"""Run a whole recording through one of the filters: arrays in, quaternions out (no I/O).

The float filters take physical units; the fixed-point twin takes what a device would send, so
the recording is first quantised to int16 counts with the :class:`~.ekf_fixed.SensorScales`
given (rows outside ``valid`` are fed as zeros, which the twin skips as "no accelerometer").
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from . import FILTERS
from .ekf import GRAVITY_M_S2, Ekf, EkfParams
from .ekf_fixed import EkfFixed, SensorScales
from .euler6 import Euler6

__all__ = ["FILTERS", "FilterName", "fuse", "quantise"]

FilterName = Literal["ekf", "ekf-fixed", "euler6"]
assert get_args(FilterName) == FILTERS
Array = npt.NDArray[np.float64]


def quantise(x: Array, lsb: float) -> npt.NDArray[np.int16]:
    """Physical values → int16 counts (rounded, saturated, NaN → 0)."""
    c = np.round(np.nan_to_num(x) / lsb)
    return np.clip(c, -32768, 32767).astype(np.int16)


def fuse(gyr_rad_s: npt.ArrayLike, acc_m_s2: npt.ArrayLike, mag_ut: npt.ArrayLike | None,
         rate_hz: float, filter: FilterName = "ekf", *, params: EkfParams | None = None,
         scales: SensorScales | None = None) -> Array:
    """Orientations (sensor → ENU, w first) for a recording of shape (T, 3) or (T, N, 3).

    Rows with NaN are skipped by the float filters for that sensor kind; the result has the
    input's leading shape plus 4.
    """
    gyr = np.asarray(gyr_rad_s, np.float64)
    acc = np.asarray(acc_m_s2, np.float64)
    mag = None if mag_ut is None else np.asarray(mag_ut, np.float64)
    single = gyr.ndim == 2
    if single:
        gyr, acc = gyr[:, None], acc[:, None]
        mag = None if mag is None else mag[:, None]
    if gyr.ndim != 3 or gyr.shape[-1] != 3 or acc.shape != gyr.shape or \
            (mag is not None and mag.shape != gyr.shape):
        raise ValueError(f"gyr, acc and mag must share one shape (T, 3) or (T, N, 3); got "
                         f"{gyr.shape}, {acc.shape}, {None if mag is None else mag.shape}")
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"sampling rate must be a positive number of Hz, got {rate_hz}")
    t, n = gyr.shape[:2]
    out = np.empty((t, n, 4))
    dt_s = 1.0 / rate_hz
    if filter == "ekf":
        ekf = Ekf(n, params)
        for k in range(t):
            out[k] = ekf.step(gyr[k], acc[k], None if mag is None else mag[k], dt_s)
    elif filter == "euler6":
        e6 = Euler6(n)
        for k in range(t):
            out[k] = e6.step(gyr[k], acc[k], None if mag is None else mag[k], dt_s)
    elif filter == "ekf-fixed":
        sc = scales or SensorScales()
        dt_us = round(1e6 * dt_s)
        g = quantise(gyr, np.radians(sc.gyr_lsb_dps))
        a = quantise(acc, sc.acc_lsb_g * GRAVITY_M_S2)
        m = None if mag is None else quantise(mag, sc.mag_lsb_ut)
        fx = EkfFixed(n, params, sc)
        for k in range(t):
            fx.step(g[k], a[k], None if m is None else m[k], dt_us)
            out[k] = fx.quaternion()
    else:
        raise ValueError(f"unknown filter {filter!r}; choose one of {', '.join(FILTERS)}")
    return out[:, 0] if single else out
