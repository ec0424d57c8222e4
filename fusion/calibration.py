"""Calibration: gyroscope bias at rest, magnetometer hard and soft iron, sensor-to-segment
alignment from a static pose, and the heading reset. Pure numpy; every function takes what was
recorded and returns a frozen result, or raises :class:`CalibrationError` saying what was wrong
with the recording.

Frames: sensor orientations are sensor → ENU (:mod:`.quaternion`). The body frame is x forward,
y left, z up. A segment's frame is the body frame in the N-pose (standing, arms down, palms in):
in that pose every segment's orientation is the body's heading alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from .quaternion import conj, from_axis_angle, mul, normalize, rotate

__all__ = [
    "CalibrationError",
    "GyroBias",
    "MagCalibration",
    "SensorToSegment",
    "facing_from_poses",
    "field_heading_error",
    "fit_hard_iron",
    "fit_hard_iron_aided",
    "fit_magnetometer",
    "gyro_bias",
    "heading_of",
    "heading_reset",
    "pose_orientations",
]

Array = npt.NDArray[np.float64]
Pose = Literal["npose", "tpose"]


class CalibrationError(ValueError):
    """The recording cannot give a calibration; the message says why."""


# -- gyroscope ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class GyroBias:
    bias_rad_s: Array  #: (..., 3)
    noise_rad_s: Array  #: (..., 3) standard deviation per axis during the rest period
    samples: int


def gyro_bias(gyr_rad_s: npt.ArrayLike, max_noise_rad_s: float = 0.02) -> GyroBias:
    """The mean rate over a rest period of shape (T, 3) or (T, N, 3).

    Refuses a period in which any sensor moved (a standard deviation above ``max_noise_rad_s``):
    a bias taken while moving would be wrong by the motion.
    """
    g = np.asarray(gyr_rad_s, np.float64)
    if g.ndim < 2 or g.shape[-1] != 3:
        raise CalibrationError(f"gyroscope samples must be (T, 3) or (T, N, 3), got {g.shape}")
    if g.shape[0] < 10:
        raise CalibrationError(f"need at least 10 samples at rest, got {g.shape[0]}")
    if not np.all(np.isfinite(g)):
        raise CalibrationError("the rest period contains NaN or infinite samples")
    std = g.std(axis=0)
    moving = std.max(axis=-1) > max_noise_rad_s
    if np.any(moving):
        which = np.flatnonzero(np.atleast_1d(moving)).tolist()
        raise CalibrationError(
            f"not at rest: rate standard deviation up to {float(std.max()):.4f} rad/s exceeds "
            f"{max_noise_rad_s} rad/s (sensor index {which})")
    return GyroBias(g.mean(axis=0), std, g.shape[0])


# -- magnetometer ------------------------------------------------------------------------------


@dataclass(frozen=True)
class MagCalibration:
    """``m_cal = soft_iron @ (m_raw − hard_iron)``, scaled so that |m_cal| is ``field_ut``."""

    hard_iron_ut: Array  #: (3,)
    soft_iron: Array  #: (3, 3), symmetric positive definite
    field_ut: float  #: the field strength the calibrated samples have
    residual_pct: float  #: RMS of (|m_cal| / field − 1) over the sweep, in percent
    coverage: float  #: 0..1: how evenly the sweep covered all directions (1: a whole sphere)

    def apply(self, mag_raw: npt.ArrayLike) -> Array:
        m = np.asarray(mag_raw, np.float64)
        out: Array = (m - self.hard_iron_ut) @ self.soft_iron.T
        return out

    @property
    def good(self) -> bool:
        """Fit within 2 % and a sweep covering a reasonable part of the sphere."""
        return self.residual_pct < 2.0 and self.coverage > 0.3


def _mag_samples(mag_raw: npt.ArrayLike, min_samples: int) -> Array:
    """The finite rows of a (T, 3) sweep, at least ``min_samples`` of them."""
    m = np.asarray(mag_raw, np.float64)
    if m.ndim != 2 or m.shape[1] != 3:
        raise CalibrationError(f"magnetometer samples must be (T, 3), got {m.shape}")
    m = m[np.all(np.isfinite(m), axis=1)]
    if m.shape[0] < min_samples:
        raise CalibrationError(f"need at least {min_samples} finite samples, got {m.shape[0]}")
    return m


def fit_magnetometer(mag_raw: npt.ArrayLike, field_ut: float | None = None,
                     min_samples: int = 50) -> MagCalibration:
    """Hard- and soft-iron calibration from a rotation sweep, by an ellipsoid fit.

    Fits the quadric ``mᵀ A m + bᵀ m = 1`` by linear least squares, takes its centre as the
    hard-iron offset and the symmetric square root of its shape as the soft-iron matrix. The
    scale is ``field_ut`` if given (the local field, say from a geomagnetic model), else the
    mean radius of the raw samples about the centre, so a good sensor stays near its own scale.
    """
    m = _mag_samples(mag_raw, min_samples)
    # normalise for conditioning; undo afterwards
    c0 = m.mean(axis=0)
    s0 = float(np.sqrt(np.mean(np.sum((m - c0) ** 2, axis=1)))) or 1.0
    x, y, z = ((m - c0) / s0).T
    d = np.column_stack([x * x, y * y, z * z, 2 * y * z, 2 * x * z, 2 * x * y, 2 * x, 2 * y, 2 * z])
    v, *_ = np.linalg.lstsq(d, np.ones(m.shape[0]), rcond=None)
    a = np.array([[v[0], v[5], v[4]], [v[5], v[1], v[3]], [v[4], v[3], v[2]]])
    lin = v[6:]
    try:
        centre = -np.linalg.solve(a, lin)
    except np.linalg.LinAlgError:
        raise CalibrationError("the sweep is degenerate: rotate the sensor through more "
                               "orientations") from None
    k = 1.0 + centre @ a @ centre
    shape = a / k
    w, vec = np.linalg.eigh(shape)
    if not (k > 0 and np.all(w > 0)):
        raise CalibrationError("the samples do not lie on an ellipsoid: the sweep covered too "
                               "few orientations, or the field changed during it")
    sqrt_shape = (vec * np.sqrt(w)) @ vec.T  # unit-radius map, in normalised units
    hard = c0 + s0 * centre
    unit = (m - hard) @ (sqrt_shape / s0).T
    radius = float(np.mean(np.linalg.norm(m - hard, axis=1)))
    scale = field_ut if field_ut is not None else radius
    if not scale > 0:
        raise CalibrationError(f"field strength must be positive, got {scale}")
    soft = sqrt_shape / s0 * scale
    norms = np.linalg.norm(unit, axis=1)
    residual = float(np.sqrt(np.mean((norms - 1.0) ** 2)) * 100)
    dirs = unit / norms[:, None]
    cov = dirs.T @ dirs / dirs.shape[0]  # a whole sphere gives I/3
    coverage = float(np.clip(3 * np.linalg.eigvalsh(cov).min(), 0, 1))
    return MagCalibration(hard, soft, float(scale), residual, coverage)


def fit_hard_iron(mag_raw: npt.ArrayLike, min_samples: int = 20) -> MagCalibration:
    """Hard iron only, by a sphere fit: for a sensor that cannot be turned through the whole
    sphere (a thigh, the pelvis), whose samples fill only a band or a cap. Linear least squares
    on ``|m|² = 2 m·c + (r² − |c|²)``, well posed once the directions span more than a circle;
    the soft iron is left at the identity (its scale and skew stay in the field)."""
    m = _mag_samples(mag_raw, min_samples)
    c0 = m.mean(axis=0)
    x = m - c0
    a = np.column_stack([2 * x, np.ones(len(x))])
    sol, _, rank, sv = np.linalg.lstsq(a, np.sum(x * x, axis=1), rcond=None)
    if rank < 4 or sv[-1] < 1e-6 * sv[0]:
        raise CalibrationError("the sweep is degenerate: turn the sensor through more "
                               "directions")
    centre = sol[:3]
    r2 = sol[3] + centre @ centre
    if not r2 > 0:
        raise CalibrationError("the samples do not lie on a sphere")
    radius = float(np.sqrt(r2))
    hard = c0 + centre
    v = m - hard
    norms = np.linalg.norm(v, axis=1)
    residual = float(np.sqrt(np.mean((norms / radius - 1.0) ** 2)) * 100)
    dirs = v / norms[:, None]
    coverage = float(np.clip(3 * np.linalg.eigvalsh(dirs.T @ dirs / len(dirs)).min(), 0, 1))
    return MagCalibration(hard, np.eye(3), radius, residual, coverage)


def fit_hard_iron_aided(mag_raw: npt.ArrayLike, up: npt.ArrayLike, field_ut: float,
                        vertical_ut: float, min_samples: int = 12, *,
                        weights: npt.ArrayLike | None = None, soft_sigma: float = 0.0,
                        noise_ut: float = 0.3, vertical_noise_ut: float = 1.0) -> MagCalibration:
    """Hard iron (and, with ``soft_sigma`` > 0, soft iron) for a sensor whose directions need
    not cover the sphere (the pelvis turning about the vertical, a thigh): with the earth's
    field known from the other sensors — its strength ``field_ut`` and its component along up,
    ``vertical_ut`` — and each sample's up direction in the sensor's axes (``up``, (T, 3), from
    the filter's inclination), a ring of directions fixes the offset in its plane and the
    vertical component fixes it along the ring's axis, which a sphere fit to a ring leaves open.

    Least squares on ``|m − h| = field_ut`` and ``up·(m − h) = vertical_ut``, the first
    linearised about the previous estimate (a few rounds), each sample weighted by ``weights``
    (default: all alike; giving each direction cell one sample's worth, however many it holds,
    makes their sum the cells', and it is against that many samples that the prior below is
    weighed). With ``soft_sigma`` > 0 the soft iron S (symmetric) is fitted too, by
    Gauss–Newton on ``|S(m − h)| = field_ut`` (noise ``noise_ut``) and ``up·S(m − h) =
    vertical_ut`` (noise ``vertical_noise_ut``: a degree of tilt is 0.8 µT of it), each entry
    of S − I held to zero by a prior of σ ``soft_sigma``: the directions swept fix the soft
    iron's part along them — for a ring, the part a heading is made of — and leave the rest to
    the prior, where a free ellipsoid fit to a ring has no answer. ``coverage`` is the ring's:
    1 for directions all round the up axis, 0 for one direction."""
    m = np.asarray(mag_raw, np.float64)
    u = np.asarray(up, np.float64)
    if u.shape != m.shape:
        raise CalibrationError(f"up directions {u.shape} must match the samples {m.shape}")
    w = np.ones(len(m)) if weights is None else np.asarray(weights, np.float64)
    if w.shape != (len(m),) or not np.all(w >= 0):
        raise CalibrationError(f"weights {w.shape} must be one per sample, none negative")
    ok = np.all(np.isfinite(m), axis=1) & np.all(np.isfinite(u), axis=1) & (w > 0)
    w = w[ok]
    m = _mag_samples(m[ok], min_samples)
    u = u[ok] / np.linalg.norm(u[ok], axis=1, keepdims=True)
    if not (field_ut > 0 and abs(vertical_ut) < field_ut):
        raise CalibrationError(f"a field of {field_ut} µT cannot have {vertical_ut} µT along up")
    sw = np.sqrt(np.concatenate([w, w]))
    a = np.vstack([m / field_ut, u]) * sw[:, None]
    sv = np.linalg.svd(a, compute_uv=False)
    if sv[-1] < 1e-3 * sv[0]:
        raise CalibrationError("the sweep is degenerate: turn the sensor round the vertical")
    hard = np.zeros(3)
    for _ in range(20):
        rhs = np.concatenate([(np.sum(m * m, axis=1) - field_ut ** 2 + hard @ hard) /
                              (2 * field_ut), np.sum(u * m, axis=1) - vertical_ut])
        new, *_ = np.linalg.lstsq(a, rhs * sw, rcond=None)
        done = float(np.linalg.norm(new - hard)) < 1e-6
        hard = new
        if done:
            break
    # the ring: the horizontal directions' spread about the mean up (2 × the smaller
    # eigenvalue of their 2-D covariance; 1 for a full circle), about the hard iron alone
    v = m - hard
    mean_up = u.mean(axis=0)
    mean_up /= np.linalg.norm(mean_up)
    flat = v - np.outer(v @ mean_up, mean_up)
    flat /= np.maximum(np.linalg.norm(flat, axis=1, keepdims=True), 1e-12)
    spread = (flat * w[:, None]).T @ flat / w.sum()
    ring = float(np.clip(2 * np.sort(np.linalg.eigvalsh(spread))[1], 0, 1))
    soft = np.eye(3)
    if soft_sigma > 0:
        hard, soft = _soft_iron_aided(m, u, w, field_ut, vertical_ut, hard, soft_sigma,
                                      noise_ut, vertical_noise_ut)
    norms = np.linalg.norm((m - hard) @ soft.T, axis=1)
    residual = float(np.sqrt(np.average((norms / field_ut - 1.0) ** 2, weights=w)) * 100)
    return MagCalibration(hard, soft, float(field_ut), residual, ring)


#: the symmetric 3×3 matrices' basis: the six entries a soft iron has
_SYM = np.zeros((6, 3, 3))
for _k, (_a, _b) in enumerate([(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]):
    _SYM[_k, _a, _b] = _SYM[_k, _b, _a] = 1.0


def _soft_iron_aided(m: Array, u: Array, w: Array, field_ut: float, vertical_ut: float,
                     hard: Array, sigma: float, noise_ut: float,
                     vertical_noise_ut: float) -> tuple[Array, Array]:
    """Hard iron h and soft iron S = I + Σ sₖ Eₖ (Eₖ the symmetric basis) for raw samples
    ``m`` (T, 3) with unit up directions ``u`` and weights ``w``: Gauss–Newton on
    |S(m − h)| = field and u·S(m − h) = vertical with a prior sₖ ~ N(0, σ²) (h free), started
    from the hard iron alone."""
    x = np.concatenate([hard, np.zeros(6)])
    prior = np.concatenate([np.zeros(3), np.full(6, 1.0 / sigma**2)])
    scale = np.sqrt(np.concatenate([w / noise_ut**2, w / vertical_noise_ut**2]))
    for _ in range(20):
        s = np.eye(3) + np.einsum("k,kij->ij", x[3:], _SYM)
        v = m - x[:3]
        y = v @ s.T
        ny = np.linalg.norm(y, axis=1)
        yh = y / ny[:, None]
        dy = np.einsum("kij,tj->tki", _SYM, v)  # ∂y/∂sₖ, (T, 6, 3)
        jac = np.vstack([np.hstack([-yh @ s, np.einsum("ti,tki->tk", yh, dy)]),
                         np.hstack([-u @ s, np.einsum("ti,tki->tk", u, dy)])]) * scale[:, None]
        r = np.concatenate([ny - field_ut, np.sum(u * y, axis=1) - vertical_ut]) * scale
        step = np.linalg.solve(jac.T @ jac + np.diag(prior), -(jac.T @ r + prior * x))
        x = x + step
        if float(np.linalg.norm(step)) < 1e-9 * max(1.0, float(np.linalg.norm(x))):
            break
    return x[:3], np.eye(3) + np.einsum("k,kij->ij", x[3:], _SYM)


# -- sensor to segment -------------------------------------------------------------------------


def heading_of(q: npt.ArrayLike) -> Array:
    """Heading (rad, counter-clockwise from east) of a frame's x axis projected on the ground."""
    x = rotate(q, np.array([1.0, 0.0, 0.0]))
    out: Array = np.arctan2(x[..., 1], x[..., 0])
    return out


def field_heading_error(q_sensors: npt.ArrayLike, field: npt.ArrayLike) -> Array:
    """How far (rad, counter-clockwise about up) each orientation's heading is from the one a
    field sample says: the field (…, 3), in sensor axes, turned into the earth frame by the
    orientations (…, 4) points its horizontal part this far from magnetic north. Turning the
    orientations by minus this about up (``yaw(−δ) ⊗ q``) makes them agree with the field."""
    v = rotate(q_sensors, field)
    out: Array = np.arctan2(-v[..., 0], v[..., 1])
    return out


def _yaw(psi: npt.ArrayLike) -> Array:
    return from_axis_angle(np.array([0.0, 0.0, 1.0]), np.asarray(psi, np.float64)[..., None])


def pose_orientations(n_segments: int, pose: Pose, right_arm: npt.ArrayLike = (),
                      left_arm: npt.ArrayLike = ()) -> Array:
    """Each segment's orientation in the body frame during a calibration pose, (n, 4).

    In the N-pose all are identity. In the T-pose the arm segments (indices given) are raised
    sideways: a rotation about the body's forward axis, −90° on the right and +90° on the left.
    """
    out = np.tile([1.0, 0.0, 0.0, 0.0], (n_segments, 1))
    if pose == "tpose":
        out[np.asarray(right_arm, int)] = from_axis_angle([1.0, 0.0, 0.0], -np.pi / 2)
        out[np.asarray(left_arm, int)] = from_axis_angle([1.0, 0.0, 0.0], np.pi / 2)
    elif pose != "npose":
        raise CalibrationError(f"unknown pose {pose!r}; use 'npose' or 'tpose'")
    return out


def facing_from_poses(q_npose: npt.ArrayLike, q_tpose: npt.ArrayLike,
                      right_arm: npt.ArrayLike, left_arm: npt.ArrayLike) -> float:
    """The body's heading (rad) from an N-pose and a T-pose, whatever the sensors' mounting.

    Raising the arms turns each arm segment about the body's forward axis (see
    :func:`pose_orientations`); the axis of that turn, seen by any sensor fixed to the arm,
    points forward on the left and backward on the right.
    """
    qn = np.asarray(q_npose, np.float64)
    qt = np.asarray(q_tpose, np.float64)
    axes = []
    for idx, sign in ((np.asarray(left_arm, int), 1.0), (np.asarray(right_arm, int), -1.0)):
        d = mul(qt[idx], conj(qn[idx]))  # earth-frame rotation from N to T
        d = np.where(d[:, :1] < 0, -d, d)
        s = np.linalg.norm(d[:, 1:], axis=1)
        if np.any(s < np.sin(np.radians(30) / 2)):
            raise CalibrationError("the arms barely moved between the N-pose and the T-pose")
        axes.append(sign * (d[:, 1:] / s[:, None]).sum(axis=0))
    fwd = np.sum(axes, axis=0)
    if np.hypot(fwd[0], fwd[1]) < 0.5 * len(np.atleast_1d(right_arm)):
        raise CalibrationError("the arms did not turn about a horizontal axis: was it a T-pose?")
    return float(np.arctan2(fwd[1], fwd[0]))


@dataclass(frozen=True)
class SensorToSegment:
    """Fixed rotations from each segment to the sensor strapped on it: ``q_seg = q_sensor ⊗ r``."""

    segment_in_sensor: Array  #: (N, 4) segment → sensor

    @classmethod
    def from_pose(cls, q_sensors: npt.ArrayLike, facing_rad: float, pose: Pose = "npose",
                  pose_segments: npt.ArrayLike | None = None) -> SensorToSegment:
        """From the sensors' orientations (N, 4) during a known static pose.

        ``pose_segments`` (N, 4) are the segments' orientations in the body frame during the
        pose (:func:`pose_orientations`; identity, the N-pose, if None); ``facing_rad`` is the
        body's heading (from :func:`facing_from_poses`, or the direction the subject was told
        to face).
        """
        q = normalize(np.asarray(q_sensors, np.float64))
        if q.ndim != 2 or q.shape[1] != 4 or not np.all(np.isfinite(q)):
            raise CalibrationError(f"sensor orientations must be finite (N, 4), got {q.shape}")
        body = pose_orientations(q.shape[0], "npose") if pose_segments is None else \
            np.asarray(pose_segments, np.float64)
        seg = mul(_yaw(facing_rad), body)  # segment → ENU during the pose
        return cls(normalize(mul(conj(q), seg)))

    def apply(self, q_sensors: npt.ArrayLike) -> Array:
        """Segment orientations (…, N, 4) from sensor orientations (…, N, 4)."""
        return normalize(mul(q_sensors, self.segment_in_sensor))

    def reheaded(self, which: npt.ArrayLike, q_pose: npt.ArrayLike,
                 heading_error_rad: npt.ArrayLike) -> SensorToSegment:
        """This calibration as it would have been had the sensors ``which`` (indices) been
        ``heading_error_rad`` less far round at the pose it was taken in (``q_pose``, (N, 4):
        the sensors' orientations then): for a sensor whose heading at the pose is known better
        later (a magnetometer calibrated since, :func:`field_heading_error`). Its tilt, and the
        other sensors, are kept."""
        idx = np.asarray(which, np.intp)
        q = normalize(np.asarray(q_pose, np.float64)[idx])
        turned = mul(_yaw(-np.asarray(heading_error_rad, np.float64)).reshape(q.shape), q)
        r = self.segment_in_sensor.copy()
        r[idx] = normalize(mul(conj(turned), mul(q, r[idx])))  # the same segment, from there
        return SensorToSegment(r)


def heading_reset(q_reference: npt.ArrayLike, facing_rad: float = np.pi / 2) -> Array:
    """The earth-frame yaw that turns ``q_reference`` (a segment, usually the pelvis) to face
    ``facing_rad`` (default north, which the Unity conversion maps to forward). Left-multiply
    every segment by the result: ``q ← reset ⊗ q``. Only the heading changes, never the tilt."""
    psi = heading_of(q_reference)
    return _yaw(facing_rad - psi)

