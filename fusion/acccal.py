"""Accelerometer bias, scale and axis errors, from the sensor held still in many orientations.

A MEMS accelerometer reads ``a_raw = D (f + b)``: the specific force ``f`` (gravity, when
still) plus a bias ``b`` of a few milli-g, through a matrix ``D`` of scale errors (a fraction of
a percent) and axes a few tenths of a degree off orthogonal. Nothing the suit does while worn
separates the bias from the sensor's tilt: a still sensor sees gravity from one direction, and
the filter takes ``b`` as a tilt of ``|b⊥| / g`` (0.3° for 5 mg) that a turning segment then
carries into its heading through the field's dip (docs/fusion.md, "the error floor"). Still in
many orientations, though, the sensor's reading lies on an ellipsoid: ``|M (a_raw − b')| = g``
for every orientation, with ``M ≈ D⁻¹`` and ``b' = D b``. That is the classical multi-position
calibration, done before the session with the sensors off the body (the ``acccal`` routine of
the emulator: the sensors' case on a table, turned onto each of its six sides and propped on
each of its twelve edges).

**The fit** (:func:`fit_accelerometer`): one point per still pose (the mean of its samples),
Gauss–Newton on ``r_k = |M (a_k − b')| − g`` for ``b'`` (3) and a symmetric ``M = I + S`` (6;
its antisymmetric part is a rotation, which gravity's magnitude cannot see and the
sensor-to-segment calibration takes up). A weak Gaussian prior (``M`` within
:attr:`AccCalParams.prior_scale` of the identity, ``b'`` within ``prior_bias_m_s2`` of zero)
keeps what the poses do not determine where it started: six faces fix the bias and the three
scales but not the off-diagonal terms, which need the edges. Its posterior standard deviation
says how well the bias is known.

**What it refuses** (:class:`AccCalParams`): poses that do not have each of the sensor's six
half-axes within ``max_axis_angle_deg`` of up at least once (it names the ones missing), a
fit whose poses are off the ellipsoid by more than ``max_residual_m_s2`` RMS (a pose taken
while the sensor was moving), a bias above ``max_bias_m_s2`` or a matrix further than
``max_matrix`` from the identity (not a calibration: a sensor fault), and a bias known less
well than ``max_sigma_m_s2``.

:class:`OnlineAccCal` finds the still poses in the stream itself (every sensor at once): a
sensor turning slower than ``still_rate_rad_s`` for ``settle_s`` starts a pose, whose samples
are averaged until it moves (or ``max_pose_s``); a pose that moved within it (its samples'
spread above ``max_pose_std_m_s2``) is dropped, one within ``same_pose_deg`` of a kept one
replaces it (a sensor lying still for minutes is one pose, not hundreds). Whenever a sensor
has a new pose and covers its six half-axes, it is fitted; the fit replaces the one in use if
it knows the bias at least as well. Worn on the body, the poses are all nearly upright and no
fit is ever tried; the calibration in use is the one loaded from the calibration file.

**The gyroscope from the same routine** (:func:`fit_gyro_turns`): between two kept poses the
sensor turned, and the direction of up is known at both ends from the calibrated
accelerometer. The rates read in between, less the bias read at rest on both sides and
integrated through ``G`` (``ω = G (ω_raw − b)``), must carry the first onto the second: two
equations per turn, nine unknowns, the routine's eighteen turns about ever-changing axes
enough to know every entry of ``G`` to a few hundredths of a percent — ten times better than
the field's fit (:mod:`.gyrocal`), whose 0.3 µT noise against a 49 µT field is the limit there.
:meth:`OnlineAccCal.update_gyro` fits every sensor with a new turn and ``min_turns`` of them.

Sans-IO and clockless, like :mod:`.magcal`.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from .calibration import CalibrationError
from .ekf import GRAVITY_M_S2, _skew
from .gyrocal import GyroCalibration
from .quaternion import from_rotvec, mul, normalize, to_matrix

__all__ = ["AccCalParams", "AccCalState", "AccCalibration", "OnlineAccCal", "Turn",
           "fit_accelerometer", "fit_gyro_turns"]

Array = npt.NDArray[np.float64]
_AXES = ("+x", "−x", "+y", "−y", "+z", "−z")
FIT_EVERY = 3  #: turns between one gyroscope fit of a sensor and the next
_HALF_AXES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]])
#: the symmetric matrix's six free entries, in the order of the fit's parameters 3..8
_SYM = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


@dataclass(frozen=True)
class AccCalibration:
    """``a = matrix @ (a_raw − bias_m_s2)``, in m/s², the sensor's own axes."""

    bias_m_s2: Array  #: (3,)
    matrix: Array  #: (3, 3) symmetric, near the identity
    residual_m_s2: float  #: RMS of ``|a| − g`` over the poses fitted
    sigma_m_s2: float  #: the bias's largest posterior standard deviation
    poses: int  #: still poses fitted

    def apply(self, acc_raw: npt.ArrayLike) -> Array:
        out: Array = np.einsum("ij,...j->...i", self.matrix,
                               np.asarray(acc_raw, np.float64) - self.bias_m_s2)
        return out


