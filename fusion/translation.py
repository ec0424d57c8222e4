"""Root translation from foot contacts: where the pelvis is, from the segment rotations alone.

An inertial suit measures no position. What it can do is what a walking body does: a foot on
the ground does not slide. Each foot has two contact points, the heel (under the ankle) and the
ball (under the toe joint), four in all, found by forward kinematics of the body model from the
pelvis. Each sample:

* **vertical**: the pelvis is placed so the lowest of the four points rests on the floor (z = 0),
  so a squat lowers the pelvis as the knees bend and the feet stay on the ground;
* **horizontal**: the lowest point is the anchor and stays where it is on the floor; the pelvis
  moves by the legs' motion relative to it (zero velocity on the stance foot). The anchor passes
  to another point only when that one is lower by more than ``switch_m`` (hysteresis, so two feet
  level on the ground do not trade the anchor every sample). The new anchor is pinned where it
  was a sample before, for a walking foot lands before the other lifts: the point that takes
  over has already been on the floor, and the pelvis never jumps.

Heel-to-ball roll and the hand-over from one foot to the other come out of the same rule. What it
cannot know: flight (running, jumping: the lower foot is taken to be on the floor), stairs and
slopes (the floor is one plane), and slipping feet. Horizontal drift per metre walked scales with
the error of the leg lengths, hence :class:`~.skeleton.BodyModel` from the subject's height.

Positions are ENU metres in the frame of the rotations given (a heading-reset frame for the
daemon's outputs); the start position is the caller's.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .quaternion import rotate, rotate_inverse
from .skeleton import PARENTS, SEGMENTS, SENSOR_SEGMENTS, BodyModel, forward_kinematics

__all__ = ["CONTACT_NAMES", "FootContact", "bone_midpoints", "contact_points",
           "point_accelerations", "root_trajectory", "sensor_accelerations", "smooth_gaussian"]

Array = npt.NDArray[np.float64]
_S = {name: i for i, name in enumerate(SEGMENTS)}
#: the four contact points, in the order :func:`contact_points` returns them
CONTACT_NAMES = ("RightHeel", "RightBall", "LeftHeel", "LeftBall")


def _chains(model: BodyModel) -> tuple[npt.NDArray[np.intp], Array]:
    key = model.offsets_m.tobytes()
    if key not in _CHAINS:
        _CHAINS[key] = _make_chains(model)
    return _CHAINS[key]


_CHAINS: dict[bytes, tuple[npt.NDArray[np.intp], Array]] = {}


def _make_chains(model: BodyModel) -> tuple[npt.NDArray[np.intp], Array]:
    """Per leg the rotations and offsets whose sum gives each point: (12,) segment indices whose
    global rotation turns (12, 3) offsets — hip, knee, ankle, heel, toe joint, ball per leg."""
    off = model.offsets_m
    ankle_h = off[0, 2] + off[_S["RightLowerLeg"], 2] + off[_S["RightFoot"], 2]
    segs, offs = [], []
    for side in ("Right", "Left"):
        ul, ll, ft, toe = (_S[f"{side}{n}"] for n in ("UpperLeg", "LowerLeg", "Foot", "Toe"))
        ball_drop = ankle_h + off[toe, 2]  # the toe joint's height above the sole in the N-pose
        segs += [0, ul, ll, ft, ft, toe]
        offs += [off[ul], off[ll], off[ft], [0.0, 0.0, -ankle_h], off[toe], [0.0, 0.0, -ball_drop]]
    return np.array(segs), np.array(offs, np.float64)


def contact_points(q_global: npt.ArrayLike, model: BodyModel) -> Array:
    """The heel and ball of each foot (…, 4, 3), ENU metres from the pelvis origin, in the order
    of :data:`CONTACT_NAMES`; any leading shape, one rotation call for all of them."""
    g = np.asarray(q_global, np.float64)
    segs, offs = _chains(model)
    r = rotate(g[..., segs, :], offs)  # (…, 12, 3)
    out = np.empty((*g.shape[:-2], 4, 3))
    for leg in range(2):
        k = 6 * leg
        ankle = r[..., k, :] + r[..., k + 1, :] + r[..., k + 2, :]
        out[..., 2 * leg, :] = ankle + r[..., k + 3, :]
        out[..., 2 * leg + 1, :] = ankle + r[..., k + 4, :] + r[..., k + 5, :]
    return out


class FootContact:
    """The stateful rule of the module docstring for a stream of poses: :meth:`step` per pose."""

    def __init__(self, model: BodyModel, switch_m: float = 0.005,
                 start_xy: npt.ArrayLike = (0.0, 0.0)) -> None:
        if not (np.isfinite(switch_m) and switch_m >= 0):
            raise ValueError(f"switch_m must be a non-negative number, got {switch_m}")
        self.model = model
        self.switch_m = float(switch_m)
        self.root_m = np.array([*np.asarray(start_xy, np.float64)[:2], model.offsets_m[0, 2]])
        self.anchor: int | None = None  #: index into CONTACT_NAMES of the point on the floor
        self._pts = np.zeros((4, 3))  #: the contact points of the sample before
        self._anchor_xy = np.zeros(2)
        self.switches = 0  #: anchor hand-overs so far

    def reanchor(self, start_xy: npt.ArrayLike | None = None) -> None:
        """Forget the anchor (the next step pins the lowest point where it is), optionally
        moving the pelvis to ``start_xy`` first: after a calibration or a heading reset."""
        if start_xy is not None:
            self.root_m[:2] = np.asarray(start_xy, np.float64)[:2]
        self.anchor = None

    def step(self, q_global: npt.ArrayLike) -> Array:
        """The pelvis position (3,) for this pose's (23, 4) global rotations."""
        return self.advance(contact_points(q_global, self.model))

    def advance(self, pts: Array) -> Array:
        """:meth:`step` from the pose's contact points (4, 3), already computed."""
        z = pts[:, 2]
        low = int(np.argmin(z))
        if self.anchor is None:
            self.anchor = low
            self._anchor_xy = self.root_m[:2] + pts[low, :2]
        elif low != self.anchor and z[self.anchor] - z[low] > self.switch_m:
            # the new lowest point was on the floor a sample ago too (a walking foot lands
            # before the other lifts): pinned where it was then, the old one lets go
            self.switches += 1
            self.anchor = low
            self._anchor_xy = self.root_m[:2] + self._pts[low, :2]
        self._pts = pts
        xy = self._anchor_xy - pts[self.anchor, :2]
        self.root_m = np.array([xy[0], xy[1], -z[low]])
        return self.root_m.copy()


