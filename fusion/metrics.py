"""Orientation error figures, as the BROAD benchmark defines them (Laidig et al., Data 2021).

With ``q_err = q_est ⊗ conj(q_ref)`` (an earth-frame rotation, w first):

* total       = 2·acos|w|
* heading     = 2·atan(|z / w|)       (the part about earth-up)
* inclination = 2·acos(√(w² + z²))    (the part that tilts)

No heading offset is removed, so a filter gains nothing from a constant heading error.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from .quaternion import conj, mul

__all__ = ["ErrorRmse", "orientation_errors", "rmse_deg"]

Array = npt.NDArray[np.float64]


def orientation_errors(q_est: npt.ArrayLike, q_ref: npt.ArrayLike) -> tuple[Array, Array, Array]:
    """(total, heading, inclination) in rad, per sample; NaN where either input is NaN."""
    e = mul(q_est, conj(q_ref))
    w = np.abs(e[..., 0])
    z = np.abs(e[..., 3])
    total = 2.0 * np.arccos(np.clip(w, 0.0, 1.0))
    heading = 2.0 * np.arctan2(z, w)
    inclination = 2.0 * np.arccos(np.clip(np.sqrt(w * w + z * z), 0.0, 1.0))
    return total, heading, inclination


class ErrorRmse(NamedTuple):
    total_deg: float
    heading_deg: float
    inclination_deg: float


def rmse_deg(q_est: npt.ArrayLike, q_ref: npt.ArrayLike,
             mask: npt.ArrayLike | None = None) -> ErrorRmse:
    """RMSE in degrees over ``mask`` (all samples if None), skipping NaN references."""
    errs = orientation_errors(q_est, q_ref)
    keep = np.isfinite(errs[0])
    if mask is not None:
        keep &= np.asarray(mask, bool)
    if not keep.any():
        raise ValueError("no sample to score: every reference is NaN or masked out")
    vals = [float(np.degrees(np.sqrt(np.mean(e[keep] ** 2)))) for e in errs]
    return ErrorRmse(*vals)
