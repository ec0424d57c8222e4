"""The main orientation filter: a multiplicative (error-state) EKF, one step for N sensors at once.

State per sensor: the orientation ``q`` (sensor → ENU, w first) and the gyroscope bias ``b``
(rad/s). The filter's covariance ``P`` (6 × 6) is over the error state ``[δθ, δb]``, where δθ is a
small rotation in the *sensor* frame: ``q_true = q ⊗ exp(δθ)``.

One :meth:`Ekf.step` per sample, with an explicit ``dt_s``:

1. **predict** with the gyroscope: ``q ← normalise(q ⊗ [1 − |v|²/2, v (1 − |v|²/6)])``,
   ``v = (ω − b)·dt/2`` (the turn's angle right to the fifth order), ``P ← Φ P Φᵀ + Q``, where
   ``Q`` has, besides the gyroscope's white noise and bias walk, a term on the two tilt axes
   that grows with the rate (:attr:`EkfParams.tilt_rate_noise`: a gyroscope's scale errors);
2. **inclination** from the accelerometer, two *scalar* updates (no matrix inverse): the east
   and north components of the measured gravity direction, which should be zero. The specific
   force is first low-passed in the earth frame, where linear acceleration averages out and
   gravity does not; the filtered vector is turned with every correction, so it follows the
   gyroscope's integration and the correction does not feed back through it (the idea of VQF's
   inclination filter). De-weighted as the specific force departs from 1 g and as the rate
   grows, skipped beyond a bound (strong linear acceleration). The gain never rotates about
   earth-up, so the accelerometer cannot turn the heading through P's tilt–heading coupling;
3. **heading** from the magnetometer, one scalar update of the horizontal field's angle in the
   earth frame. Its Jacobian only has a component along earth-up, so a disturbed field can turn
   the heading but never tilt the estimate. It is skipped while the field's norm or dip departs
   from a reference learned while undisturbed; a disturbance that lasts is eventually accepted
   as the new field. A magnetometer marked calibrated (:attr:`Ekf.mag_calibrated`) is trusted
   more at rest and less in motion (:attr:`EkfParams.mag_rate_gain_s`);
4. **rest**: when rate and specific force have been still for a while, the raw gyroscope is a
   direct measurement of the bias (three scalar updates), so the bias is learned fast at rest.

The same step is in C (native/src/ekf.c); where the C core is built, :meth:`Ekf.step` runs it on
this class's own state arrays (to rounding: the tests hold the two to 1e-12), except while a
smoother's :attr:`Ekf.record` is attached, which takes this code. ``native=False`` keeps a filter
on the Python code.

``P`` is symmetrised after each step and its variances capped (``D P D``: it stays positive
definite). Parameters, state and derived coefficients are kept apart: :class:`EkfParams` is
frozen, :class:`EkfState` is snapshot and restored as a whole.
"""

from __future__ import annotations

import dataclasses
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..native import core as _native
from ._packing import Packing
from .quaternion import from_matrix, rotate

__all__ = ["GRAVITY_M_S2", "Ekf", "EkfParams", "EkfState", "initial_orientation"]