def root_trajectory(q_global: npt.ArrayLike, model: BodyModel, switch_m: float = 0.005,
                    start_xy: npt.ArrayLike = (0.0, 0.0)) -> Array:
    """:class:`FootContact` over a whole take (T, 23, 4) → (T, 3): the contact points in one
    vectorised call, then the anchor rule, which is sequential, on them."""
    pts = contact_points(q_global, model)
    tracker = FootContact(model, switch_m, start_xy)
    return np.array([tracker.advance(p) for p in pts]).reshape(-1, 3)


def smooth_gaussian(x: npt.ArrayLike, sigma_samples: float) -> Array:
    """Zero-phase Gaussian smoothing along axis 0 (σ in samples), ends padded with their edge
    values; σ below half a sample leaves ``x`` as it is."""
    a = np.asarray(x, np.float64)
    if sigma_samples < 0.5 or a.shape[0] < 3:
        return a
    half = int(np.ceil(3 * sigma_samples))
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma_samples) ** 2)
    k /= k.sum()
    flat = a.reshape(a.shape[0], -1)
    padded = np.concatenate([np.repeat(flat[:1], half, 0), flat, np.repeat(flat[-1:], half, 0)])
    out = np.empty_like(flat)
    for j in range(flat.shape[1]):
        out[:, j] = np.convolve(padded[:, j], k, mode="valid")
    return out.reshape(a.shape)


def bone_midpoints(model: BodyModel) -> Array:
    """Where a suit's straps put each of the 17 sensors, in its segment's frame (17, 3): half way
    down the segment's bone (a segment with no child: 5 cm along its z)."""
    out = np.zeros((len(SENSOR_SEGMENTS), 3))
    for s, seg in enumerate(SENSOR_SEGMENTS):
        children = [i for i, p in enumerate(PARENTS) if p == seg]
        out[s] = 0.5 * (model.offsets_m[children[0]] if children else np.array([0, 0, 0.1]))
    return out


def point_accelerations(q_global: npt.ArrayLike, root_m: npt.ArrayLike, points: npt.ArrayLike,
                        model: BodyModel, rate_hz: float, smooth_s: float = 0.025) -> Array:
    """The linear acceleration (T, 17, 3), m/s² in the earth frame, of a point fixed on each
    sensed segment (``points``, (17, 3) in the segments' frames), from the segments' global
    rotations (T, 23, 4) and the root (T, 3) by forward kinematics: the positions smoothed (a
    zero-phase Gaussian of ``smooth_s``: human movement is below ~7 Hz, a recording's or an
    estimate's jitter is not) and differentiated twice, the first and last sample repeating
    their neighbours'. The emulator's accelerometers and the offline pass's estimate of them
    both come from here."""
    q = np.asarray(q_global, np.float64)
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a positive number, got {rate_hz}")
    segs = np.array(SENSOR_SEGMENTS)
    pos = forward_kinematics(q, model, np.asarray(root_m, np.float64))[:, segs] + \
        rotate(q[:, segs], np.asarray(points, np.float64))
    pos = smooth_gaussian(pos, smooth_s * rate_hz)
    acc = np.zeros_like(pos)
    if len(pos) >= 3:
        # divided by dt² rather than multiplied by rate²: the emulator's accelerometers come
        # from here and were computed so before, kept so to the last bit
        acc[1:-1] = (pos[2:] - 2 * pos[1:-1] + pos[:-2]) / (1.0 / rate_hz) ** 2
        acc[0], acc[-1] = acc[1], acc[-2]
    return acc


def sensor_accelerations(q_global: npt.ArrayLike, root_m: npt.ArrayLike,
                         q_sensors: npt.ArrayLike, model: BodyModel, rate_hz: float,
                         smooth_s: float = 0.025) -> Array:
    """What a take's skeleton says each sensor's linear acceleration was, (T, 17, 3) m/s² in
    the sensor's own axes (``q_sensors``, (T, 17, 4)): each sensor taken to sit at its
    segment's :func:`bone_midpoints`, its acceleration by :func:`point_accelerations`.
    Subtracted from the accelerometer, what is left is gravity and the sensor's own errors: an
    offline pass (host/reprocess.py) can then trust the accelerometer for the tilt much more
    than a causal filter, which cannot know the linear acceleration."""
    acc = point_accelerations(q_global, root_m, bone_midpoints(model), model, rate_hz, smooth_s)
    out: Array = rotate_inverse(np.asarray(q_sensors, np.float64), acc)
    return out
