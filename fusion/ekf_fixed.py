"""The fixed-point twin of :mod:`.ekf`: the same algorithm in integers only, as a Cortex-M without
FPU runs it, deterministic bit for bit on any machine.

Inputs are the int16 counts of a RAW_FRAME and the sample period in whole microseconds. Every
coefficient derived from the float parameters is computed once, by :class:`FixedCoefficients`,
and is itself an integer (a firmware port takes these numbers, not the floats).

Q formats (value = integer / 2^n); all state words are int32, all products int64:

============================  ======  ==================================================
variable                      format  unit
============================  ======  ==================================================
quaternion ``q``              Q1.30   (w, x, y, z), sensor → ENU
gyro bias ``b``, rates        Q6.25   rad/s (±64)
accelerometer, low-pass       Q5.26   g
magnetometer                  Q13.18  µT (as scaled by the device's LSB)
field norm reference          Q15.16  µT
sine of dip reference         Q1.30   1
covariance ``P``              Q16.15  error state in units of 2^-10 rad (angle) and
                                       2^-13 rad/s (bias): P ≤ 65536 units²
innovation variance S, R      Q8.23   (measurement unit)²
gains K                       Q16.15  state unit per measurement unit
dt                            Q0.31   s (from whole µs)
timers                        int     µs
============================  ======  ==================================================

The same filter is in C (native/src/ekf_fixed.c, what a router runs); where the C core is built,
:meth:`EkfFixed.step` runs it on this class's own state arrays, bit for bit the same (the tests
hold the two to each other on every scenario; ``native=False`` keeps a filter on this code).

Rounding is half up on every right shift; divisions round to nearest; P is symmetrised and its
variances capped every step (a row and column above the cap scaled together, D P D); the
quaternion is renormalised with Newton–Raphson 1/√x every step. The tiny per-step process
noise of the bias is added through a Q30 carry so that none of it is lost to rounding; the
tilt's rate term (:attr:`FixedCoefficients.tilt_var_q34`) is large enough to go in directly,
capped at the angle's variance cap so that its product with ``I − u uᵀ`` stays in int64.
"""

from __future__ import annotations

import dataclasses
import struct
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..native import core as _native
from ._packing import Packing
from .ekf import GRAVITY_M_S2, EkfParams
from .fixed import (
    atan2_q30,
    div_round,
    inv_sqrt_q30,
    mul_shift,
    mul_shift_wide,
    rshift,
    sat32,
    sqrt_wide_q30,
    sum_squares_rshift,
)

__all__ = ["EkfFixed", "FixedCoefficients", "FixedState", "SensorScales"]

I64 = npt.NDArray[np.int64]
ONE = 1 << 30
_EYE3_Q30 = np.eye(3, dtype=np.int64) * ONE  #: I in Q30
ANGLE_UNIT_BITS = 10  # error-state angle unit 2^-10 rad
BIAS_UNIT_BITS = 13  # error-state bias unit 2^-13 rad/s


@dataclass(frozen=True)
class SensorScales:
    """Physical value of one count, per sensor kind (DEVICE_INFO's LSB scales)."""

    acc_lsb_g: float = 16 / 32768
    gyr_lsb_dps: float = 2000 / 32768
    mag_lsb_ut: float = 4900 / 32768