@dataclass(frozen=True)
class AccCalParams:
    prior_scale: float = 0.02  #: σ of each entry of ``M − I`` before the poses
    prior_bias_m_s2: float = 0.5  #: σ of each axis of the bias before the poses (50 mg)
    pose_noise_m_s2: float = 0.004  #: σ of a still pose's mean against the ellipsoid
    max_axis_angle_deg: float = 50.0  #: each half-axis must have been this near down
    max_residual_m_s2: float = 0.03
    max_bias_m_s2: float = 1.0
    max_matrix: float = 0.1
    max_sigma_m_s2: float = 0.01
    still_rate_rad_s: float = 0.1  #: slower than this is still (5.7°/s, the gyro's bias in)
    settle_s: float = 0.3  #: still this long before a pose's samples count
    #: and a sample counts only if the sensor is still this long after it: a turn's start
    #: (the case tipping) accelerates the sensor a moment before its rate shows it
    guard_s: float = 0.2
    min_pose_s: float = 0.5  #: a pose's samples must span this much
    max_pose_s: float = 3.0  #: a pose is closed after this long (a still sensor: one pose)
    max_pose_std_m_s2: float = 0.05  #: a pose whose samples spread more moved
    same_pose_deg: float = 10.0  #: a pose this near a kept one replaces it
    max_poses: int = 48  #: kept per sensor, the newest
    # the gyroscope from the turns between poses (:func:`fit_gyro_turns`)
    gyro_prior: float = 0.02  #: σ of each entry of the gyroscope's matrix about the identity
    turn_noise_rad: float = 5e-4  #: σ of a turn's end direction of up against the gravity's
    min_turn_deg: float = 20.0  #: a turn that tips up less than this is not kept
    max_turn_s: float = 10.0  #: nor one that lasts longer (a worn suit walking between poses)
    min_turns: int = 12  #: turns needed before the gyroscope is fitted
    max_turns: int = 24  #: kept per sensor, the newest
    max_turn_residual_rad: float = 0.003  #: a fit whose turns end further off is refused
    max_gyro_sigma: float = 0.002  #: as is one that knows an entry less well than this


