"""Gyroscope scale and misalignment, fitted from a calibrated magnetometer while the suit moves.

A MEMS gyroscope reads ``ω_raw = D (ω + b)``: its sensitivity is off by a fraction of a percent
to a few percent per axis and its axes are a few tenths of a degree off orthogonal (the 3 × 3
matrix ``D``). The bias ``b`` is learned at rest; ``D`` is not, and it is what a turn costs:
half a percent of scale error is 1.8° of heading after a full turn, which the magnetometer then
takes seconds to pull back. This module fits ``G ≈ D⁻¹`` so that ``ω = G (ω_raw − D b)``: the
rate the filter integrates.

**The measurement.** The earth's field is constant in the earth frame, so in the sensor's frame
a calibrated field sample ``v`` turns against the body's rate: ``dv/dt = v × ω``. Over a short
window of consecutive samples ``k … k + w``,

    v[k + w] − v[k] = Σᵢ [v̄ᵢ]ₓ G uᵢ Δt,        v̄ᵢ = (v[i − 1] + v[i]) / 2,

with ``uᵢ`` the bias-corrected raw rate of sample ``i`` (the rate over the interval that ends at
the sample, the device's convention). That is linear in the nine entries of ``G``: three
equations per window, one least-squares problem over every window. The field is normalised to
unit length first, so the equations do not depend on its strength.

**What it needs.** Rotation about every axis with the field in several directions: the
magnetometer routine (``magcal``, every limb turned through every direction) gives that in
seconds; a thigh or the pelvis, which a body does not turn upside down, much less. The fit is
Bayesian with a prior ``G ~ I ± prior_sigma`` per entry (a part's datasheet tolerance), so a
direction the motion did not excite stays at the identity instead of at noise; its posterior
standard deviation says how well each entry is known.

**What it cannot separate.** A magnetometer whose axes are rotated against the gyroscope's by a
fraction of a degree (an ellipsoid fit leaves that rotation) gives a ``G`` that carries the
rotation too: the gyroscope is then made consistent with the magnetometer, which is what the
filter compares it with. The sensor-to-segment calibration takes up the constant part.

:class:`OnlineGyroCal` keeps the newest ``buffer_s`` seconds of every sensor's raw field and
bias-corrected rate, and fits a sensor when asked (:meth:`OnlineGyroCal.refit`, whenever its
magnetometer calibration changes: the calibration on the buffered raw samples) or updates the
fit in use with the samples since it (:meth:`OnlineGyroCal.update`, the daemon every 10 s: a
sequential Bayesian step, the fit the prior). Sans-IO and clockless, like
:mod:`.magcal`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .calibration import CalibrationError, MagCalibration
from .ekf import _skew

__all__ = ["GyroCalParams", "GyroCalState", "GyroCalibration", "OnlineGyroCal", "fit_gyro"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class GyroCalibration:
    """``ω = matrix @ (ω_raw − bias_raw)``."""

    matrix: Array  #: (3, 3)
    sigma: Array  #: (3, 3) posterior standard deviation of each entry
    windows: int  #: windows the fit used
    turned_rad: float  #: the rotation they held, summed
    #: (9, 9) posterior information (inverse covariance) of G's row-major entries; None for a
    #: matrix from elsewhere (then its σ stands for it)
    information: Array | None = None

    @property
    def sigma_max(self) -> float:
        return float(self.sigma.max())


@dataclass(frozen=True)
class GyroCalParams:
    window_s: float = 0.05  #: length of one window (samples: at least one)
    prior_sigma: float = 0.01  #: a priori spread of each entry of G about the identity
    min_turned_rad: float = 4 * np.pi  #: the windows must hold at least this much rotation
    buffer_s: float = 20.0  #: the newest samples kept per sensor


def fit_gyro(field: npt.ArrayLike, rate_rad_s: npt.ArrayLike, dt_s: float, *,
             usable: npt.ArrayLike | None = None, params: GyroCalParams | None = None,
             prior: GyroCalibration | None = None) -> GyroCalibration:
    """Fit ``G`` from consecutive samples of one sensor: ``field`` (T, 3) calibrated (any unit),
    ``rate_rad_s`` (T, 3) bias-corrected raw rates, ``dt_s`` the sample period; ``usable`` (T,)
    marks samples to trust (a window holding any other is left out: a gap, a saturated or a
    missing sample); ``prior`` (default: the identity ± ``prior_sigma``) a fit these samples
    update (their windows must not be the ones it was fitted on). Raises
    :class:`CalibrationError` when the windows turned too little."""
    p = params or GyroCalParams()
    v = np.asarray(field, np.float64)
    u = np.asarray(rate_rad_s, np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or u.shape != v.shape:
        raise ValueError(f"field and rate must both be (T, 3), got {v.shape} and {u.shape}")
    if not dt_s > 0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    ok = np.ones(len(v), bool) if usable is None else np.asarray(usable, bool).copy()
    ok &= np.isfinite(v).all(axis=1) & np.isfinite(u).all(axis=1)
    norm = np.linalg.norm(v, axis=1)
    ok &= norm > 1e-9
    w = max(1, round(p.window_s / dt_s))
    n_win = (len(v) - 1) // w
    if n_win < 1 or not ok.any():
        raise CalibrationError(f"{len(v)} samples hold no window of {w + 1}")
    v = np.where(ok[:, None], v / np.where(ok, norm, 1.0)[:, None], 0.0)  # unit vectors
    u = np.where(ok[:, None], u, 0.0)
    # per step i (1 … T-1): [v̄ᵢ]ₓ uᵢᵀ as a (3, 9) block over G's row-major entries
    skew = _skew(0.5 * (v[:-1] + v[1:]))
    rows = np.einsum("tki,tj->tkij", skew, u[1:]).reshape(-1, 3, 9) * dt_s
    m = n_win * w
    a = rows[:m].reshape(n_win, w, 3, 9).sum(axis=1)  # (windows, 3, 9)
    y = v[w:m + 1:w] - v[0:m:w]  # (windows, 3)
    # a window k spans samples k·w … (k+1)·w: usable only if every one of them is
    bad = np.concatenate([[0], np.cumsum(~ok[:m + 1])])
    starts = np.arange(n_win) * w
    win_ok = bad[starts + w + 1] - bad[starts] == 0
    turned = float((np.linalg.norm(u[1:m + 1], axis=1) * dt_s).reshape(n_win, w)[win_ok].sum())
    if turned < p.min_turned_rad:
        raise CalibrationError(f"the sensor turned {np.degrees(turned):.0f}° in usable windows "
                               f"(at least {np.degrees(p.min_turned_rad):.0f}°): keep moving it")
    a, y = a[win_ok].reshape(-1, 9), y[win_ok].reshape(-1)
    y = y - a @ np.eye(3).reshape(9)  # the fit is of G − I
    e0 = np.linalg.lstsq(a, y, rcond=None)[0]
    # the equations' own noise, from their residual (floored: noise-free data fits exactly)
    noise = max(float(np.mean((y - a @ e0) ** 2)), 1e-20)
    if prior is None:
        h0, e_prior = np.eye(9) / p.prior_sigma ** 2, np.zeros(9)
    else:
        h0 = prior.information if prior.information is not None else \
            np.eye(9) / prior.sigma_max ** 2
        e_prior = (prior.matrix - np.eye(3)).reshape(9)
    h = a.T @ a / noise + h0
    e = np.linalg.solve(h, a.T @ y / noise + h0 @ e_prior)
    sigma = np.sqrt(np.diag(np.linalg.inv(h))).reshape(3, 3)
    windows, turned_all = int(win_ok.sum()), turned
    if prior is not None:
        windows, turned_all = windows + prior.windows, turned + prior.turned_rad
    return GyroCalibration(np.eye(3) + e.reshape(3, 3), sigma, windows, turned_all, h)


@dataclass
class GyroCalState:
    """One sensor's gyroscope calibration, for the status view."""

    calibration: GyroCalibration | None = None
    source: str = ""  #: "fit" (this run, the field), "turns" (the accelerometer routine) or "file"
    refused: str = ""  #: why the latest fit was refused (empty: none refused)