@dataclass(frozen=True)
class FixedCoefficients:
    """Every number the integer filter uses, derived once from the float parameters."""

    acc_lsb_q26: int
    gyr_lsb_q25: int  #: rad/s per count
    mag_lsb_q18: int
    gyr_var_q50: int  #: σ_g² · 2^(2·10) units²/s, in Q30
    bias_var_q56: int  #: σ_b² · 2^(2·13) units²/s, in Q30
    acc_noise_q30: int
    acc_dynamic_gain_q30: int
    acc_rate_gain_q30: int  #: s
    acc_reject_q30: int
    acc_tau_us: int
    sigma_max_q30: int
    mag_noise_q30: int
    mag_norm_tol_q30: int
    mag_dip_tol_q30: int
    mag_tau_us: int
    mag_accept_us: int
    rest_gyr_sq_q30: int  #: (rad/s)²
    rest_acc_q30: int  #: g
    rest_us: int
    rest_var_q23: int
    init_angle_var_q15: int
    init_bias_var_q15: int
    max_angle_var_q15: int
    max_bias_var_q15: int
    mag_cal_noise_q30: int  #: the heading σ of a calibrated magnetometer at rest
    mag_rate_gain_q30: int  #: s: ... growing by this × |ω|
    tilt_var_q34: int  #: the tilt's process noise per (rad/s)² of rate, (2^-10 rad)² s, Q14

    @classmethod
    def from_params(cls, p: EkfParams, scales: SensorScales) -> FixedCoefficients:
        def q(x: float, n: int) -> int:
            return round(x * (1 << n))

        angle2 = float(1 << (2 * ANGLE_UNIT_BITS))
        bias2 = float(1 << (2 * BIAS_UNIT_BITS))
        if not p.tilt_rate_noise**2 * angle2 * (1 << 14) < 1 << 31:  # a factor of a wide product
            raise ValueError(f"tilt_rate_noise {p.tilt_rate_noise} is beyond the fixed-point "
                             f"filter's range (below {2.0**-1.5:.3f})")
        return cls(
            acc_lsb_q26=q(scales.acc_lsb_g, 26),
            gyr_lsb_q25=q(np.radians(scales.gyr_lsb_dps), 25),
            mag_lsb_q18=q(scales.mag_lsb_ut, 18),
            gyr_var_q50=q(p.gyr_noise_rad_s**2 * angle2, 30),
            bias_var_q56=q(p.bias_walk_rad_s2**2 * bias2, 30),
            acc_noise_q30=q(p.acc_noise, 30),
            acc_dynamic_gain_q30=q(p.acc_dynamic_gain, 30),
            acc_rate_gain_q30=q(p.acc_rate_gain_s, 30),
            acc_reject_q30=q(p.acc_reject, 30),
            acc_tau_us=round(p.acc_lowpass_tau_s * 1e6),
            sigma_max_q30=q(p.sigma_max, 30),
            mag_noise_q30=q(p.mag_heading_noise_rad, 30),
            mag_norm_tol_q30=q(p.mag_norm_tol, 30),
            mag_dip_tol_q30=q(p.mag_dip_sin_tol, 30),
            mag_tau_us=round(p.mag_ref_tau_s * 1e6),
            mag_accept_us=round(p.mag_accept_after_s * 1e6),
            rest_gyr_sq_q30=q(p.rest_gyr_rad_s**2, 30),
            rest_acc_q30=q(p.rest_acc_m_s2 / GRAVITY_M_S2, 30),
            rest_us=round(p.rest_time_s * 1e6),
            rest_var_q23=q(p.rest_bias_noise_rad_s**2, 23),
            init_angle_var_q15=q(p.init_angle_rad**2 * angle2, 15),
            init_bias_var_q15=q(p.init_bias_rad_s**2 * bias2, 15),
            max_angle_var_q15=q(p.max_angle_var * angle2, 15),
            max_bias_var_q15=q(p.max_bias_var * bias2, 15),
            mag_cal_noise_q30=q(p.mag_heading_noise_rad * p.mag_calibrated_scale, 30),
            mag_rate_gain_q30=q(p.mag_rate_gain_s, 30),
            tilt_var_q34=q(p.tilt_rate_noise**2 * angle2, 14),
        )


@dataclass
class FixedState:
    """The integer filter's words, for N sensors (each fits int32)."""

    q: I64  #: (N, 4) Q1.30
    bias: I64  #: (N, 3) Q6.25 rad/s
    p: I64  #: (N, 6, 6) Q16.15
    acc_lp: I64  #: (N, 3) Q5.26 g, earth frame
    mag_norm_ref: I64  #: (N,) Q15.16 µT
    mag_dip_ref: I64  #: (N,) Q1.30
    mag_disturbed_us: I64  #: (N,)
    rest_us: I64  #: (N,)
    q_carry: I64  #: (N, 6) Q30 residue of the process noise not yet added to P
    initialised: npt.NDArray[np.bool_]
    mag_ref_known: npt.NDArray[np.bool_]
    mag_disturbed: npt.NDArray[np.bool_]
    at_rest: npt.NDArray[np.bool_]
    #: (N,) the magnetometer is calibrated (the caller says so; the filter only reads it): its
    #: heading is trusted more at rest, less in motion, as in the float filter
    mag_calibrated: npt.NDArray[np.bool_]

    @classmethod
    def empty(cls, n: int) -> FixedState:
        z = np.zeros
        q = z((n, 4), np.int64)
        q[:, 0] = ONE
        return cls(q, z((n, 3), np.int64), z((n, 6, 6), np.int64), z((n, 3), np.int64),
                   z(n, np.int64), z(n, np.int64), z(n, np.int64), z(n, np.int64),
                   z((n, 6), np.int64), z(n, bool), z(n, bool), z(n, bool), z(n, bool),
                   z(n, bool))

    def copy(self) -> FixedState:
        return dataclasses.replace(self, **{f.name: np.copy(getattr(self, f.name))
                                            for f in dataclasses.fields(self)})

    def words(self) -> dict[str, list[int]]:
        """The state words a firmware port must reproduce, flattened per sensor."""
        return {
            "q": self.q.reshape(-1).tolist(),
            "bias": self.bias.reshape(-1).tolist(),
            "p_diag": np.einsum("nii->ni", self.p).reshape(-1).tolist(),
            "acc_lp": self.acc_lp.reshape(-1).tolist(),
        }