Array = npt.NDArray[np.float64]
GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class EkfParams:
    """Tuning, in physical units. Defaults are tuned on the BROAD development trials."""

    gyr_noise_rad_s: float = 0.005  #: gyro white noise, rad/s/√Hz
    bias_walk_rad_s2: float = 2e-5  #: bias random walk, rad/s²/√Hz
    acc_noise: float = 0.05  #: noise of the measured gravity direction (unit vector)
    acc_dynamic_gain: float = 0.5  #: σ grows by this × |(|a|/g − 1)|
    acc_rate_gain_s: float = 0.7  #: σ grows by this × |ω| (centripetal acceleration)
    acc_reject: float = 0.25  #: skip when | |a|/g − 1 | exceeds this
    sigma_max: float = 1.5  #: cap of every measurement σ (unit vector or rad)
    acc_lowpass_tau_s: float = 3.0  #: low-pass of the specific force in the earth frame (0: off)
    mag_heading_noise_rad: float = 1.0  #: σ of the heading measured from one sample
    #: that σ times this for a magnetometer known to be calibrated (:attr:`Ekf.mag_calibrated`):
    #: what is left of its error is noise, not an offset that trusting it more would let in
    mag_calibrated_scale: float = 0.1
    mag_norm_tol: float = 0.08  #: reject when |m|/ref departs from 1 by more
    mag_dip_sin_tol: float = 0.1  #: reject when the sine of the dip departs by more
    mag_ref_tau_s: float = 20.0  #: time constant of the learned field reference
    mag_accept_after_s: float = 60.0  #: a disturbance this long becomes the new reference
    rest_gyr_rad_s: float = 0.04  #: rest if |ω| stays below this ...
    rest_acc_m_s2: float = 0.4  #: ... and | |a| − g | below this ...
    rest_time_s: float = 1.0  #: ... for this long
    rest_bias_noise_rad_s: float = 0.02  #: σ of the raw gyro as a bias measurement at rest
    init_angle_rad: float = np.radians(10.0)
    init_bias_rad_s: float = np.radians(1.0)
    max_angle_var: float = 0.06  #: clamp of the angle variances, rad² (σ ≈ 14°)
    max_bias_var: float = 3.1e-4  #: clamp of the bias variances, (rad/s)² (σ ≈ 1°/s)
    #: after a saturation: re-acquire once | |a|/g − 1 | < this (one sample sets the tilt; the
    #: test bounds the force's magnitude, not the linear acceleration in it: docs/fusion.md)
    reacquire_acc_tol: float = 0.05
    reacquire_rate_rad_s: float = 3.0  #: ... and |ω| below this
    #: a calibrated magnetometer's heading σ grows by this × |ω| (s): in motion the heading it
    #: gives is only as good as the tilt it is levelled with, and the field's dip turns a tilt
    #: error into a heading error (× tan(dip): 2.1 at 65°)
    mag_rate_gain_s: float = 1.0
    #: the tilt's process noise grows by this × |ω| (rad/s/√Hz per rad/s): a gyroscope's scale
    #: and axis errors turn the angle by a share of every rotation, an error white noise of
    #: fixed density cannot stand for; only on the two tilt axes, where the accelerometer
    #: takes it back, not about earth-up (a heading so loosened lets a disturbed field in)
    tilt_rate_noise: float = 0.02

    def __post_init__(self) -> None:
        if not (np.isfinite(self.tilt_rate_noise) and self.tilt_rate_noise >= 0):
            raise ValueError(f"tilt_rate_noise must be a finite number ≥ 0, got "
                             f"{self.tilt_rate_noise}")


@dataclass
class EkfState:
    """Everything the filter carries from one step to the next, for N sensors."""

    q: Array  #: (N, 4)
    bias: Array  #: (N, 3) rad/s
    p: Array  #: (N, 6, 6)
    initialised: npt.NDArray[np.bool_]  #: (N,)
    mag_norm_ref: Array  #: (N,) µT (any consistent unit)
    mag_dip_ref: Array  #: (N,) sine of the dip angle
    mag_ref_known: npt.NDArray[np.bool_]  #: (N,)
    mag_disturbed_s: Array  #: (N,) how long the field has been rejected
    rest_s: Array  #: (N,) how long the sensor has been still
    acc_lp_earth: Array  #: (N, 3) low-passed specific force in the earth frame, m/s²
    #: (N,) how long the low-pass has averaged since a re-acquisition (s; from the time
    #: constant on it is the exponential low-pass; until then the mean of the samples since)
    acc_lp_age_s: Array
    mag_disturbed: npt.NDArray[np.bool_]  #: (N,) last step's verdict
    at_rest: npt.NDArray[np.bool_]  #: (N,)
    reacquire: npt.NDArray[np.bool_]  #: (N,) saturated since the last re-acquisition

    @classmethod
    def empty(cls, n: int) -> EkfState:
        return cls(
            q=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
            bias=np.zeros((n, 3)),
            p=np.zeros((n, 6, 6)),
            initialised=np.zeros(n, bool),
            mag_norm_ref=np.zeros(n),
            mag_dip_ref=np.zeros(n),
            mag_ref_known=np.zeros(n, bool),
            mag_disturbed_s=np.zeros(n),
            rest_s=np.zeros(n),
            acc_lp_earth=np.zeros((n, 3)),
            acc_lp_age_s=np.zeros(n),
            mag_disturbed=np.zeros(n, bool),
            at_rest=np.zeros(n, bool),
            reacquire=np.zeros(n, bool),
        )

    def copy(self) -> EkfState:
        return dataclasses.replace(self, **{f.name: np.copy(getattr(self, f.name))
                                            for f in dataclasses.fields(self)})