class OnlineGyroCal:
    """Per sensor: the newest samples, and the gyroscope matrix in use (identity until fitted).

    Feed every frame with :meth:`feed`; call :meth:`refit` for a sensor whose magnetometer
    calibration changed — such a fit replaces the one in use only if it knows every entry at
    least as well (its largest posterior σ no larger) — and :meth:`update` now and then to take
    the newer samples into the fit in use.
    """

    def __init__(self, n: int, rate_hz: float, params: GyroCalParams | None = None) -> None:
        self.n = n
        self.params = params or GyroCalParams()
        self.dt_s = 0.0
        self.set_rate(rate_hz)  # allocates the buffer
        self.matrix = np.tile(np.eye(3), (n, 1, 1))  #: (n, 3, 3) in use
        self.inverse = self.matrix.copy()
        self.state = [GyroCalState() for _ in range(n)]
        #: (n,) the matrix in use was fitted from the accelerometer routine's turns (in this
        #: run, or in the one that wrote the calibration file)
        self.turns = np.zeros(n, bool)

    def set_rate(self, rate_hz: float) -> None:
        """The device's sample rate (a new one empties the buffer; the matrices stay)."""
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        if 1.0 / rate_hz == self.dt_s:
            return
        self.dt_s = 1.0 / rate_hz
        cap = max(2, round(self.params.buffer_s * rate_hz))
        self._mag = np.full((cap, self.n, 3), np.nan)
        self._rate = np.full((cap, self.n, 3), np.nan)
        self._usable = np.zeros((cap, self.n), bool)
        self._next = 0  #: where the next frame goes
        self._count = 0  #: frames held (at most the capacity)
        self._fed = 0  #: frames fed since the buffer was made
        self._fitted_at = np.full(self.n, -1, np.int64)  #: ``_fed`` at each sensor's fit

    def feed(self, mag_raw: npt.ArrayLike, rate_raw: npt.ArrayLike, usable: npt.ArrayLike,
             gap: bool = False) -> None:
        """One frame: raw field (n, 3), raw rate less the bias in raw units (n, 3), and which
        sensors' samples to trust (present, not saturated). ``gap``: frames were lost before
        this one, so it does not follow the previous (no window spans it)."""
        i = self._next
        self._mag[i] = mag_raw
        self._rate[i] = rate_raw
        self._usable[i] = np.asarray(usable, bool) & ~gap
        self._next = (i + 1) % len(self._mag)
        self._count = min(self._count + 1, len(self._mag))
        self._fed += 1

    def apply(self, gyr: Array) -> Array:
        """Raw rates (n, 3) → calibrated (n, 3)."""
        out: Array = np.einsum("nij,nj->ni", self.matrix, gyr)
        return out

    def load(self, sensor: int, matrix: npt.ArrayLike, sigma_max: float,
             source: str = "file", turns: bool = False) -> None:
        """Use a matrix from elsewhere (the calibration file, which keeps its fit's largest σ;
        ``"turns"``: the accelerometer routine's, fusion/acccal.py) until a fit that knows it at
        least as well replaces it (the next routine's); ``turns``: the file's was fitted from
        that routine's turns too."""
        g = np.asarray(matrix, np.float64).reshape(3, 3)
        if not 0 < sigma_max <= self.params.prior_sigma:
            raise ValueError(f"sigma_max {sigma_max} is not a fit's (0 < σ ≤ the prior, "
                             f"{self.params.prior_sigma})")
        self._use(sensor, GyroCalibration(g, np.full((3, 3), sigma_max), 0, 0.0), source,
                  turns or source == "turns")

    def refit(self, sensor: int, mag: MagCalibration) -> bool:
        """Fit ``sensor`` over the buffered samples with its new magnetometer calibration;
        returns whether the fit was taken into use (see :class:`OnlineGyroCal`)."""
        return self._fit(sensor, mag, None)

    def update(self, sensor: int, mag: MagCalibration) -> bool:
        """The fit in use updated with the samples buffered since it, their field calibrated
        with ``mag``: a sequential Bayesian step, the fit in use the prior, so no sample counts
        twice and newer motion tempers the fit instead of overruling it. Without a fit from
        this run (none yet, or one from the file), as :meth:`refit`. Returns whether it
        changed the fit."""
        st = self.state[sensor]
        since = self._fed - int(self._fitted_at[sensor])
        if st.calibration is None or st.source != "fit" or self._fitted_at[sensor] < 0:
            return self.refit(sensor, mag)
        if since < 2:
            return False
        return self._fit(sensor, mag, st.calibration, min(since, self._count))

    def _fit(self, sensor: int, mag: MagCalibration, prior: GyroCalibration | None,
             newest: int | None = None) -> bool:
        st = self.state[sensor]
        count = self._count if newest is None else newest
        order = (np.arange(count) + self._next - count) % len(self._mag)
        field = mag.apply(self._mag[order, sensor])
        try:
            cal = fit_gyro(field, self._rate[order, sensor], self.dt_s,
                           usable=self._usable[order, sensor], params=self.params, prior=prior)
        except CalibrationError as e:
            st.refused = str(e)
            return False
        if prior is not None:  # more information, never less: taken
            self._fitted_at[sensor] = self._fed
            self._use(sensor, cal, "fit")
            return True
        if st.calibration is not None and cal.sigma_max > st.calibration.sigma_max:
            st.refused = (f"less well known than the calibration in use (σ {100 * cal.sigma_max:.2f} "
                          f"% against {100 * st.calibration.sigma_max:.2f} %)")
            return False
        self._fitted_at[sensor] = self._fed
        self._use(sensor, cal, "fit")
        return True

    def _use(self, sensor: int, cal: GyroCalibration, source: str, turns: bool = False) -> None:
        self.matrix[sensor] = cal.matrix
        self.inverse[sensor] = np.linalg.inv(cal.matrix)
        st = self.state[sensor]
        st.calibration, st.source, st.refused = cal, source, ""
        self.turns[sensor] = turns