def fit_accelerometer(means: npt.ArrayLike, params: AccCalParams | None = None,
                      g: float = GRAVITY_M_S2) -> AccCalibration:
    """Bias and symmetric matrix from still poses' mean readings (K, 3) in m/s² (see the module
    docstring); raises :class:`CalibrationError` naming what is wrong with the poses."""
    p = params or AccCalParams()
    a = np.asarray(means, np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise CalibrationError(f"still poses must be (K, 3), got {a.shape}")
    if not np.isfinite(a).all():
        raise CalibrationError("a still pose's mean is NaN or infinite")
    missing = _missing(a, p.max_axis_angle_deg)  # still, the reading points up
    if missing:
        raise CalibrationError(f"{len(a)} still poses never had the sensor's "
                               f"{', '.join(missing)} axis pointing up (within "
                               f"{p.max_axis_angle_deg:.0f}°): lay it on every side")
    x = np.zeros(9)  # bias (3), then the entries of S in _SYM's order
    prior = np.concatenate([np.full(3, p.prior_bias_m_s2), np.full(6, p.prior_scale)])
    for _ in range(10):
        m = _matrix(x)
        v = a - x[:3]
        w = v @ m.T
        norm = np.linalg.norm(w, axis=1)
        n = w / norm[:, None]
        r = norm - g
        jac = np.empty((len(a), 9))
        jac[:, :3] = -n @ m
        for col, (i, j) in enumerate(_SYM, start=3):
            jac[:, col] = n[:, i] * v[:, j] + (n[:, j] * v[:, i] if i != j else 0.0)
        # whitened: the poses by their noise, the prior by its σ (about zero)
        h = jac.T @ jac / p.pose_noise_m_s2 ** 2 + np.diag(1.0 / prior ** 2)
        grad = jac.T @ r / p.pose_noise_m_s2 ** 2 + x / prior ** 2
        step = np.linalg.solve(h, grad)
        x -= step
        if np.abs(step).max() < 1e-10:
            break
    m = _matrix(x)
    resid = np.linalg.norm((a - x[:3]) @ m.T, axis=1) - g
    cov = np.linalg.inv(h)
    cal = AccCalibration(x[:3].copy(), m, float(np.sqrt(np.mean(resid ** 2))),
                         float(np.sqrt(np.diag(cov)[:3].max())), len(a))
    if cal.residual_m_s2 > p.max_residual_m_s2:
        raise CalibrationError(f"the still poses are off the fitted ellipsoid by "
                               f"{cal.residual_m_s2:.3f} m/s² RMS (more than "
                               f"{p.max_residual_m_s2}): a pose was taken while moving")
    if np.linalg.norm(cal.bias_m_s2) > p.max_bias_m_s2 or \
            np.abs(m - np.eye(3)).max() > p.max_matrix:
        raise CalibrationError(f"bias {np.round(cal.bias_m_s2, 3).tolist()} m/s², matrix "
                               f"{np.abs(m - np.eye(3)).max():.3f} from the identity: beyond "
                               "a part's tolerance, not a calibration")
    if cal.sigma_m_s2 > p.max_sigma_m_s2:
        raise CalibrationError(f"the bias is known to {cal.sigma_m_s2:.4f} m/s² only (more "
                               f"than {p.max_sigma_m_s2}): more poses, on every side")
    return cal


@dataclass(frozen=True)
class Turn:
    """One sensor turned from one still pose to the next: the mean raw readings of both
    (specific force m/s², rate rad/s) and the raw rates in between (every sample, the device's
    convention: each the rate over the interval that ends at it)."""

    acc_from: Array  #: (3,)
    gyr_from: Array  #: (3,) the gyroscope's reading at rest there: its bias
    acc_to: Array
    gyr_to: Array
    rates: Array  #: (m, 3)


def fit_gyro_turns(turns: Sequence[Sequence[Turn]], acc: Sequence[AccCalibration], dt_s: float,
                   params: AccCalParams | None = None) -> list[GyroCalibration | CalibrationError]:
    """Each sensor's gyroscope matrix ``G`` (``ω = G (ω_raw − b)``) from its turns between still
    poses: integrated with ``G``, the rates of a turn must carry the direction of up at its
    start (the accelerometer's, calibrated by ``acc``) onto the one at its end. Gauss–Newton
    on all nine entries with a prior of ``gyro_prior`` about the identity, the residual linear
    in ``G − I`` about the current estimate (the turn's rotation perturbed sample by sample),
    every sensor at once; ``G`` so fitted takes the gyroscope into the accelerometer's axes.
    One result per sensor: the calibration, or the :class:`CalibrationError` saying why not."""
    p = params or AccCalParams()
    sensors = len(turns)
    out: list[GyroCalibration | CalibrationError] = [CalibrationError("no turns")] * sensors
    if sensors == 0:
        return out
    k_max = max(len(t) for t in turns)
    m_max = max((len(x.rates) for t in turns for x in t), default=0)
    rates = np.zeros((sensors, k_max, m_max, 3))  # padded with rest: no rotation
    up0 = np.tile([0.0, 0.0, 1.0], (sensors, k_max, 1))
    up1 = up0.copy()
    real = np.zeros((sensors, k_max), bool)
    for s, (ts, cal) in enumerate(zip(turns, acc, strict=True)):
        for k, x in enumerate(ts):
            rates[s, k, :len(x.rates)] = x.rates - (x.gyr_from + x.gyr_to) / 2
            a, b = cal.apply(x.acc_from), cal.apply(x.acc_to)
            up0[s, k], up1[s, k] = a / np.linalg.norm(a), b / np.linalg.norm(b)
            real[s, k] = True
    g = np.tile(np.eye(3), (sensors, 1, 1))
    w = real[..., None].astype(np.float64) / p.turn_noise_rad  # padding weighs nothing
    cross = _skew(up0.reshape(-1, 3)).reshape(sensors, k_max, 3, 3)  # [up0]×
    for _ in range(4):
        # each turn integrated with G; Q the rotation so far before each sample
        q = np.tile([1.0, 0.0, 0.0, 0.0], (sensors, k_max, 1))
        mq = np.empty((sensors, k_max, m_max, 3, 3))
        omega = np.einsum("sij,skmj->skmi", g, rates) * dt_s
        for i in range(m_max):
            mq[:, :, i] = to_matrix(q)
            q = normalize(mul(q, from_rotvec(omega[:, :, i])))
        r_end = to_matrix(q)  # start frame → end frame, as a rotation of the sensor
        resid = np.einsum("skji,skj->ski", r_end, up0) - up1  # Rᵀ up0 against up1
        # G − I perturbed by E turns the rotation by δ = Σᵢ Qᵢ E uᵢ Δt (start frame), and
        # Rᵀ up0 by Rᵀ [up0]× δ
        d_delta = dt_s * np.einsum("skmia,skmb->skiab", mq, rates).reshape(sensors, k_max, 3, 9)
        jac = np.einsum("skji,skjl,sklp->skip", r_end, cross, d_delta) * w[..., None]
        jw = jac.reshape(sensors, 3 * k_max, 9)
        rw = (resid * w).reshape(sensors, 3 * k_max)
        e = (g - np.eye(3)).reshape(sensors, 9)
        info = np.einsum("sri,srj->sij", jw, jw) + np.eye(9) / p.gyro_prior ** 2
        grad = np.einsum("sri,sr->si", jw, rw) + e / p.gyro_prior ** 2
        g = g - np.linalg.solve(info, grad[..., None])[..., 0].reshape(sensors, 3, 3)
    rms = np.sqrt(np.sum(resid ** 2 * real[..., None], axis=(1, 2)) /
                  np.maximum(2 * real.sum(axis=1), 1))  # two directions of up per turn
    sigma = np.sqrt(np.diagonal(np.linalg.inv(info), axis1=1, axis2=2)).reshape(sensors, 3, 3)
    for s in range(sensors):
        n = int(real[s].sum())
        if n < p.min_turns:
            out[s] = CalibrationError(f"{n} turns between still poses (needs {p.min_turns})")
        elif rms[s] > p.max_turn_residual_rad:
            out[s] = CalibrationError(f"the turns end {np.degrees(rms[s]):.2f}° RMS off the "
                                      f"poses (more than "
                                      f"{np.degrees(p.max_turn_residual_rad):.2f}°): a pose "
                                      "moved, or the rates were cut short")
        elif np.abs(g[s] - np.eye(3)).max() > 0.1:
            out[s] = CalibrationError("the gyroscope's matrix is more than 0.1 from the "
                                      "identity: not a calibration")
        elif sigma[s].max() > p.max_gyro_sigma:
            out[s] = CalibrationError(f"the turns know the gyroscope to {100 * sigma[s].max():.2f}"
                                      f" % only (more than {100 * p.max_gyro_sigma:.2f} %): "
                                      "turn about every axis")
        else:
            # (the real turns come first, the padding after them)
            turned = float(np.arccos(np.clip(np.einsum("ki,ki->k", up0[s, :n], up1[s, :n]),
                                             -1.0, 1.0)).sum())
            out[s] = GyroCalibration(g[s].copy(), sigma[s], n, turned, info[s].copy())
    return out


def _missing(means: Array, angle_deg: float) -> list[str]:
    """The half-axes that no pose's reading (up, for a still sensor) came within
    ``angle_deg`` of."""
    if len(means) == 0:
        return list(_AXES)
    up = means / np.maximum(np.linalg.norm(means, axis=1, keepdims=True), 1e-9)
    near = (up @ _HALF_AXES.T).max(axis=0) >= np.cos(np.radians(angle_deg))
    return [ax for ax, ok in zip(_AXES, near, strict=True) if not ok]


def _matrix(x: Array) -> Array:
    m = np.eye(3)
    for k, (i, j) in enumerate(_SYM):
        m[i, j] += x[3 + k]
        if i != j:
            m[j, i] += x[3 + k]
    return m


@dataclass
class AccCalState:
    """One sensor's accelerometer calibration, for the status view."""

    calibration: AccCalibration | None = None
    source: str = ""  #: "fit" (this run) or "file" (loaded), while calibrated
    refused: str = ""  #: why the latest fit was refused (empty: none refused)
    poses: deque[Array] = field(default_factory=deque)  #: the kept still poses' means
    turns: deque[Turn] = field(default_factory=deque)  #: the kept turns between them
    #: the gyroscope's matrix from the turns (what the pipeline takes into use), and why the
    #: latest such fit was refused
    gyro: GyroCalibration | None = None
    gyro_refused: str = ""


class OnlineAccCal:
    """Per sensor: still poses found in the stream, and the accelerometer calibration in use
    (none until fitted or loaded). :meth:`feed` every frame, :meth:`update` to fit the sensors
    with new poses (see the module docstring)."""

    def __init__(self, n: int, rate_hz: float = 100.0, params: AccCalParams | None = None
                 ) -> None:
        self.n = n
        self.params = params or AccCalParams()
        self.state = [AccCalState(poses=deque(maxlen=self.params.max_poses),
                                  turns=deque(maxlen=self.params.max_turns)) for _ in range(n)]
        self.matrix = np.tile(np.eye(3), (n, 1, 1))  #: (n, 3, 3) in use
        self.bias = np.zeros((n, 3))  #: (n, 3) in use, m/s²
        self._still_s = np.zeros(n)  #: how long each sensor has been still
        self._sum = np.zeros((n, 3))  #: the current pose's samples (after settling)
        self._sq = np.zeros((n, 3))
        self._gsum = np.zeros((n, 3))  #: the current pose's raw rates (its gyroscope's bias)
        self._count = np.zeros(n, np.int64)
        self._span_s = np.zeros(n)
        self._fresh: set[int] = set()  #: sensors with a pose not fitted yet
        self._turned: set[int] = set()  #: sensors with a turn their gyroscope fit has not seen
        #: the previous kept pose of each sensor, (acc, gyr) means, and the frame after its last
        #: counted sample (where the next turn starts; −1: none since a gap)
        self._last: list[tuple[Array, Array] | None] = [None] * n
        self._turn_from = np.full(n, -1, np.int64)
        self.set_rate(rate_hz)

    def set_rate(self, rate_hz: float) -> None:
        """The device's sample rate: how many samples the guard holds back (a new one starts
        every pose afresh)."""
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.dt_s = 1.0 / rate_hz
        held = max(1, round(self.params.guard_s * rate_hz))
        #: the newest still samples (specific force, rate), not counted yet
        self._held = np.zeros((held, self.n, 6))
        self._held_n = np.zeros(self.n, np.int64)
        self._slot = 0
        #: every frame's raw rates, for the turns between poses
        self._rates = np.zeros((max(2, round(self.params.max_turn_s * rate_hz)), self.n, 3))
        self._frame = 0
        self._count[:] = 0
        self._turn_from[:] = -1

    def missing(self, sensor: int) -> list[str]:
        """The half-axes that no kept pose of ``sensor`` has had pointing up yet."""
        return _missing(np.array(self.state[sensor].poses).reshape(-1, 3),
                        self.params.max_axis_angle_deg)

    def restart(self) -> None:
        """Collect the poses afresh (the calibrations in use stay)."""
        for st in self.state:
            st.poses.clear()
            st.turns.clear()
        self._last = [None] * self.n
        self._turn_from[:] = -1
        self._count[:] = 0
        self._held_n[:] = 0
        self._still_s[:] = 0.0
        self._fresh.clear()

    def load(self, sensor: int, cal: AccCalibration) -> None:
        """Use a calibration from elsewhere (the calibration file) until a fit from this run
        that knows the bias at least as well replaces it."""
        self._use(sensor, cal, "file")

    def apply(self, acc_raw: Array) -> Array:
        """Raw specific force (n, 3) in m/s² → calibrated."""
        out: Array = np.einsum("nij,nj->ni", self.matrix, acc_raw - self.bias)
        return out

    def feed(self, acc_raw: Array, gyr_raw: Array, usable: npt.NDArray[np.bool_],
             dt_s: float, gap: bool = False) -> None:
        """One frame: raw specific force (n, 3) m/s², raw rate (n, 3) rad/s, which sensors'
        samples to trust; ``gap``: frames were lost before this one (no turn spans it)."""
        p = self.params
        ring = self._rates
        if gap:
            self._turn_from[:] = -1
        ring[self._frame % len(ring)] = np.nan_to_num(gyr_raw)
        self._frame += 1
        rate = np.sqrt(np.einsum("ni,ni->n", gyr_raw, gyr_raw))
        still = usable & (rate < p.still_rate_rad_s) & np.isfinite(acc_raw).all(axis=1)
        ended = ~still & (self._count > 0)
        self._held_n[~still] = 0  # a turn began: the samples held back are its start
        self._still_s = np.where(still, self._still_s + dt_s, 0.0)
        settled = still & (self._still_s > p.settle_s)
        # the sample held longest leaves the guard into the pose, the new one takes its slot
        held = self._held
        counting = settled & (self._held_n == len(held))
        old = held[self._slot]
        self._sum[counting] += old[counting, :3]
        self._sq[counting] += old[counting, :3] ** 2
        self._gsum[counting] += old[counting, 3:]
        self._count[counting] += 1
        self._span_s[counting] += dt_s
        held[self._slot, settled, :3] = acc_raw[settled]
        held[self._slot, settled, 3:] = gyr_raw[settled]
        self._held_n[settled] = np.minimum(self._held_n[settled] + 1, len(held))
        self._slot = (self._slot + 1) % len(held)
        ended |= counting & (self._span_s >= p.max_pose_s)
        for s in np.flatnonzero(ended).tolist():
            self._close(s)

    def _close(self, s: int) -> None:
        p = self.params
        n = int(self._count[s])
        mean = self._sum[s] / n
        gyr = self._gsum[s] / n
        spread = np.sqrt(np.maximum(self._sq[s] / n - mean ** 2, 0.0)).max()
        long_enough = self._span_s[s] >= p.min_pose_s
        self._sum[s] = self._sq[s] = self._gsum[s] = 0.0
        self._count[s] = 0
        self._span_s[s] = 0.0
        if not long_enough or spread > p.max_pose_std_m_s2:
            return
        self._keep_turn(s, mean, gyr)
        poses = self.state[s].poses
        u = mean / np.linalg.norm(mean)
        for k, old in enumerate(poses):
            if float(u @ old) / float(np.linalg.norm(old)) >= np.cos(np.radians(p.same_pose_deg)):
                del poses[k]
                break
        poses.append(mean)
        self._fresh.add(s)

    def _keep_turn(self, s: int, acc: Array, gyr: Array) -> None:
        """A pose kept: the turn from the one before it if it is whole and tips up far enough,
        and this pose where the next starts. A turn is every rate from the last sample one pose
        counted to the last the next counted (still samples at both ends carry no rotation;
        the samples after it, the guard's, may already be the next turn's)."""
        p, ring = self.params, self._rates
        end = self._frame - len(self._held) - 1  # after this pose's last counted sample
        start, last = int(self._turn_from[s]), self._last[s]
        if last is not None and start >= 0 and end - start <= len(ring):
            a0, g0 = last
            tipped = np.degrees(np.arccos(np.clip(
                float(a0 @ acc) / float(np.linalg.norm(a0) * np.linalg.norm(acc)), -1.0, 1.0)))
            if tipped >= p.min_turn_deg:
                rates = ring[np.arange(start, end) % len(ring), s]
                # the still samples at both ends carry no rotation: the fit integrates only
                # from just before the sensor moved to just after it stopped
                moving = np.flatnonzero(np.linalg.norm(rates - (g0 + gyr) / 2, axis=1) >=
                                        p.still_rate_rad_s)
                if moving.size:
                    rates = rates[max(0, int(moving[0]) - 2):int(moving[-1]) + 3]
                self.state[s].turns.append(Turn(a0, g0, acc, gyr, rates.copy()))
                self._turned.add(s)
        self._last[s] = (acc, gyr)
        self._turn_from[s] = end

    def update(self) -> list[int]:
        """Fit every sensor with a new pose that covers its six half-axes; returns the sensors
        whose fit was taken into use."""
        accepted = []
        for s in sorted(self._fresh):
            st = self.state[s]
            if self.missing(s):
                continue
            try:
                cal = fit_accelerometer(np.array(st.poses), self.params)
            except CalibrationError as e:
                st.refused = str(e)
                continue
            # (a refit of nearly the same poses knows the bias as well, to rounding: taken)
            if st.calibration is not None and cal.sigma_m_s2 > 1.001 * st.calibration.sigma_m_s2:
                st.refused = (f"less well known than the calibration in use (bias σ "
                              f"{1e3 * cal.sigma_m_s2:.3f} against "
                              f"{1e3 * st.calibration.sigma_m_s2:.3f} mm/s²)")
                continue
            self._use(s, cal, "fit")
            accepted.append(s)
        self._fresh.clear()
        return accepted

    def update_gyro(self) -> list[int]:
        """Fit the gyroscope of every sensor with a new turn, an accelerometer calibration and
        enough turns (:func:`fit_gyro_turns`, all at once); returns the sensors whose fit
        replaced the one before it (in :attr:`AccCalState.gyro`: it knows every entry at least
        as well)."""
        p = self.params
        # fitted at min_turns, then every FIT_EVERY turns more (and when the newest push the
        # oldest out): a fit stalls the stream a few tenths of a second for all 17
        todo = [s for s in sorted(self._turned) if self.state[s].calibration is not None and
                len(self.state[s].turns) >= p.min_turns and
                (len(self.state[s].turns) - p.min_turns) % FIT_EVERY == 0]
        self._turned.clear()
        if not todo:
            return []
        fits = fit_gyro_turns([self.state[s].turns for s in todo],
                              [self.state[s].calibration for s in todo],  # type: ignore[misc]
                              self.dt_s, p)
        accepted = []
        for s, fit in zip(todo, fits, strict=True):
            st = self.state[s]
            if isinstance(fit, CalibrationError):
                st.gyro_refused = str(fit)
            elif st.gyro is not None and fit.sigma_max > st.gyro.sigma_max:
                st.gyro_refused = (f"less well known than the fit in use (σ "
                                   f"{100 * fit.sigma_max:.3f} % against "
                                   f"{100 * st.gyro.sigma_max:.3f} %)")
            else:
                st.gyro, st.gyro_refused = fit, ""
                accepted.append(s)
        return accepted

    def _use(self, sensor: int, cal: AccCalibration, source: str) -> None:
        self.matrix[sensor] = cal.matrix
        self.bias[sensor] = cal.bias_m_s2
        st = self.state[sensor]
        st.calibration, st.source, st.refused = cal, source, ""