def initial_orientation(acc: npt.ArrayLike, mag: npt.ArrayLike) -> Array:
    """Orientation (sensor → ENU) from one accelerometer and magnetometer sample (TRIAD)."""
    a = np.asarray(acc, np.float64)
    m = np.asarray(mag, np.float64)
    up = a / np.linalg.norm(a, axis=-1, keepdims=True)
    east = np.cross(m, up)
    bad = np.linalg.norm(east, axis=-1, keepdims=True) < 1e-9
    east = np.where(bad, np.cross(np.array([0.0, 1.0, 0.0]), up), east)
    east = east / np.linalg.norm(east, axis=-1, keepdims=True)
    north = np.cross(up, east)
    r = np.stack([east, north, up], axis=-2)  # rows: earth axes in sensor coordinates
    return from_matrix(r)


_EYE3 = np.eye(3)
_DIAG6 = slice(None, None, 7)  # the diagonal of a 6 × 6 matrix flattened to 36

# Constant tables that turn the small per-sensor algebra into one numpy call each (numpy's cost
# here is per call, not per element: N = 17 is tiny).
# Left-multiplication matrix of a quaternion: q ⊗ p = L(q) p with L = q[_L_IDX] * _L_SGN.
_L_IDX = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_L_SGN = np.array([[1, -1, -1, -1], [1, 1, -1, 1], [1, 1, 1, -1], [1, -1, 1, 1]], np.float64)
# R(q) as a linear map of the outer product q qᵀ (exact for unit q): R = (q qᵀ)_flat @ _R_OF_QQ.
_R_OF_QQ = np.zeros((16, 9))
for _r, _terms in enumerate((
    ((0, 0, 1), (1, 1, 1), (2, 2, -1), (3, 3, -1)), ((1, 2, 2), (0, 3, -2)), ((1, 3, 2), (0, 2, 2)),
    ((1, 2, 2), (0, 3, 2)), ((0, 0, 1), (1, 1, -1), (2, 2, 1), (3, 3, -1)), ((2, 3, 2), (0, 1, -2)),
    ((1, 3, 2), (0, 2, -2)), ((2, 3, 2), (0, 1, 2)), ((0, 0, 1), (1, 1, -1), (2, 2, -1), (3, 3, 1)),
)):
    for _a, _b, _c in _terms:
        _R_OF_QQ[4 * _a + _b, _r] += _c
# [v×] as a linear map of v: skew_flat = v @ _SKEW_OF_V.
_SKEW_OF_V = np.zeros((3, 9))
for _k, _row, _col, _sign in ((2, 0, 1, -1), (1, 0, 2, 1), (2, 1, 0, 1), (0, 1, 2, -1),
                              (1, 2, 0, -1), (0, 2, 1, 1)):
    _SKEW_OF_V[_k, 3 * _row + _col] = _sign


def _skew(v: Array) -> Array:
    """[v×] for (N, 3) vectors."""
    out: Array = (v @ _SKEW_OF_V).reshape(-1, 3, 3)
    return out


def _norm3(v: Array) -> Array:
    out: Array = np.sqrt(np.einsum("ni,ni->n", v, v))
    return out


def _normalize4(q: Array) -> Array:
    out: Array = q / np.sqrt(np.einsum("ni,ni->n", q, q))[:, None]
    return out


def _mul_increment(q: Array, v: Array, w: Array | None = None) -> Array:
    """q ⊗ [w, v] for (N, 4) q, (N, 3) v and (N,) w (None: 1, a first-order increment)."""
    left = q[:, _L_IDX] * _L_SGN
    out: Array = (q if w is None else q * w[:, None]) + np.einsum("nij,nj->ni", left[:, :, 1:], v)
    return out


def _turn(q: Array, v: Array) -> Array:
    """q ⊗ [1 − |v|²/2, v (1 − |v|²/6)] for (N, 4) q and (N, 3) v = ω dt/2: the rotation by
    2|v| to the fifth order in its angle once normalised (the C core's turn_normalise)."""
    x2 = np.einsum("ni,ni->n", v, v)
    return _mul_increment(q, v * (1.0 - x2 / 6.0)[:, None], 1.0 - 0.5 * x2)


