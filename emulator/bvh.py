"""BVH playback: a BVH file, through a joint-name map, onto the 23 segments.

The file format itself (:func:`parse_bvh`, :class:`Bvh`) is in :mod:`suitlink.formats.bvh`.
:class:`JointMap` says which BVH joint drives which segment, the length unit and
the axes of the rest pose (the CMU map ships as ``maps/cmu.map``; others are small text files in
the same form). :func:`bvh_motion` turns the file into a :class:`~.motion.MotionClip`.

Rotations: each joint's channels compose in the order listed, ``R = R_c1(a1) R_c2(a2) R_c3(a3)``,
and a joint's global rotation is its parent's times its own. A segment's orientation is
``C · G_joint · B · P_rest``: ``P_rest`` turns the segment from its N-pose to its direction in the
BVH rest pose (found from the offsets, so a rest pose in T-pose or with splayed legs works), ``B``
turns the body frame into the BVH axes and ``C`` the BVH axes into ENU with the character
facing north.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..formats.bvh import Bvh, BvhError, BvhJoint, parse_bvh
from ..fusion.quaternion import from_axis_angle, from_matrix, mul, normalize, rotate, rotate_inverse
from ..fusion.skeleton import DERIVED, PARENTS, SEGMENTS, slerp
from .motion import MotionClip

__all__ = ["Bvh", "BvhError", "BvhJoint", "JointMap", "bvh_motion", "parse_bvh"]

Array = npt.NDArray[np.float64]
_AXES = {"x": np.array([1.0, 0, 0]), "y": np.array([0, 1.0, 0]), "z": np.array([0, 0, 1.0])}
_ROT_CHANNELS = {"Xrotation": "x", "Yrotation": "y", "Zrotation": "z"}
_POS_CHANNELS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


@dataclass(frozen=True)
class JointMap:
    segments: dict[str, str]  #: segment name → BVH joint name
    scale_m: float = 0.01
    up: str = "y"
    forward: str = "z"

    @classmethod
    def parse(cls, text: str, source: str = "<map>") -> JointMap:
        segs: dict[str, str] = {}
        opts: dict[str, str] = {}
        for n, raw in enumerate(text.splitlines(), start=1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            key, sep, value = (s.strip() for s in line.partition(":"))
            if not sep or not value:
                raise BvhError(f"{source}:{n}: expected 'Segment: joint', got {raw.strip()!r}")
            if key in ("scale_m", "up", "forward"):
                opts[key] = value
            elif key in SEGMENTS:
                segs[key] = value
            else:
                raise BvhError(f"{source}:{n}: {key!r} is not a segment or option "
                               f"(segments: {', '.join(SEGMENTS)})")
        if "Pelvis" not in segs:
            raise BvhError(f"{source}: the map must give the Pelvis joint")
        try:
            scale = float(opts.get("scale_m", "0.01"))
        except ValueError:
            raise BvhError(f"{source}: scale_m must be a number") from None
        up, fwd = opts.get("up", "y"), opts.get("forward", "z")
        if up not in _AXES or fwd not in _AXES or up == fwd:
            raise BvhError(f"{source}: up and forward must be two different axes of x, y, z")
        return cls(segs, scale, up, fwd)

    @classmethod
    def load(cls, path: Path) -> JointMap:
        try:
            return cls.parse(path.read_text(encoding="utf-8"), str(path))
        except OSError as e:
            raise BvhError(f"{path}: cannot read the joint map ({e})") from None

    @classmethod
    def cmu(cls) -> JointMap:
        text = resources.files(__package__).joinpath("maps", "cmu.map").read_text("utf-8")
        return cls.parse(text, "maps/cmu.map")

    def body_to_bvh(self) -> Array:
        """B: body axes (forward, left, up) → BVH axes, as a quaternion."""
        f, u = _AXES[self.forward], _AXES[self.up]
        left = np.cross(u, f)
        return from_matrix(np.column_stack([f, left, u]))

    def bvh_to_enu(self) -> Array:
        """C: BVH axes → ENU, the character facing north (forward → north, up → up)."""
        f, u = _AXES[self.forward], _AXES[self.up]
        left = np.cross(u, f)
        # rows: where each ENU axis lies in BVH axes (east = −left, north = forward, up = up)
        return from_matrix(np.stack([-left, f, u]))


def _n_pose_direction(seg: int) -> Array | None:
    """The segment's bone direction in the N-pose (its frame), None for the pelvis."""
    from ..fusion.skeleton import BodyModel

    name = SEGMENTS[seg]
    if name == "Pelvis":
        return None
    if name == "Head":
        return np.array([0.0, 0.0, 1.0])
    if name.endswith("Hand"):
        return np.array([0.0, 0.0, -1.0])
    if name.endswith("Toe"):
        return np.array([1.0, 0.0, 0.0])
    child = next(i for i, p in enumerate(PARENTS) if p == seg)
    off = BodyModel.from_height(1.75).offsets_m[child]
    return np.asarray(off / np.linalg.norm(off), np.float64)


def _between(a: Array, b: Array) -> Array:
    """The smallest rotation taking unit vector a onto b."""
    c = np.cross(a, b)
    d = float(np.dot(a, b))
    if d < -1 + 1e-9:  # opposite: any perpendicular axis
        axis = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        return from_axis_angle(axis, np.pi)
    return normalize(np.array([1.0 + d, *c]))


def bvh_motion(bvh: Bvh, jmap: JointMap, rate_hz: float | None = None) -> MotionClip:
    """The file as a clip of the 23 segments (ENU, facing north), resampled to ``rate_hz``."""
    idx = {}
    for seg_name, joint in jmap.segments.items():
        try:
            idx[SEGMENTS.index(seg_name)] = bvh.index(joint)
        except BvhError:
            raise BvhError(f"{bvh.source}: the joint map names {joint!r} for {seg_name}, which the "
                           "file does not have") from None
    g = bvh.global_rotations()
    b = jmap.body_to_bvh()
    c = jmap.bvh_to_enu()
    frames = g.shape[0]
    q = np.empty((frames, len(SEGMENTS), 4))
    have = np.zeros(len(SEGMENTS), bool)
    for seg, j in idx.items():
        rest = np.array([1.0, 0, 0, 0])
        d_n = _n_pose_direction(seg)
        d_bvh = bvh.bone_direction(j)
        if d_n is not None and d_bvh is not None:
            d_body = rotate_inverse(b, d_bvh)
            rest = _between(d_n, d_body)
        q[:, seg] = normalize(mul(mul(c, g[:, j]), mul(b, rest)))
        have[seg] = True
    for seg, a, bb, t in DERIVED:
        if not have[seg]:
            if not (have[a] and have[bb]):
                raise BvhError(f"{bvh.source}: cannot derive {SEGMENTS[seg]}: the map gives "
                               f"neither it nor {SEGMENTS[a]} and {SEGMENTS[bb]}")
            q[:, seg] = q[:, a] if a == bb else slerp(q[:, a], q[:, bb], t)
            have[seg] = True
    if not have.all():
        missing = [SEGMENTS[i] for i in np.flatnonzero(~have)]
        raise BvhError(f"{bvh.source}: the joint map gives no joint for {', '.join(missing)}")
    root = bvh.root_position() * jmap.scale_m
    root_enu = rotate(c, root)
    clip = MotionClip(bvh.rate_hz, q, root_enu, bvh.source, loops=False)
    return clip if rate_hz is None else clip.resample(rate_hz)
