"""BVH playback: a BVH file, through a joint-name map, onto the 23 segments.

:func:`parse_bvh` reads HIERARCHY and MOTION and reports any malformed or truncated part with
its line number. :class:`JointMap` says which BVH joint drives which segment, the length unit and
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

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..fusion.quaternion import from_axis_angle, from_matrix, mul, normalize, rotate, rotate_inverse
from ..fusion.skeleton import DERIVED, PARENTS, SEGMENTS, slerp
from .motion import MotionClip

__all__ = ["Bvh", "BvhError", "BvhJoint", "JointMap", "bvh_motion", "parse_bvh"]

Array = npt.NDArray[np.float64]
_AXES = {"x": np.array([1.0, 0, 0]), "y": np.array([0, 1.0, 0]), "z": np.array([0, 0, 1.0])}
_ROT_CHANNELS = {"Xrotation": "x", "Yrotation": "y", "Zrotation": "z"}
_POS_CHANNELS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


class BvhError(ValueError):
    """A BVH file or joint map that cannot be played; names the file, the line and the problem."""


@dataclass
class BvhJoint:
    name: str
    parent: int
    offset: Array
    channels: list[str]
    first_channel: int
    children: list[int] = field(default_factory=list)
    end_site: Array | None = None


@dataclass
class Bvh:
    joints: list[BvhJoint]
    frame_time_s: float
    data: Array  #: (frames, channels)
    source: str = "<bvh>"

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.frame_time_s

    def index(self, name: str) -> int:
        for i, j in enumerate(self.joints):
            if j.name == name:
                return i
        raise BvhError(f"{self.source}: no joint named {name!r}")

    def local_rotations(self) -> Array:
        """(frames, joints, 4) rotations of each joint relative to its parent (BVH axes)."""
        f = self.data.shape[0]
        out = np.tile([1.0, 0.0, 0.0, 0.0], (f, len(self.joints), 1))
        for i, j in enumerate(self.joints):
            for c, name in enumerate(j.channels):
                if name in _ROT_CHANNELS:
                    angle = np.radians(self.data[:, j.first_channel + c])
                    out[:, i] = mul(out[:, i], from_axis_angle(_AXES[_ROT_CHANNELS[name]], angle))
        return out

    def global_rotations(self) -> Array:
        local = self.local_rotations()
        out = np.empty_like(local)
        for i, j in enumerate(self.joints):  # parents come first in a BVH file
            out[:, i] = local[:, i] if j.parent < 0 else mul(out[:, j.parent], local[:, i])
        return out

    def root_position(self) -> Array:
        """(frames, 3) root position in BVH units and axes (zeros without position channels)."""
        root = self.joints[0]
        pos = np.tile(root.offset, (self.data.shape[0], 1))
        for c, name in enumerate(root.channels):
            if name in _POS_CHANNELS:
                pos[:, _POS_CHANNELS[name]] = self.data[:, root.first_channel + c]
        return pos

    def bone_direction(self, i: int) -> Array | None:
        """Rest direction from joint ``i`` to its first descendant at a non-zero offset."""
        stack = [i]
        while stack:
            j = self.joints[stack.pop(0)]
            for c in j.children:
                off = self.joints[c].offset
                if np.linalg.norm(off) > 1e-9:
                    return np.asarray(off / np.linalg.norm(off), np.float64)
            if j.end_site is not None and np.linalg.norm(j.end_site) > 1e-9:
                return np.asarray(j.end_site / np.linalg.norm(j.end_site), np.float64)
            stack.extend(j.children)
        return None


def _floats(tokens: list[str], n: int, source: str, line: int, what: str) -> Array:
    if len(tokens) != n:
        raise BvhError(f"{source}:{line}: {what} needs {n} numbers, got {len(tokens)}")
    try:
        return np.array([float(t) for t in tokens])
    except ValueError:
        raise BvhError(f"{source}:{line}: {what} has a value that is not a number") from None


def parse_bvh(text: str, source: str = "<bvh>") -> Bvh:
    """Parse a whole BVH file; raises :class:`BvhError` with the line number of any problem."""
    lines = text.splitlines()
    joints: list[BvhJoint] = []
    stack: list[int] = []
    n_channels = 0
    i = 0
    pending: BvhJoint | None = None
    in_end = False
    end_offset: Array | None = None

    def next_line() -> tuple[int, list[str]]:
        nonlocal i
        while i < len(lines):
            i += 1
            toks = lines[i - 1].split()
            if toks:
                return i, toks
        raise BvhError(f"{source}:{len(lines)}: file ends inside the HIERARCHY")

    ln, toks = next_line()
    if toks[0] != "HIERARCHY":
        raise BvhError(f"{source}:{ln}: expected HIERARCHY, found {toks[0]!r}")
    while True:
        ln, toks = next_line()
        key = toks[0]
        if key in ("ROOT", "JOINT"):
            if (key == "ROOT") != (not joints):
                raise BvhError(f"{source}:{ln}: {key} where a "
                               f"{'ROOT' if not joints else 'JOINT'} was expected")
            if len(toks) < 2:
                raise BvhError(f"{source}:{ln}: {key} without a name")
            parent = stack[-1] if stack else -1
            pending = BvhJoint(" ".join(toks[1:]), parent, np.zeros(3), [], n_channels)
        elif key == "End":
            if not stack:
                raise BvhError(f"{source}:{ln}: End Site outside a joint")
            in_end = True
        elif key == "{":
            if pending is not None:
                joints.append(pending)
                if pending.parent >= 0:
                    joints[pending.parent].children.append(len(joints) - 1)
                stack.append(len(joints) - 1)
                pending = None
            elif in_end:
                stack.append(-2)  # inside an End Site
            else:
                raise BvhError(f"{source}:{ln}: '{{' without a ROOT, JOINT or End Site")
        elif key == "}":
            if not stack:
                raise BvhError(f"{source}:{ln}: unmatched '}}'")
            top = stack.pop()
            if top == -2:
                in_end = False
                if end_offset is not None:
                    joints[stack[-1]].end_site = end_offset
                    end_offset = None
            if not stack:
                break
        elif key == "OFFSET":
            off = _floats(toks[1:], 3, source, ln, "OFFSET")
            if stack and stack[-1] == -2:
                end_offset = off
            elif stack:
                joints[stack[-1]].offset = off
            else:
                raise BvhError(f"{source}:{ln}: OFFSET outside a joint")
        elif key == "CHANNELS":
            if not stack or stack[-1] < 0:
                raise BvhError(f"{source}:{ln}: CHANNELS outside a joint")
            try:
                count = int(toks[1])
            except (IndexError, ValueError):
                raise BvhError(f"{source}:{ln}: CHANNELS needs a count") from None
            names = toks[2:]
            if len(names) != count:
                raise BvhError(f"{source}:{ln}: CHANNELS says {count} but lists {len(names)}")
            bad = [c for c in names if c not in _ROT_CHANNELS and c not in _POS_CHANNELS]
            if bad:
                raise BvhError(f"{source}:{ln}: unknown channel {bad[0]!r}")
            j = joints[stack[-1]]
            j.channels, j.first_channel = names, n_channels
            n_channels += count
        elif key == "MOTION":
            raise BvhError(f"{source}:{ln}: MOTION before the HIERARCHY is closed")
        else:
            raise BvhError(f"{source}:{ln}: unexpected {key!r} in the HIERARCHY")
    ln, toks = next_line()
    if toks[0] != "MOTION":
        raise BvhError(f"{source}:{ln}: expected MOTION, found {toks[0]!r}")
    ln, toks = next_line()
    if toks[0] != "Frames:" or len(toks) != 2 or not toks[1].isdigit():
        raise BvhError(f"{source}:{ln}: expected 'Frames: N'")
    frames = int(toks[1])
    ln, toks = next_line()
    if toks[:2] != ["Frame", "Time:"] or len(toks) != 3:
        raise BvhError(f"{source}:{ln}: expected 'Frame Time: SECONDS'")
    try:
        frame_time = float(toks[2])
    except ValueError:
        raise BvhError(f"{source}:{ln}: frame time {toks[2]!r} is not a number") from None
    if not 0 < frame_time < 10:
        raise BvhError(f"{source}:{ln}: frame time {frame_time} s is not plausible")
    data = np.empty((frames, n_channels))
    row = 0
    while row < frames:
        if i >= len(lines):
            raise BvhError(f"{source}:{len(lines)}: truncated: {frames} frames declared, "
                           f"{row} found")
        i += 1
        toks = lines[i - 1].split()
        if not toks:
            continue
        data[row] = _floats(toks, n_channels, source, i, f"frame {row + 1}")
        row += 1
    if not joints:
        raise BvhError(f"{source}: no joints")
    return Bvh(joints, frame_time, data, source)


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
    clip = MotionClip(bvh.rate_hz, q, root_enu, bvh.source)
    return clip if rate_hz is None else clip.resample(rate_hz)