# -- integer vector helpers -------------------------------------------------------------------


def _qmul(a: I64, b: I64) -> I64:
    w1, x1, y1, z1 = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    w2, x2, y2, z2 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return rshift(np.stack([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ], axis=1), 30)


def _qnormalize(q: I64) -> I64:
    n2 = rshift(np.sum(q * q, axis=1), 30)
    return mul_shift(q, inv_sqrt_q30(n2)[:, None], 30)


def _matrix(q: I64) -> I64:
    """R(q) in Q30, (N, 3, 3)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]

    def pr(a: I64, b: I64) -> I64:
        return rshift(a * b, 29)  # 2ab in Q30

    return np.stack([
        np.stack([ONE - pr(y, y) - pr(z, z), pr(x, y) - pr(w, z), pr(x, z) + pr(w, y)], 1),
        np.stack([pr(x, y) + pr(w, z), ONE - pr(x, x) - pr(z, z), pr(y, z) - pr(w, x)], 1),
        np.stack([pr(x, z) - pr(w, y), pr(y, z) + pr(w, x), ONE - pr(x, x) - pr(y, y)], 1),
    ], axis=1)


def _apply(r: I64, v: I64) -> I64:
    """R v with R in Q30 (result in v's format)."""
    return rshift(np.einsum("nij,nj->ni", r, v), 30)


def _apply_t(r: I64, v: I64) -> I64:
    return rshift(np.einsum("nji,nj->ni", r, v), 30)


def _skew(v: I64) -> I64:
    z = np.zeros(v.shape[0], np.int64)
    x, y, w = v[:, 0], v[:, 1], v[:, 2]
    return np.stack([np.stack([z, -w, y], 1), np.stack([w, z, -x], 1),
                     np.stack([-y, x, z], 1)], 1)


def _cross(a: I64, b: I64, n: int) -> I64:
    return rshift(np.cross(a, b), n)


def _unit(v: I64, q_in: int) -> I64:
    """v / |v| in Q30, for v in Q(q_in) (the squared norm exact beyond int16's range too)."""
    n2 = sum_squares_rshift(v, 2 * q_in - 30)
    return rshift(v * inv_sqrt_q30(n2)[:, None], q_in)


def _from_matrix(r: I64) -> I64:
    """Quaternion (w ≥ 0) of R in Q30: Shepperd's method with integer square roots."""
    tr = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    d = np.stack([tr, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], 1)
    best = np.argmax(d, axis=1)
    c = np.stack([
        np.stack([ONE + tr, r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0],
                  r[:, 1, 0] - r[:, 0, 1]], 1),
        np.stack([r[:, 2, 1] - r[:, 1, 2], ONE + 2 * r[:, 0, 0] - tr, r[:, 0, 1] + r[:, 1, 0],
                  r[:, 0, 2] + r[:, 2, 0]], 1),
        np.stack([r[:, 0, 2] - r[:, 2, 0], r[:, 0, 1] + r[:, 1, 0], ONE + 2 * r[:, 1, 1] - tr,
                  r[:, 1, 2] + r[:, 2, 1]], 1),
        np.stack([r[:, 1, 0] - r[:, 0, 1], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1],
                  ONE + 2 * r[:, 2, 2] - tr], 1),
    ], 1)
    v = c[np.arange(len(best)), best] >> 2  # (N, 4), proportional to q, components below 1
    q = _unit4(v)
    return np.where(q[:, :1] < 0, -q, q)


