"""Motion that looks like a person: procedural moves, scripted sequences, and the clip they make.

A :class:`MotionClip` holds, at a fixed rate, every segment's orientation (23 × w-first
quaternion, segment → ENU, the segment frames of :mod:`suitlink.fusion.skeleton`) and the pelvis
position (ENU metres). Procedural moves are built from joint angles on the N-pose, start and end
in the N-pose (their amplitudes ramp in and out), keep the lower foot on the ground, and carry
the heading and position on from one move to the next, so a script such as
``"npose:3,walk:20,turn:4"`` is one continuous motion. A procedural clip that runs out loops,
continuing from where it ended (a walk keeps walking forward, not back to its start). A
recorded clip (``loops=False``: a BVH take, whose last frame is not its first) ends instead: its
last frame is held still, so the sensors never see a jump they could not have measured.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..fusion.quaternion import angle_between, from_axis_angle, mul, normalize, rotate
from ..fusion.skeleton import SEGMENTS, BodyModel, global_rotations, slerp
from ..fusion.translation import root_trajectory

__all__ = ["MOVES", "MotionClip", "MotionError", "build_script", "move"]

Array = npt.NDArray[np.float64]
_S = {name: i for i, name in enumerate(SEGMENTS)}
X, Y, Z = np.eye(3)


class MotionError(ValueError):
    """A motion or script that cannot be built; the message names the problem."""


@dataclass(frozen=True)
class MotionClip:
    rate_hz: float
    q: Array  #: (T, 23, 4) segment → ENU
    root_m: Array  #: (T, 3) pelvis origin, ENU metres
    name: str = "motion"
    loops: bool = True  #: False: after the last frame the subject stands still in it

    @property
    def frames(self) -> int:
        return int(self.q.shape[0])

    @property
    def duration_s(self) -> float:
        return self.frames / self.rate_hz

    def resample(self, rate_hz: float) -> MotionClip:
        """The same motion at another rate (slerp for orientations, linear for positions)."""
        if not rate_hz > 0:
            raise MotionError(f"rate must be positive, got {rate_hz}")
        t_new = np.arange(int(np.floor(self.duration_s * rate_hz))) / rate_hz
        f = np.clip(t_new * self.rate_hz, 0, self.frames - 1)
        i0 = np.floor(f).astype(int)
        i1 = np.minimum(i0 + 1, self.frames - 1)
        w = f - i0
        q = np.empty((t_new.size, len(SEGMENTS), 4))
        for k in range(t_new.size):  # per output frame, vectorised over segments
            q[k] = slerp(self.q[i0[k]], self.q[i1[k]], float(w[k]))
        root = self.root_m[i0] * (1 - w)[:, None] + self.root_m[i1] * w[:, None]
        return MotionClip(rate_hz, q, root, self.name, self.loops)

    def with_hold(self, seconds: float) -> MotionClip:
        """The clip after its first frame held still for ``seconds`` (a subject standing
        before the take starts: the filters settle, a calibration can be taken)."""
        n = round(seconds * self.rate_hz)
        q = np.concatenate([np.repeat(self.q[:1], n, axis=0), self.q])
        root = np.concatenate([np.repeat(self.root_m[:1], n, axis=0), self.root_m])
        return MotionClip(self.rate_hz, q, root, self.name, self.loops)

    def loop_offset(self) -> tuple[Array, Array]:
        """(yaw quaternion, displacement) from the first frame to the last: what each loop adds."""
        heading0 = _heading(self.q[0, 0])
        heading1 = _heading(self.q[-1, 0])
        yaw = from_axis_angle(Z, heading1 - heading0)
        d = self.root_m[-1] - rotate(yaw, self.root_m[0])
        d[2] = 0.0
        return yaw, d

    def frame(self, k: int) -> tuple[Array, Array]:
        """Frame ``k`` of the endless motion: (23, 4) orientations and (3,) root."""
        if not self.loops:
            i = min(k, self.frames - 1)
            return self.q[i], self.root_m[i]
        loops, i = divmod(k, self.frames)
        if loops == 0:
            return self.q[i], self.root_m[i]
        yaw_n, shift = self._loop(loops)
        return mul(yaw_n, self.q[i]), rotate(yaw_n, self.root_m[i]) + shift

    def _loop(self, loops: int) -> tuple[Array, Array]:
        """Heading and displacement after ``loops`` whole loops (cached: one entry per loop)."""
        cache: dict[int, tuple[Array, Array]] = self.__dict__.setdefault("_loops", {})
        if loops not in cache:
            yaw, d = self.loop_offset()
            angle = 2 * np.arctan2(yaw[3], yaw[0])
            done = max((n for n in cache if n < loops), default=0)
            shift = cache[done][1] if done else np.zeros(3)
            for n in range(done + 1, loops + 1):
                shift = rotate(yaw, shift) + d
                cache[n] = (from_axis_angle(Z, angle * n), shift)
        return cache[loops]


def _heading(q: Array) -> float:
    x = rotate(q, X)
    return float(np.arctan2(x[1], x[0]))


# -- joint-angle building blocks --------------------------------------------------------------

def _rot(axis: Array, angle: Array) -> Array:
    return from_axis_angle(axis, np.asarray(angle, np.float64))


def _ramp(t: Array, duration: float, ramp_s: float = 0.5) -> Array:
    """0 → 1 → 0 with smoothstep ends: moves start and end in the N-pose."""
    r = min(ramp_s, duration / 2)
    a = np.clip(t / r, 0, 1)
    b = np.clip((duration - t) / r, 0, 1)
    return (a * a * (3 - 2 * a)) * (b * b * (3 - 2 * b))


class _Pose:
    """Local rotations (T, 23, 4), identity (the N-pose) until set."""

    def __init__(self, n: int) -> None:
        self.local = np.tile([1.0, 0.0, 0.0, 0.0], (n, len(SEGMENTS), 1))

    def turn(self, segment: str, axis: Array, angle: Array) -> None:
        i = _S[segment]
        self.local[:, i] = mul(self.local[:, i], _rot(axis, angle))


def _finish(pose: _Pose, t: Array, rate_hz: float, model: BodyModel, heading: Array,
            name: str) -> MotionClip:
    """Yaw the whole body and place it by its feet: the lower foot rests on the floor and a foot
    on the floor does not slide (fusion/translation.py), so the truth root is what the legs do."""
    pose.local[:, 0] = mul(_rot(Z, heading), pose.local[:, 0])
    q = normalize(global_rotations(pose.local))
    return MotionClip(rate_hz, q, root_trajectory(q, model), name)


MoveFn = Callable[[Array, float, _Pose], Array]  #: sets the joints, returns the turn


def _npose(t: Array, d: float, pose: _Pose) -> Array:
    return np.zeros_like(t)


def _tpose(t: Array, d: float, pose: _Pose) -> Array:
    up = np.pi / 2 * _ramp(t, d, min(1.0, d / 3))
    for side, sign in (("Right", -1.0), ("Left", 1.0)):
        pose.turn(f"{side}UpperArm", X, sign * up)
    return np.zeros_like(t)


def _idle(t: Array, d: float, pose: _Pose) -> Array:
    e = _ramp(t, d)
    pose.turn("Pelvis", Y, e * np.radians(2.0) * np.sin(2 * np.pi * 0.25 * t))
    pose.turn("Pelvis", X, e * np.radians(1.5) * np.sin(2 * np.pi * 0.17 * t + 1.0))
    pose.turn("T8", Z, e * np.radians(5.0) * np.sin(2 * np.pi * 0.1 * t))
    pose.turn("Head", Z, e * np.radians(25.0) * np.sin(2 * np.pi * 0.07 * t + 0.5))
    pose.turn("Head", Y, e * np.radians(8.0) * np.sin(2 * np.pi * 0.13 * t))
    for side, sign in (("Right", -1.0), ("Left", 1.0)):
        pose.turn(f"{side}UpperArm", X, sign * e * np.radians(6.0))
        pose.turn(f"{side}ForeArm", Y, -e * np.radians(15.0 + 5 * np.sin(2 * np.pi * 0.2 * t)))
    return np.zeros_like(t)


def _walk(t: Array, d: float, pose: _Pose) -> Array:
    """A gait cycle per leg at phase p: stance while the hip extends (p from π/2 to 3π/2, the
    heel strikes, the foot rolls flat, the toes push off), swing with the knee bent so the foot
    clears the floor. The foot's pitch is set in the world (toes up 15° at heel strike, down
    15° at push-off) and the ankle does what that takes."""
    e = _ramp(t, d, 1.0)
    f = 0.9  # strides per second (a step every 0.55 s)
    ph = 2 * np.pi * f * t
    for side, shift, arm in (("Right", 0.0, 1.0), ("Left", np.pi, -1.0)):
        p = ph + shift
        hip = np.radians(22.0) * np.sin(p) + np.radians(5.0)
        knee = np.radians(60.0) * np.maximum(np.cos(p + 0.5), 0.0) ** 1.5 + np.radians(5.0)
        pitch = np.radians(15.0) * np.sin(p - np.pi)  # the foot's, toes down positive
        pose.turn(f"{side}UpperLeg", Y, -e * hip)
        pose.turn(f"{side}LowerLeg", Y, e * knee)
        pose.turn(f"{side}Foot", Y, e * (pitch + hip - knee))
        pose.turn(f"{side}UpperArm", Y, e * arm * np.radians(18.0) * np.sin(p))
        pose.turn(f"{side}ForeArm", Y, -e * np.radians(20.0))
    pose.turn("Pelvis", Z, e * np.radians(5.0) * np.sin(ph))
    pose.turn("T8", Z, -e * np.radians(6.0) * np.sin(ph))
    pose.turn("Pelvis", X, e * np.radians(3.0) * np.sin(2 * ph))
    return np.zeros_like(t)


def _arm_raise(t: Array, d: float, pose: _Pose) -> Array:
    cycle = 0.5 - 0.5 * np.cos(2 * np.pi * t / 3.0)  # up and down every 3 s
    e = _ramp(t, d)
    for side in ("Right", "Left"):
        pose.turn(f"{side}UpperArm", Y, -e * cycle * np.radians(165.0))
        pose.turn(f"{side}ForeArm", Y, -e * cycle * np.radians(10.0))
    return np.zeros_like(t)


def _squat(t: Array, d: float, pose: _Pose) -> Array:
    c = (0.5 - 0.5 * np.cos(2 * np.pi * t / 3.0)) * _ramp(t, d)
    for side in ("Right", "Left"):
        pose.turn(f"{side}UpperLeg", Y, -c * np.radians(95.0))
        pose.turn(f"{side}LowerLeg", Y, c * np.radians(115.0))
        # the pelvis' 30° + hip −95° + knee 115° + ankle −50°: the feet stay flat on the floor
        pose.turn(f"{side}Foot", Y, -c * np.radians(50.0))
        pose.turn(f"{side}UpperArm", Y, -c * np.radians(80.0))
    pose.turn("Pelvis", Y, c * np.radians(30.0))
    return np.zeros_like(t)


def _turn(t: Array, d: float, pose: _Pose) -> Array:
    """Fast turns on the spot: a full turn in about 1.2 s, every 2 s."""
    cycle = np.floor(t / 2.0)
    local = np.clip((t - 2.0 * cycle) / 1.2, 0, 1)
    s = local * local * (3 - 2 * local)
    heading = 2 * np.pi * (cycle + s) * (t < np.floor(d / 2.0) * 2.0)
    heading = np.where(t >= np.floor(d / 2.0) * 2.0, 2 * np.pi * np.floor(d / 2.0), heading)
    e = _ramp(t, d)
    pose.turn("Head", Z, e * np.radians(10.0) * np.sin(2 * np.pi * t / 2.0))
    for side, sign in (("Right", -1.0), ("Left", 1.0)):
        pose.turn(f"{side}UpperArm", X, sign * e * np.radians(20.0))
    return np.asarray(heading, np.float64)


def _magcal(t: Array, d: float, pose: _Pose) -> Array:
    """The magnetometer calibration routine: turning on the spot twice while every limb is
    swept through as many directions as a body allows — bows and side bends, head turns, arm
    swings with the forearms twisting, the wrists flexing, one leg at a time raised with kicks
    and swung behind, the feet circling — so each sensor sees the field from all round."""
    e = _ramp(t, d, 1.0)
    w = 2 * np.pi * t
    s = np.clip(t / d, 0, 1)
    heading = 4 * np.pi * s * s * (3 - 2 * s)
    bow = np.sin(w / 5.0)
    pose.turn("Pelvis", Y, e * np.radians(np.where(bow > 0, 50.0, 15.0)) * bow)  # bow, lean back
    pose.turn("Pelvis", X, e * np.radians(30.0) * np.sin(w / 7.0))
    pose.turn("T8", Y, e * np.radians(35.0) * np.sin(w / 4.0 + 1.0))
    pose.turn("T8", Z, e * np.radians(40.0) * np.sin(w / 6.0))
    pose.turn("T8", X, e * np.radians(25.0) * np.sin(w / 5.5 + 2.0))
    pose.turn("Head", Z, e * np.radians(70.0) * np.sin(w / 3.0))
    pose.turn("Head", Y, e * np.radians(45.0) * np.sin(w / 2.3 + 0.5))
    pose.turn("Head", X, e * np.radians(30.0) * np.sin(w / 3.7))
    for side, sign, phase in (("Right", -1.0, 0.0), ("Left", 1.0, np.pi)):
        # arm swings from behind to overhead, lifted out to the side and back
        pose.turn(f"{side}UpperArm", X, sign * e * np.radians(45.0) * (1 - np.cos(w / 6.0)))
        pose.turn(f"{side}UpperArm", Y, -e * np.radians(150.0) * np.sin(w / 4.0 + phase))
        pose.turn(f"{side}ForeArm", Z, sign * e * np.radians(80.0) * np.sin(w / 2.0 + phase))
        pose.turn(f"{side}ForeArm", Y, -e * np.radians(55.0) * (1 - np.cos(w / 3.0)))
        pose.turn(f"{side}Hand", Y, e * np.radians(60.0) * np.sin(w / 1.7 + phase))
        pose.turn(f"{side}Hand", X, e * np.radians(30.0) * np.sin(w / 2.9))
        # one leg at a time: raised in front with kicks (the knee straightening and bending),
        # then swung behind with the heel to the buttock; the feet circling
        up = np.sin(w / 8.0 + phase)
        lift, back = np.clip(up, 0.0, None), np.clip(-up, 0.0, None)
        pose.turn(f"{side}UpperLeg", Z, sign * e * np.radians(35.0) * np.sin(w / 5.0 + phase))
        pose.turn(f"{side}UpperLeg", Y, e * np.radians(20.0 * back - 90.0 * lift))
        pose.turn(f"{side}UpperLeg", X, sign * e * lift * np.radians(25.0))
        kick = 0.5 + 0.5 * np.cos(w / 2.0)
        pose.turn(f"{side}LowerLeg", Y, e * np.radians(90.0 * lift * kick + 110.0 * back))
        pose.turn(f"{side}Foot", Y, e * (lift + back) * np.radians(45.0) * np.sin(w / 1.5))
        pose.turn(f"{side}Foot", X, e * (lift + back) * np.radians(30.0) * np.cos(w / 1.5))
    return np.asarray(heading, np.float64)


#: the accelerometer routine's positions: the up direction in the body's frame, on each of the
#: six sides and then each of the twelve edges (an order in which no turn is more than 90°),
#: back upright at the end
_ACC_UP = np.array([
    [0, 0, 1], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [0, 0, -1],
    [0, -1, -1], [1, 0, -1], [1, 1, 0], [1, 0, 1], [0, -1, 1], [-1, 0, 1],
    [-1, 1, 0], [0, 1, 1], [0, 1, -1], [-1, 0, -1], [-1, -1, 0], [1, -1, 0], [0, 0, 1],
], np.float64)
ACC_POSITIONS = len(_ACC_UP)
ACC_FLIP_S = 1.0  #: the accelerometer routine's time to turn the case from one position to the next
#: and the least it may hold each: the daemon takes a pose from 0.5 s of samples, 0.3 s after
#: the sensor came to rest and 0.2 s before it moves again (fusion/acccal.py)
ACC_MIN_HOLD_S = 1.2


def _acccal(t: Array, d: float, pose: _Pose) -> Array:
    """The accelerometer calibration routine, the sensors off the body: the case holding all
    of them, on a table, turned onto each of its six sides and then propped on each of its
    twelve edges, held still in each (the time left after a 1 s turn). The emulator plays it as
    the whole body turning as one rigid piece, so every sensor keeps its mounting: each
    segment's frame stands for its sensor's place in the case."""
    if d < ACC_POSITIONS * (ACC_FLIP_S + ACC_MIN_HOLD_S):
        raise MotionError(f"acccal needs at least {ACC_POSITIONS * (ACC_FLIP_S + ACC_MIN_HOLD_S):.0f}"
                          f" s ({ACC_POSITIONS} positions, each a {ACC_FLIP_S:.0f} s turn and "
                          f"{ACC_MIN_HOLD_S} s still), got {d}")
    slot = d / ACC_POSITIONS
    ups = _ACC_UP / np.linalg.norm(_ACC_UP, axis=1, keepdims=True)
    # each position the one before tipped the least way that brings its up (body axes) to the
    # world's up: the turn is the angle between the two; the last, upright, is the first
    q_pos = np.tile([1.0, 0.0, 0.0, 0.0], (ACC_POSITIONS, 1))
    for i in range(1, ACC_POSITIONS - 1):
        now = rotate(q_pos[i - 1], ups[i])  # where the next side points, in the world
        axis = np.cross(now, Z)
        sin = float(np.linalg.norm(axis))
        angle = float(np.arctan2(sin, now @ Z))
        tip = from_axis_angle(axis / sin if sin > 1e-9 else X, angle)
        q_pos[i] = normalize(mul(tip, q_pos[i - 1]))
    k = np.minimum((t // slot).astype(int), ACC_POSITIONS - 1)
    nxt = np.minimum(k + 1, ACC_POSITIONS - 1)
    u = np.clip((t - k * slot - (slot - ACC_FLIP_S)) / ACC_FLIP_S, 0.0, 1.0)
    pose.local[:, 0] = slerp(q_pos[k], q_pos[nxt], u * u * (3 - 2 * u))
    return np.zeros_like(t)


MOVES: dict[str, MoveFn] = {
    "npose": _npose, "tpose": _tpose, "idle": _idle, "walk": _walk, "arms": _arm_raise,
    "squat": _squat, "turn": _turn, "magcal": _magcal, "acccal": _acccal,
}


def move(name: str, duration_s: float, rate_hz: float, model: BodyModel | None = None,
         heading_rad: float = np.pi / 2) -> MotionClip:
    """One procedural move, facing ``heading_rad`` (counter-clockwise from east; default north)."""
    if name not in MOVES:
        raise MotionError(f"unknown motion {name!r}; choose from {', '.join(MOVES)}")
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise MotionError(f"duration of {name!r} must be positive, got {duration_s}")
    model = model or BodyModel.from_height(1.75)
    t = np.arange(max(2, round(duration_s * rate_hz))) / rate_hz
    pose = _Pose(t.size)
    turn = MOVES[name](t, duration_s, pose)
    clip = _finish(pose, t, rate_hz, model, heading_rad + turn, name)
    if name == "acccal":  # the case stays where it is: no feet to stand on
        clip = MotionClip(rate_hz, clip.q, np.repeat(clip.root_m[:1], clip.frames, axis=0), name)
    return clip


BLEND_S = 1.0  #: the blend from one clip's last pose into a recorded clip's first


def _placed(c: MotionClip, heading: float, origin: Array) -> MotionClip:
    """A recorded clip turned about up so its pelvis starts facing ``heading`` and moved so
    its root starts above ``origin`` (its own height kept)."""
    yaw = from_axis_angle(Z, heading - _heading(c.q[0, 0]))
    root = rotate(yaw, c.root_m - c.root_m[0]) + np.array([origin[0], origin[1], c.root_m[0, 2]])
    return MotionClip(c.rate_hz, normalize(mul(yaw, c.q)), root, c.name, c.loops)


def _blend(a: MotionClip, b: MotionClip, seconds: float) -> MotionClip:
    """From ``a``'s last frame to ``b``'s first, smoothly (smoothstep in time: no jump in rate)."""
    n = max(2, round(seconds * a.rate_hz))
    u = (np.arange(1, n + 1) / (n + 1))
    w = u * u * (3 - 2 * u)
    q = np.array([slerp(a.q[-1], b.q[0], float(x)) for x in w])
    root = a.root_m[-1] * (1 - w)[:, None] + b.root_m[0] * w[:, None]
    return MotionClip(a.rate_hz, q, root, "blend")


def build_script(script: str, rate_hz: float, model: BodyModel | None = None,
                 heading_rad: float = np.pi / 2,
                 recorded: Callable[[str, float], MotionClip] | None = None) -> MotionClip:
    """``"npose:3,walk:20"`` — moves with durations in seconds, one continuous clip.

    With ``recorded`` (a loader: path, rate → clip), an item ``bvh:FILE`` plays that take,
    turned and moved to carry on from where the script is, entered through a blend of
    ``BLEND_S`` from the pose before it (and left through another into the next move); a
    script with a recorded take ends, holding its last frame, instead of looping."""
    clips: list[MotionClip] = []
    heading = heading_rad
    origin = np.zeros(3)
    loops = True
    for n, item in enumerate(filter(None, (s.strip() for s in script.split(","))), start=1):
        name, _, secs = item.partition(":")
        if name.strip() == "bvh":
            if recorded is None:
                raise MotionError(f"script item {n} ({item!r}): a recorded take cannot be "
                                  "played here")
            c = _placed(recorded(secs, rate_hz), heading, origin)
            loops = False
        else:
            try:
                duration = float(secs) if secs else 5.0
            except ValueError:
                raise MotionError(f"script item {n} ({item!r}): {secs!r} is not a number of "
                                  "seconds") from None
            c = move(name.strip(), duration, rate_hz, model, heading)
            c = MotionClip(rate_hz, c.q, c.root_m + np.array([origin[0], origin[1], 0.0]),
                           c.name)
        if clips and np.degrees(angle_between(clips[-1].q[-1], c.q[0])).max() > 0.5:
            clips.append(_blend(clips[-1], c, BLEND_S))
        clips.append(c)
        heading = _heading(c.q[-1, 0])
        origin = c.root_m[-1]
    if not clips:
        raise MotionError("empty motion script")
    return MotionClip(rate_hz, np.concatenate([c.q for c in clips]),
                      np.concatenate([c.root_m for c in clips]), script, loops)