def _matrix(q: Array) -> Array:
    """R(q) of unit quaternions, (N, 3, 3)."""
    out: Array = (np.einsum("ni,nj->nij", q, q).reshape(-1, 16) @ _R_OF_QQ).reshape(-1, 3, 3)
    return out


def _apply(r: Array, v: Array) -> Array:
    out: Array = np.einsum("nij,nj->ni", r, v)
    return out




def _c_params(p: EkfParams) -> bytes:
    """The parameters as the C struct sl_ekf_params lays them out: every field in order, then
    the squares the Python step uses (computed here, so both round them alike)."""
    values = [float(getattr(p, f.name)) for f in dataclasses.fields(p)]
    derived = [p.gyr_noise_rad_s**2, p.bias_walk_rad_s2**2, p.rest_bias_noise_rad_s**2,
               p.init_angle_rad**2, p.init_bias_rad_s**2]
    return struct.pack(f"={len(values) + len(derived)}d", *values, *derived)


def _rows(x: npt.ArrayLike, n: int) -> Array:
    if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (n, 3) and \
            x.flags.c_contiguous:
        return x
    return np.ascontiguousarray(np.asarray(x, np.float64).reshape(n, 3))


# The state as the C core reads it (native/python/_core.c ekf_step_packed lays it out alike):
# the float fields in this order, each (n, width), then the booleans, n each.
_PACK_F = (("q", 4), ("bias", 3), ("p", 36), ("mag_norm_ref", 1), ("mag_dip_ref", 1),
           ("mag_disturbed_s", 1), ("rest_s", 1), ("acc_lp_earth", 3), ("acc_lp_age_s", 1))
_PACK_B = ("initialised", "mag_ref_known", "mag_disturbed", "at_rest", "reacquire")


