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
fit is ever tried; the calibration in use is the one loaded from the calibration file. Sans-IO
and clockless, like :mod:`.magcal`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from .calibration import CalibrationError
from .ekf import GRAVITY_M_S2

__all__ = ["AccCalParams", "AccCalState", "AccCalibration", "OnlineAccCal", "fit_accelerometer"]

Array = npt.NDArray[np.float64]
_AXES = ("+x", "−x", "+y", "−y", "+z", "−z")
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


class OnlineAccCal:
    """Per sensor: still poses found in the stream, and the accelerometer calibration in use
    (none until fitted or loaded). :meth:`feed` every frame, :meth:`update` to fit the sensors
    with new poses (see the module docstring)."""

    def __init__(self, n: int, rate_hz: float = 100.0, params: AccCalParams | None = None
                 ) -> None:
        self.n = n
        self.params = params or AccCalParams()
        self.set_rate(rate_hz)
        self.state = [AccCalState(poses=deque(maxlen=self.params.max_poses)) for _ in range(n)]
        self.matrix = np.tile(np.eye(3), (n, 1, 1))  #: (n, 3, 3) in use
        self.bias = np.zeros((n, 3))  #: (n, 3) in use, m/s²
        self._still_s = np.zeros(n)  #: how long each sensor has been still
        self._sum = np.zeros((n, 3))  #: the current pose's samples (after settling)
        self._sq = np.zeros((n, 3))
        self._count = np.zeros(n, np.int64)
        self._span_s = np.zeros(n)
        self._fresh: set[int] = set()  #: sensors with a pose not fitted yet

    def set_rate(self, rate_hz: float) -> None:
        """The device's sample rate: how many samples the guard holds back (a new one starts
        every pose afresh)."""
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        held = max(1, round(self.params.guard_s * rate_hz))
        self._held = np.zeros((held, self.n, 3))  #: the newest still samples, not counted yet
        self._held_n = np.zeros(self.n, np.int64)
        self._slot = 0
        if hasattr(self, "_count"):
            self._count[:] = 0

    @property
    def calibrated(self) -> npt.NDArray[np.bool_]:
        return np.array([st.calibration is not None for st in self.state])

    def missing(self, sensor: int) -> list[str]:
        """The half-axes that no kept pose of ``sensor`` has had pointing up yet."""
        return _missing(np.array(self.state[sensor].poses).reshape(-1, 3),
                        self.params.max_axis_angle_deg)

    def restart(self) -> None:
        """Collect the poses afresh (the calibrations in use stay)."""
        for st in self.state:
            st.poses.clear()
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

    def feed(self, acc_raw: Array, rate_rad_s: Array, usable: npt.NDArray[np.bool_],
             dt_s: float) -> None:
        """One frame: raw specific force (n, 3) m/s², each sensor's raw rate magnitude (n,),
        which sensors' samples to trust."""
        p = self.params
        still = usable & (rate_rad_s < p.still_rate_rad_s) & np.isfinite(acc_raw).all(axis=1)
        ended = ~still & (self._count > 0)
        self._held_n[~still] = 0  # a turn began: the samples held back are its start
        self._still_s = np.where(still, self._still_s + dt_s, 0.0)
        settled = still & (self._still_s > p.settle_s)
        # the sample held longest leaves the guard into the pose, the new one takes its slot
        held = self._held
        counting = settled & (self._held_n == len(held))
        old = held[self._slot]
        self._sum[counting] += old[counting]
        self._sq[counting] += old[counting] ** 2
        self._count[counting] += 1
        self._span_s[counting] += dt_s
        held[self._slot, settled] = acc_raw[settled]
        self._held_n[settled] = np.minimum(self._held_n[settled] + 1, len(held))
        self._slot = (self._slot + 1) % len(held)
        ended |= counting & (self._span_s >= p.max_pose_s)
        for s in np.flatnonzero(ended).tolist():
            self._close(s)

    def _close(self, s: int) -> None:
        p = self.params
        n = int(self._count[s])
        mean = self._sum[s] / n
        spread = np.sqrt(np.maximum(self._sq[s] / n - mean ** 2, 0.0)).max()
        long_enough = self._span_s[s] >= p.min_pose_s
        self._sum[s] = self._sq[s] = 0.0
        self._count[s] = 0
        self._span_s[s] = 0.0
        if not long_enough or spread > p.max_pose_std_m_s2:
            return
        poses = self.state[s].poses
        u = mean / np.linalg.norm(mean)
        for k, old in enumerate(poses):
            if float(u @ old) / float(np.linalg.norm(old)) >= np.cos(np.radians(p.same_pose_deg)):
                del poses[k]
                break
        poses.append(mean)
        self._fresh.add(s)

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
            if st.calibration is not None and cal.sigma_m_s2 > st.calibration.sigma_m_s2:
                st.refused = (f"less well known than the calibration in use (bias σ "
                              f"{1e3 * cal.sigma_m_s2:.3f} against "
                              f"{1e3 * st.calibration.sigma_m_s2:.3f} mm/s²)")
                continue
            self._use(s, cal, "fit")
            accepted.append(s)
        self._fresh.clear()
        return accepted

    def _use(self, sensor: int, cal: AccCalibration, source: str) -> None:
        self.matrix[sensor] = cal.matrix
        self.bias[sensor] = cal.bias_m_s2
        st = self.state[sensor]
        st.calibration, st.source, st.refused = cal, source, ""