def _unit4(v: I64) -> I64:
    """v / |v| for four Q30 components of magnitude below 4."""
    n2 = rshift(np.sum(v * v, axis=1), 30)
    return mul_shift(v, inv_sqrt_q30(n2)[:, None], 30)


def _initial(acc_q26: I64, mag_q18: I64) -> I64:
    up = _unit(acc_q26, 26)
    m = _unit(mag_q18, 18)
    east = _cross(m, up, 30)
    e_norm2 = rshift(np.sum(east * east, axis=1), 30)
    fallback = e_norm2 < 1 << 10
    alt = np.where(np.abs(up[:, 1:2]) < (9 * ONE) // 10, [[0, ONE, 0]], [[ONE, 0, 0]])
    east = np.where(fallback[:, None], _cross(alt, up, 30), east)
    east = _unit4(east)
    north = _cross(up, east, 30)
    return _from_matrix(np.stack([east, north, up], axis=1))


# The state as the C core reads it (native/python/_core.c fixed_step_packed lays it out alike):
# the words in this order, each (n, width), then the booleans, n each.
_PACK_W = (("q", 4), ("bias", 3), ("p", 36), ("acc_lp", 3), ("mag_norm_ref", 1),
           ("mag_dip_ref", 1), ("mag_disturbed_us", 1), ("rest_us", 1), ("q_carry", 6))
_PACK_B = ("initialised", "mag_ref_known", "mag_disturbed", "at_rest", "mag_calibrated")


def _counts16(x: npt.ArrayLike, n: int) -> npt.NDArray[np.int16] | None:
    """(n, 3) int16 counts for the C core, or None if a value does not fit int16: such a
    sample takes the Python path, whose squared norms are exact beyond int16 too
    (:func:`~.fixed.sum_squares_rshift`; a daemon's corrected input can carry a pelvis-corner
    sample of 60 g), while a router's int16 counts never leave the C core's ranges."""
    a = np.asarray(x)
    if a.dtype != np.int16:
        w = a.astype(np.int64)
        if w.size and (w.min() < -32768 or w.max() > 32767):
            return None
        a = w.astype(np.int16)
    return np.ascontiguousarray(a.reshape(n, 3))


class EkfFixed:
    """The integer twin of :class:`~suitlink.fusion.ekf.Ekf` for N sensors.

    ``native`` (default: wherever the C core is built) runs each step in C on the same state.
    """

    def __init__(self, n: int, params: EkfParams | None = None,
                 scales: SensorScales | None = None, *, native: bool | None = None) -> None:
        if n < 1:
            raise ValueError(f"need at least one sensor, got {n}")
        self.n = n
        self.params = params or EkfParams()
        self.scales = scales or SensorScales()
        self.c = FixedCoefficients.from_params(self.params, self.scales)
        self.state = FixedState.empty(n)
        self.native = _native is not None if native is None else native and _native is not None
        # the coefficients as the C struct sl_fixed_coef lays them out (24 int64, field order)
        self._packing = Packing(_PACK_W, _PACK_B, np.int64, n)
        self._coef = struct.pack(f"={len(dataclasses.fields(self.c))}q",
                                 *dataclasses.astuple(self.c))

    def snapshot(self) -> FixedState:
        return self.state.copy()

    def restore(self, state: FixedState) -> None:
        self.state = state.copy()

    def relearn_field(self, which: npt.ArrayLike) -> None:
        """:meth:`Ekf.relearn_field <suitlink.fusion.ekf.Ekf.relearn_field>` in integers: the
        magnetometer of these sensors (bool mask or indices) was just calibrated, so the field
        reference is forgotten and the heading's variance (only the heading's) opened to its
        cap. The reference firmware does the same in C (``sl_fixed_relearn``) whenever it
        stores a magnetometer calibration, and so does the emulated router."""
        idx = np.flatnonzero(np.asarray(which)) if np.asarray(which).dtype == bool \
            else np.asarray(which, np.intp)
        s, c = self.state, self.c
        s.mag_ref_known[idx] = False
        s.mag_disturbed_us[idx] = 0
        u = _matrix(s.q[idx])[:, 2, :]  # earth-up in the sensor frame, Q30
        uu = rshift(u[:, :, None] * u[:, None, :], 30)  # u uᵀ, Q30
        t = np.eye(3, dtype=np.int64) * ONE - uu  # drops the heading, Q30
        p = s.p[idx]
        # T P_aa Tᵀ and T P_ab, one product and shift at a time (each term < 2^62)
        aa = rshift(np.einsum("nij,njk->nik", t, p[:, :3, :3]), 30)
        aa = rshift(np.einsum("nij,nkj->nik", aa, t), 30)
        aa += mul_shift(np.int64(c.max_angle_var_q15), uu, 30)
        ab = rshift(np.einsum("nij,njk->nik", t, p[:, :3, 3:]), 30)
        p[:, :3, :3] = rshift(aa + aa.transpose(0, 2, 1), 1)  # symmetric again
        p[:, :3, 3:] = ab
        p[:, 3:, :3] = ab.transpose(0, 2, 1)
        s.p[idx] = p

    def quaternion(self) -> npt.NDArray[np.float64]:
        """The orientations as floats, for display and scoring only."""
        return self.state.q.astype(np.float64) / ONE

    def step(self, gyr_counts: npt.ArrayLike, acc_counts: npt.ArrayLike,
             mag_counts: npt.ArrayLike | None, dt_us: int) -> I64:
        """One sample of int16 counts, (N, 3) each; returns the (N, 4) Q1.30 quaternions."""
        if not isinstance(dt_us, (int, np.integer)) or not 0 < dt_us < 1_000_000:
            raise ValueError(f"dt_us must be a whole number of µs in 1..999999, got {dt_us!r}")
        if self.native and _native is not None:
            g16, a16 = _counts16(gyr_counts, self.n), _counts16(acc_counts, self.n)
            m16 = None if mag_counts is None else _counts16(mag_counts, self.n)
            if g16 is not None and a16 is not None and (mag_counts is None or m16 is not None):
                self._native_step(g16, a16, m16, int(dt_us))
                return self.state.q.copy()
        s, c, n = self.state, self.c, self.n
        gyr = np.asarray(gyr_counts, np.int64).reshape(n, 3) * c.gyr_lsb_q25  # Q25 rad/s
        acc = np.asarray(acc_counts, np.int64).reshape(n, 3) * c.acc_lsb_q26  # Q26 g
        mag = None if mag_counts is None else \
            np.asarray(mag_counts, np.int64).reshape(n, 3) * c.mag_lsb_q18  # Q18 µT
        dt = int(dt_us)
        dt_q31 = (dt * (1 << 31) + 500_000) // 1_000_000

        a_n2 = sum_squares_rshift(acc, 22)  # Q30 g², exact beyond int16's ±16 g too
        acc_ok = a_n2 > (1 << 30) // 100  # |a| > 0.1 g
        if not np.all(s.initialised):
            fresh = ~s.initialised & acc_ok
            if np.any(fresh):
                idx = np.flatnonzero(fresh)
                m0 = mag[idx] if mag is not None else np.tile([0, 1 << 18, 0], (idx.size, 1))
                s.q[idx] = _initial(acc[idx], m0)
                s.bias[idx] = 0
                s.p[idx] = 0
                for i in range(3):
                    s.p[idx, i, i] = c.init_angle_var_q15
                    s.p[idx, 3 + i, 3 + i] = c.init_bias_var_q15
                s.acc_lp[idx] = _apply(_matrix(s.q[idx]), acc[idx])
                s.initialised[idx] = True
        live = s.initialised

        # -- 1. predict ----------------------------------------------------------------------
        omega = gyr - s.bias  # Q25
        # ω dt / 2, Q30 rad; clipped to ±0.25 (and ω dt below to ±0.5 rad: 50 rad/s at 100 Hz,
        # beyond any gyroscope's range) so that a long sample period at a high rate cannot take
        # the products below out of int64
        half = np.clip(rshift(omega * dt_q31, 27), -(ONE >> 2), ONE >> 2)
        # [1 − |v|²/2, v (1 − |v|²/6)]: the turn's angle right to the fifth order once
        # normalised, as the float filter's (v = half, |v|² < 0.19 in Q30: no product leaves int64)
        x2 = rshift(np.sum(half * half, axis=1), 30)
        inc = np.concatenate([(ONE - rshift(x2, 1))[:, None],
                              mul_shift(half, (ONE - x2 // 6)[:, None], 30)], axis=1)
        s.q = np.where(live[:, None], _qnormalize(_qmul(s.q, inc)), s.q)
        wdt = np.clip(rshift(omega * dt_q31, 26), -(ONE >> 1), ONE >> 1)  # ω dt, Q30
        # Φ = I + D, applied as P + D P (and again from the right): the products stay within
        # int64 even with P at its clamp, which I·P with I in Q30 would not.
        d = np.zeros((n, 6, 6), np.int64)
        d[:, :3, :3] = -_skew(wdt)
        # δθ [2^-10 rad] responds to δb [2^-13 rad/s] by −dt · 2^-3
        for i in range(3):
            d[:, i, 3 + i] = -rshift(np.int64(dt_q31), 1 + 3)
        p = s.p + rshift(np.einsum("nij,njk->nik", d, s.p), 30)
        p = p + rshift(np.einsum("nij,nkj->nik", p, d), 30)
        # process noise through a Q30 carry, so that sub-LSB increments still add up
        # floor(var · dt / 2^31) in two parts, so that no product leaves int64 at a long dt
        var = np.array([c.gyr_var_q50] * 3 + [c.bias_var_q56] * 3, np.int64)
        qn = (var >> 31) * dt_q31 + (((var & 0x7FFFFFFF) * dt_q31) >> 31)
        carry = s.q_carry + qn
        add = carry >> 15
        s.q_carry = carry - (add << 15)
        p[:, np.arange(6), np.arange(6)] += add
        rot = _matrix(s.q)
        w2 = sum_squares_rshift(omega, 20)  # Q30 (rad/s)²
        if c.tilt_var_q34 > 0:
            # (k |ω|)² dt (I − u uᵀ) on the tilt axes, u earth-up in the sensor frame; the
            # variance capped at the angle's cap first, so the product below stays in int64
            var = np.minimum(mul_shift_wide(c.tilt_var_q34,
                                            mul_shift_wide(dt_q31, w2, 30), 30),
                             c.max_angle_var_q15)  # Q15
            up = rot[:, 2, :]
            m = _EYE3_Q30 - rshift(up[:, :, None] * up[:, None, :], 30)
            p[:, :3, :3] += rshift(var[:, None, None] * m, 30)
        s.p = p

        dx = np.zeros((n, 6), np.int64)  # Q15

        def update(h: I64, y: I64, r: I64, use: npt.NDArray[np.bool_],
                   about: I64 | None = None, level: I64 | None = None) -> None:
            # h Q30 (measurement unit per state unit), y Q30, r Q23; ``about`` (the heading) and
            # ``level`` (the inclination), Q30 sensor-frame axes, hold the gain off the optimum
            # as the float filter's scalar_update does; neither (the rest update): the optimal
            # gain, and P without the Joseph form
            ph = rshift(np.einsum("nij,nj->ni", s.p, h), 30)  # Q15
            ss = rshift(np.einsum("ni,ni->n", h, ph), 22) + r  # Q23
            ss = np.maximum(ss, 1)
            k = div_round(ph << 23, ss[:, None])  # Q15
            k[~use] = 0
            innov = y - rshift(np.einsum("ni,ni->n", h, dx), 15)  # Q30
            if about is not None:
                kk = np.zeros_like(k)
                proj = rshift(np.einsum("ni,ni->n", about, k[:, :3]), 30)  # Q15
                kk[:, :3] = rshift(about * proj[:, None], 30)
            elif level is not None:
                kk = k.copy()
                proj = rshift(np.einsum("ni,ni->n", level, k[:, :3]), 30)  # Q15
                kk[:, :3] -= rshift(level * proj[:, None], 30)
            else:
                dx[:] += rshift(k * innov[:, None], 30)
                s.p = s.p - rshift(k[:, :, None] * ph[:, None, :], 15)
                return
            dx[:] += rshift(kk * innov[:, None], 30)
            # Joseph form (I − K h)P(I − K h)ᵀ + K r Kᵀ, expanded: P − K phᵀ − ph Kᵀ + S K Kᵀ
            kp = rshift(kk[:, :, None] * ph[:, None, :], 15)
            sk = rshift(ss[:, None] * kk, 23)  # Q15
            s.p = s.p - kp - kp.transpose(0, 2, 1) + rshift(sk[:, :, None] * kk[:, None, :], 15)

        # -- 2. inclination --------------------------------------------------------------------
        a_norm = sqrt_wide_q30(a_n2)  # Q30 g
        if c.acc_tau_us > 0:
            a_e = _apply(rot, acc)
            k_lp = min(ONE, int(div_round(np.int64(dt) << 30, np.int64(c.acc_tau_us))))
            s.acc_lp = np.where((acc_ok & live)[:, None],
                                s.acc_lp + rshift((a_e - s.acc_lp) * k_lp, 30), s.acc_lp)
            g_s = _apply_t(rot, s.acc_lp)
        else:
            g_s = acc
        g_n2 = np.maximum(sum_squares_rshift(g_s, 22), 1)
        g_inv = inv_sqrt_q30(g_n2)
        g_norm = div_round(np.int64(1) << 60, np.maximum(g_inv, 1))  # |g| in Q30
        dev = np.abs(g_norm - ONE)
        use_acc = acc_ok & live & (dev < c.acc_reject_q30)
        z = rshift(g_s * g_inv[:, None], 26)  # unit, Q30
        h_up = rot[:, 2, :]
        w_norm = sqrt_wide_q30(w2)
        # wide products: a saturated accelerometer (27 g) or gyroscope would leave int64 here
        sigma = c.acc_noise_q30 + \
            mul_shift_wide(c.acc_dynamic_gain_q30, np.abs(a_norm - ONE), 30) + \
            mul_shift_wide(c.acc_rate_gain_q30, w_norm, 30)
        sigma = np.minimum(sigma, c.sigma_max_q30)
        r_acc = rshift(sigma * sigma, 37)
        # east and north components of the measured up direction; rows −north and east
        z_e = _apply(rot, z)  # Q30
        for row, sign, comp in ((1, -1, 0), (0, 1, 1)):
            h = np.zeros((n, 6), np.int64)
            h[:, :3] = sign * rshift(rot[:, row, :], ANGLE_UNIT_BITS)
            update(h, z_e[:, comp], r_acc, use_acc, level=h_up)

        # -- 3. heading ------------------------------------------------------------------------
        if mag is not None:
            self._heading(mag, rot, h_up, live, dt, w_norm, update)

        # -- 4. rest ---------------------------------------------------------------------------
        still = acc_ok & live & (w2 < c.rest_gyr_sq_q30) & \
            (np.abs(a_norm - ONE) < c.rest_acc_q30)
        s.rest_us = np.where(still, s.rest_us + dt, 0)
        s.at_rest = s.rest_us >= c.rest_us
        if np.any(s.at_rest):
            r_rest = np.full(n, c.rest_var_q23, np.int64)
            for i in range(3):
                h = np.zeros((n, 6), np.int64)
                h[:, 3 + i] = ONE >> BIAS_UNIT_BITS
                update(h, (gyr[:, i] - s.bias[:, i]) << 5, r_rest, s.at_rest)

        # -- inject and tidy -------------------------------------------------------------------
        if c.acc_tau_us > 0:
            e = _apply(rot, dx[:, :3] << (30 - 15 - ANGLE_UNIT_BITS))  # Q30 rad, earth frame
            s.acc_lp = s.acc_lp + _cross(e, s.acc_lp, 30)
        corr = np.concatenate([np.full((n, 1), ONE, np.int64),
                               dx[:, :3] << (30 - 15 - ANGLE_UNIT_BITS - 1)], axis=1)
        s.q = np.where(live[:, None], _qnormalize(_qmul(s.q, corr)), s.q)
        s.bias = sat32(s.bias + rshift(dx[:, 3:], 15 + BIAS_UNIT_BITS - 25))
        sym = s.p + s.p.transpose(0, 2, 1)
        s.p = sat32(rshift(sym, 1))
        d = np.einsum("nii->ni", s.p).copy()
        hi = np.array([c.max_angle_var_q15] * 3 + [c.max_bias_var_q15] * 3, np.int64)
        over = d > hi
        if over.any():  # a variance above its cap: D P D, as the float filter (P stays positive)
            sc = np.where(over, sqrt_wide_q30(div_round(hi << 30, np.maximum(d, 1))), ONE)
            s.p = mul_shift(mul_shift(s.p, sc[:, :, None], 30), sc[:, None, :], 30)
            d = np.einsum("nii->ni", s.p).copy()
        s.p[:, np.arange(6), np.arange(6)] = np.clip(d, 1, hi)
        return s.q

    def _native_step(self, gyr: npt.NDArray[np.int16], acc: npt.NDArray[np.int16],
                     mag: npt.NDArray[np.int16] | None, dt_us: int) -> None:
        assert _native is not None
        words, flags = self._packing.packs(self.state)
        _native.fixed_step_packed(self._coef, words, flags, gyr, acc, mag, dt_us)

    def _heading(self, mag: I64, rot: I64, up_s: I64, live: npt.NDArray[np.bool_], dt: int,
                 w_norm: I64, update: object) -> None:
        s, c, n = self.state, self.c, self.n
        m2 = sum_squares_rshift(mag, 6)  # Q30 µT²
        ok = live & (m2 > 0)
        inv = inv_sqrt_q30(np.maximum(m2, 1))  # Q30 1/µT
        norm16 = div_round(np.int64(1) << 46, np.maximum(inv, 1))  # |m| in Q16 µT
        m_e = _apply(rot, mag)  # Q18
        dip = -rshift(m_e[:, 2] * inv, 18)  # Q30 sine of dip
        known = s.mag_ref_known
        ratio = div_round(norm16 << 30, np.maximum(s.mag_norm_ref, 1))
        disturbed = known & ((np.abs(ratio - ONE) > c.mag_norm_tol_q30)
                             | (np.abs(dip - s.mag_dip_ref) > c.mag_dip_tol_q30))
        s.mag_disturbed_us = np.where(ok & disturbed, s.mag_disturbed_us + dt, 0)
        accept_new = s.mag_disturbed_us > c.mag_accept_us
        alpha = min(ONE, int(div_round(np.int64(dt) << 30, np.int64(c.mag_tau_us))))
        learn = ok & (~known | ~disturbed)
        s.mag_norm_ref = np.where(~known & ok, norm16, np.where(
            learn, s.mag_norm_ref + rshift((norm16 - s.mag_norm_ref) * alpha, 30), s.mag_norm_ref))
        s.mag_dip_ref = np.where(~known & ok, dip, np.where(
            learn, s.mag_dip_ref + rshift((dip - s.mag_dip_ref) * alpha, 30), s.mag_dip_ref))
        s.mag_norm_ref = np.where(accept_new, norm16, s.mag_norm_ref)
        s.mag_dip_ref = np.where(accept_new, dip, s.mag_dip_ref)
        s.mag_disturbed_us = np.where(accept_new, 0, s.mag_disturbed_us)
        s.mag_ref_known = known | ok
        s.mag_disturbed = disturbed & ~accept_new
        use = ok & ~s.mag_disturbed
        h2 = rshift(m_e[:, 0] * m_e[:, 0] + m_e[:, 1] * m_e[:, 1], 6)  # Q30 µT²
        horiz16 = div_round(np.int64(1) << 46, np.maximum(inv_sqrt_q30(np.maximum(h2, 1)), 1))
        use &= horiz16 * 20 > norm16
        psi = atan2_q30(m_e[:, 0], m_e[:, 1])  # Q30 rad
        h = np.zeros((n, 6), np.int64)
        h[:, :3] = -rshift(up_s, ANGLE_UNIT_BITS)
        ratio_nh = div_round(norm16 << 30, np.maximum(horiz16, 1))  # Q30
        # the sample's σ: a calibrated magnetometer's small at rest, growing with the rate
        # (capped at σ_max first, so the sum stays within int64 at any rate)
        noise = np.where(s.mag_calibrated, np.minimum(
            c.mag_cal_noise_q30 + mul_shift_wide(c.mag_rate_gain_q30, w_norm, 30),
            c.sigma_max_q30), c.mag_noise_q30)
        # σ = min(noise · |m| / horiz, σ_max); the ratio is capped first so the product cannot
        # leave int64 (it reaches 20 at the horizontal-field gate)
        ratio_cap = (c.sigma_max_q30 << 30) // np.maximum(noise, 1) + 1
        sig = np.minimum(mul_shift(noise, np.minimum(ratio_nh, ratio_cap), 30), c.sigma_max_q30)
        r = rshift(sig * sig, 37)
        update(h, -psi, r, use, about=up_s)  # type: ignore[operator]