class Ekf:
    """The filter for N sensors. Not thread-safe; one instance per stream.

    ``native`` (default: wherever the C core is built) runs each step in C on the same state.
    """

    def __init__(self, n: int, params: EkfParams | None = None, *,
                 native: bool | None = None) -> None:
        if n < 1:
            raise ValueError(f"need at least one sensor, got {n}")
        self.n = n
        self.params = params or EkfParams()
        self.state = EkfState.empty(n)
        self._phi = np.tile(np.eye(6), (n, 1, 1))
        self._phi_t = self._phi.transpose(0, 2, 1)  # a view: follows every write to Φ
        self._phi_dt = 0.0
        self._all = np.ones(n, bool)
        #: sensors whose magnetometer is calibrated (the caller says so): their heading
        #: measurement is trusted more (``mag_calibrated_scale``)
        self.mag_calibrated = np.zeros(n, bool)
        #: set to a :class:`~.smoother.EkfRecord` to keep what a smoother needs of every step
        self.record: Any = None
        p = self.params
        self._clamp = np.array([p.max_angle_var] * 3 + [p.max_bias_var] * 3)
        self._process_noise = np.array([p.gyr_noise_rad_s**2] * 3 + [p.bias_walk_rad_s2**2] * 3)
        self.native = _native is not None if native is None else native and _native is not None
        self._c_params = _c_params(p)
        self._packing = Packing(_PACK_F, _PACK_B, np.float64, n)

    def snapshot(self) -> EkfState:
        return self.state.copy()

    def restore(self, state: EkfState) -> None:
        if state.q.shape != (self.n, 4):
            raise ValueError(f"state is for {state.q.shape[0]} sensors, filter has {self.n}")
        self.state = state.copy()

    @property
    def quaternion(self) -> Array:
        return self.state.q

    def forget(self, which: npt.ArrayLike) -> None:
        """Start these sensors again (bool mask or indices): the next sample with a usable
        accelerometer initialises them as at the first step. For a sensor whose state a bad
        sample made non-finite; the others are untouched."""
        idx = np.flatnonzero(np.asarray(which)) if np.asarray(which).dtype == bool \
            else np.asarray(which, np.intp)
        fresh = EkfState.empty(idx.size)
        s = self.state
        for f in dataclasses.fields(s):
            getattr(s, f.name)[idx] = getattr(fresh, f.name)

    def relearn_field(self, which: npt.ArrayLike) -> None:
        """The magnetometer of these sensors (bool mask or indices) was just calibrated: forget
        the field reference learned before, and open the heading's uncertainty (and only the
        heading's: the accelerometer's tilt is as good as it was), so the filter takes its
        heading from the corrected field within a second instead of over minutes."""
        idx = np.flatnonzero(np.asarray(which)) if np.asarray(which).dtype == bool \
            else np.asarray(which, np.intp)
        s = self.state
        s.mag_ref_known[idx] = False
        s.mag_disturbed_s[idx] = 0.0
        # P ← T P Tᵀ + cap · u uᵀ with T = I − u uᵀ on the attitude: what P knew of the heading
        # (the rotation about earth-up, u in the sensor frame) is dropped, then opened to the cap
        u = _matrix(s.q[idx])[:, 2, :]
        t = np.tile(np.eye(6), (idx.size, 1, 1))
        t[:, :3, :3] -= u[:, :, None] * u[:, None, :]
        p = t @ s.p[idx] @ t.transpose(0, 2, 1)
        p[:, :3, :3] += self.params.max_angle_var * u[:, :, None] * u[:, None, :]
        s.p[idx] = 0.5 * (p + p.transpose(0, 2, 1))

    def _init(self, idx: npt.NDArray[np.intp], acc: Array, mag: Array | None) -> None:
        s, p = self.state, self.params
        if mag is None or not np.all(np.isfinite(mag[idx])):
            # No field: any heading will do; take the sensor's y axis (or x) as north.
            up = acc[idx] / np.linalg.norm(acc[idx], axis=1, keepdims=True)
            m = np.where(np.abs(up[:, 1:2]) < 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
        else:
            m = mag[idx]
        s.q[idx] = initial_orientation(acc[idx], m)
        s.bias[idx] = 0.0
        s.p[idx] = np.diag([p.init_angle_rad**2] * 3 + [p.init_bias_rad_s**2] * 3)
        s.acc_lp_earth[idx] = rotate(s.q[idx], acc[idx])
        s.acc_lp_age_s[idx] = p.acc_lowpass_tau_s  # a first start: the low-pass as it always is
        s.initialised[idx] = True

    def step(self, gyr_rad_s: npt.ArrayLike, acc_m_s2: npt.ArrayLike,
             mag: npt.ArrayLike | None, dt_s: float,
             saturated: npt.ArrayLike | None = None) -> Array:
        """Advance every sensor by one sample; returns the (N, 4) orientations.

        ``gyr_rad_s`` and ``acc_m_s2`` are (N, 3); ``mag`` (N, 3) in any unit (µT) or None for
        a 6-axis update. Rows with NaN are skipped for that sensor kind.

        ``saturated`` (N,) marks samples whose reading hit the sensor's full scale (the
        device's status bit): the clipped rate is integrated as the best guess there is, but
        the orientation's variance goes to its cap, so the accelerometer and magnetometer pull
        hard; and once the saturation is over, at the first sample that is quiet enough
        (:attr:`EkfParams.reacquire_acc_tol`, :attr:`EkfParams.reacquire_rate_rad_s`) the
        orientation is taken again from the accelerometer and magnetometer, as at the first
        sample (the gyro bias learned so far is kept). Without it, a filter whose gyro clipped
        may stay tens of degrees off for a long time.
        """
        if not dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        if self.native and self.record is None:
            return self._native_step(gyr_rad_s, acc_m_s2, mag, float(dt_s), saturated)
        s, p, n = self.state, self.params, self.n
        gyr = np.asarray(gyr_rad_s, np.float64).reshape(n, 3)
        acc = np.asarray(acc_m_s2, np.float64).reshape(n, 3)
        m = None if mag is None else np.asarray(mag, np.float64).reshape(n, 3)
        if np.isfinite(acc).all():  # the common case, in one call
            acc_fin, acc0 = self._all, acc
        else:
            acc_fin = np.asarray(np.isfinite(acc).all(axis=1))
            acc0 = np.where(acc_fin[:, None], acc, 0.0)
        a_norm = _norm3(acc0)
        acc_ok = acc_fin & (a_norm > 0.1 * GRAVITY_M_S2)
        started = None  #: sensors (re)initialised at this step: no smoothing across it
        if not s.initialised.all():
            fresh = np.flatnonzero(~s.initialised & acc_ok)
            if fresh.size:
                self._init(fresh, acc0, m)
                started = fresh
        sat = None
        if saturated is not None:
            sat = np.asarray(saturated, bool).reshape(n)
            if s.reacquire.any():
                quiet = s.reacquire & ~sat & acc_ok & \
                    (np.abs(a_norm * (1 / GRAVITY_M_S2) - 1.0) < p.reacquire_acc_tol) & \
                    (_norm3(np.nan_to_num(gyr) - s.bias) < p.reacquire_rate_rad_s)
                if quiet.any():
                    keep = s.bias.copy()
                    again = np.flatnonzero(quiet)
                    self._init(again, acc0, m)
                    # one sample set the orientation: the low-pass averages the samples since
                    # (a running mean) until its time constant, so that sample's linear
                    # acceleration does not hold the tilt for seconds
                    s.acc_lp_age_s[again] = 0.0
                    s.bias[:] = keep
                    s.reacquire &= ~quiet
                    started = again if started is None else np.union1d(started, again)
            s.reacquire |= sat
            if not sat.any():
                sat = None
        live = s.initialised
        if np.isfinite(gyr).all():
            gyr_ok, gyr_c = live, gyr
        else:
            gyr_ok = np.isfinite(gyr).all(axis=1) & live
            gyr_c = np.where(gyr_ok[:, None], gyr, 0.0)

        # -- 1. predict ------------------------------------------------------------------------
        omega = gyr_c - s.bias
        # q ⊗ [1 − |v|²/2, v (1 − |v|²/6)], normalised (the fixed-point twin alike): the first-
        # order [1, v] turns 2·atan(θ/2) instead of θ, 0.17° short per sample at 1900 °/s and
        # 100 Hz, which an arm's swing reaches
        s.q = _normalize4(_turn(s.q, (0.5 * dt_s) * omega))
        phi = self._phi
        phi[:, :3, :3] = _EYE3 - _skew(omega * dt_s)
        if dt_s != self._phi_dt:
            phi[:, :3, 3:] = -dt_s * _EYE3
            self._phi_dt = dt_s
        pp = phi @ s.p @ self._phi_t
        pp.reshape(n, 36)[:, _DIAG6] += self._process_noise * dt_s
        rot = _matrix(s.q)  # sensor → earth, used by every update of this step
        w2 = np.einsum("ni,ni->n", omega, omega)
        if p.tilt_rate_noise > 0:
            # (k |ω|)² dt on the tilt axes: (I − u uᵀ) with u earth-up in the sensor frame
            up = rot[:, 2, :]
            var = (p.tilt_rate_noise**2 * dt_s) * w2
            pp[:, :3, :3] += var[:, None, None] * (_EYE3 - up[:, :, None] * up[:, None, :])
        if sat is not None:  # the clipped rate says little: the attitude is as unknown as allowed
            for j in range(3):
                pp[:, j, j] = np.where(sat, p.max_angle_var, pp[:, j, j])
        s.p = pp
        if self.record is not None:
            self.record.predicted(s.q, s.bias, pp, phi, started, ~live)

        dx = np.zeros((n, 6))
        updated = False  # dx is still zero (saves the h·dx term of the first update)

        def scalar_update(h: Array, y: Array, r: Array, use: npt.NDArray[np.bool_],
                          axis: Array, heading: bool) -> None:
            # One scalar measurement row per sensor: h (N, 6), innovation y (N,), variance r (N,),
            # its gain held off the optimum along a sensor-frame axis (N, 3): for the ``heading``
            # it only rotates about that axis and leaves the bias alone; otherwise (the
            # inclination) it never rotates about it, so the accelerometer cannot turn the
            # heading through P's tilt-heading correlation. P takes the Joseph form, which holds
            # for any gain.
            ph = np.einsum("nij,nj->ni", s.p, h)
            ss = np.einsum("ni,ni->n", h, ph) + r
            gain = use / ss
            innov = y - np.einsum("ni,ni->n", h, dx) if updated else y
            if heading:
                kk = np.zeros((n, 6))
                kk[:, :3] = axis * (np.einsum("ni,ni->n", axis, ph[:, :3]) * gain)[:, None]
            else:
                kk = ph * gain[:, None]
                kk[:, :3] -= axis * np.einsum("ni,ni->n", axis, kk[:, :3])[:, None]
            dx[:] += kk * innov[:, None]
            # Joseph form (I − K h)P(I − K h)ᵀ + K r Kᵀ, expanded: P − K phᵀ − ph Kᵀ + S K Kᵀ
            kp = kk[:, :, None] * ph[:, None, :]
            s.p = s.p - kp - kp.transpose(0, 2, 1) + (ss[:, None] * kk)[:, :, None] * kk[:, None, :]

        # -- 2. inclination ----------------------------------------------------------------------
        # The specific force is low-passed in the earth frame, where linear acceleration averages
        # out and gravity does not; the result, seen from the sensor, is the gravity measurement.
        upd = acc_ok & live
        if p.acc_lowpass_tau_s > 0:
            s.acc_lp_age_s = np.minimum(s.acc_lp_age_s + dt_s * upd, p.acc_lowpass_tau_s)
            k_lp = np.minimum(1.0, dt_s / np.maximum(s.acc_lp_age_s, dt_s))
            s.acc_lp_earth += (k_lp * upd)[:, None] * (_apply(rot, acc0) - s.acc_lp_earth)
            g_s = np.einsum("nji,nj->ni", rot, s.acc_lp_earth)
        else:
            g_s = acc0
        g_norm = _norm3(g_s)
        use_acc = upd & (np.abs(g_norm - GRAVITY_M_S2) < p.acc_reject * GRAVITY_M_S2)
        z = g_s / np.maximum(g_norm, 1e-9)[:, None]
        h_up = rot[:, 2, :]  # earth-up seen in the sensor frame
        w_norm = np.sqrt(w2)
        sigma = p.acc_noise + p.acc_dynamic_gain * np.abs(a_norm * (1 / GRAVITY_M_S2) - 1.0) + \
            p.acc_rate_gain_s * w_norm
        r_acc = np.minimum(sigma, p.sigma_max) ** 2
        if use_acc.any():
            # The measured up direction should have no east or north component. Those two
            # components are the two scalar updates (a unit vector has two degrees of freedom);
            # their rows are −north and east seen from the sensor: e · ([up×] δθ) = δθ · (e × up).
            z_e = _apply(rot, z)
            h = np.zeros((n, 6))
            h[:, :3] = -rot[:, 1, :]
            scalar_update(h, z_e[:, 0], r_acc, use_acc, h_up, heading=False)
            updated = True
            h = np.zeros((n, 6))
            h[:, :3] = rot[:, 0, :]
            scalar_update(h, z_e[:, 1], r_acc, use_acc, h_up, heading=False)

        # -- 3. heading --------------------------------------------------------------------------
        if m is not None:
            self._heading(m, rot, h_up, live, dt_s, w_norm, scalar_update)
            updated = True

        # -- 4. rest -----------------------------------------------------------------------------
        still = gyr_ok & acc_ok & (w_norm < p.rest_gyr_rad_s) & \
            (np.abs(a_norm - GRAVITY_M_S2) < p.rest_acc_m_s2)
        s.rest_s = (s.rest_s + dt_s) * still
        s.at_rest = s.rest_s >= p.rest_time_s
        if s.at_rest.any():
            # h is a unit row here: P h is a column of P, h·dx an element of dx
            r_rest = p.rest_bias_noise_rad_s**2
            y_rest = gyr_c - s.bias
            for j in range(3, 6):
                ph = s.p[:, :, j].copy()
                gain = s.at_rest / (ph[:, j] + r_rest)
                k = ph * gain[:, None]
                dx += k * (y_rest[:, j - 3] - dx[:, j])[:, None]
                s.p -= k[:, :, None] * ph[:, None, :]

        # -- inject and tidy -------------------------------------------------------------------
        if p.acc_lowpass_tau_s > 0:
            # The low-passed force turns with the correction (δθ seen in the earth frame), so it
            # stays tied to the gyroscope's own integration: no feedback loop through it.
            e = _apply(rot, dx[:, :3])
            s.acc_lp_earth = s.acc_lp_earth + _apply(_skew(e), s.acc_lp_earth)
        s.q = _normalize4(_mul_increment(s.q, 0.5 * dx[:, :3]))
        s.bias = s.bias + dx[:, 3:]
        pp = 0.5 * (s.p + s.p.transpose(0, 2, 1))
        d = pp.reshape(n, 36)[:, _DIAG6]  # a view of pp's diagonal
        over = d > self._clamp
        if over.any():
            # a variance above its cap: its row and column scaled down together (D P D, D
            # diagonal), so P stays positive definite; clamping the diagonal alone would not
            sc = np.where(over, np.sqrt(self._clamp / np.where(over, d, 1.0)), 1.0)
            pp *= sc[:, :, None] * sc[:, None, :]
        np.clip(d, 1e-12, self._clamp, out=d)
        s.p = pp
        if self.record is not None:
            self.record.updated(s.q, s.bias, pp)
        return s.q

    def _native_step(self, gyr: npt.ArrayLike, acc: npt.ArrayLike, mag: npt.ArrayLike | None,
                     dt_s: float, saturated: npt.ArrayLike | None) -> Array:
        assert _native is not None
        n, s = self.n, self.state
        packed = self._packing.packs(s)
        cal = np.ascontiguousarray(np.asarray(self.mag_calibrated, bool).reshape(n))
        _native.ekf_step_packed(
            self._c_params, packed[0], packed[1], _rows(gyr, n), _rows(acc, n),
            None if mag is None else _rows(mag, n), dt_s,
            None if saturated is None else np.ascontiguousarray(np.asarray(saturated, bool).reshape(n)),
            cal)
        return s.q.copy()

    def _heading(self, m: Array, rot: Array, up_s: Array, live: npt.NDArray[np.bool_],
                 dt_s: float, w_norm: Array, scalar_update: object) -> None:
        s, p = self.state, self.params
        fin = np.asarray(np.isfinite(m).all(axis=1))
        mm = m if fin.all() else np.where(fin[:, None], m, 0.0)
        norm = _norm3(mm)
        ok = fin & live & (norm > 1e-6)
        m_e = _apply(rot, mm)
        inv_norm = 1.0 / np.maximum(norm, 1e-9)
        dip = -m_e[:, 2] * inv_norm  # sine of the dip angle
        known = s.mag_ref_known
        disturbed = known & ((np.abs(norm / np.maximum(s.mag_norm_ref, 1e-9) - 1.0) > p.mag_norm_tol)
                             | (np.abs(dip - s.mag_dip_ref) > p.mag_dip_sin_tol))
        s.mag_disturbed_s = (s.mag_disturbed_s + dt_s) * (ok & disturbed)
        # learn the reference while undisturbed; the first good sample sets it
        alpha = min(1.0, dt_s / p.mag_ref_tau_s) * (ok & ~disturbed) + (ok & ~known)
        alpha = np.minimum(alpha, 1.0)
        s.mag_norm_ref = s.mag_norm_ref + alpha * (norm - s.mag_norm_ref)
        s.mag_dip_ref = s.mag_dip_ref + alpha * (dip - s.mag_dip_ref)
        accept_new = s.mag_disturbed_s > p.mag_accept_after_s
        if accept_new.any():  # a disturbance that lasts becomes the new reference
            s.mag_norm_ref = np.where(accept_new, norm, s.mag_norm_ref)
            s.mag_dip_ref = np.where(accept_new, dip, s.mag_dip_ref)
            s.mag_disturbed_s = np.where(accept_new, 0.0, s.mag_disturbed_s)
        s.mag_ref_known = known | ok
        s.mag_disturbed = disturbed & ~accept_new
        horiz = np.hypot(m_e[:, 0], m_e[:, 1])
        use = ok & ~s.mag_disturbed & (horiz > 0.05 * norm)
        psi = np.arctan2(m_e[:, 0], m_e[:, 1])  # field east of north: heading error
        h = np.zeros((self.n, 6))
        h[:, :3] = -up_s
        sigma = np.where(self.mag_calibrated,
                         p.mag_heading_noise_rad * p.mag_calibrated_scale + p.mag_rate_gain_s * w_norm,
                         p.mag_heading_noise_rad)
        r = np.minimum(sigma * norm / np.maximum(horiz, 1e-9), p.sigma_max) ** 2
        scalar_update(h, -psi, r, use, up_s, heading=True)  # type: ignore[operator]
