"""BVH, read and written: the one home of the format for the emulator (playback) and the host
(recording, analysis).

:func:`parse_bvh` reads HIERARCHY and MOTION and reports any malformed or truncated part with
its line number; a header's frame count is checked against the lines that follow before anything
is allocated. Rotations: each joint's channels compose in the order listed,
``R = R_c1(a1) R_c2(a2) R_c3(a3)``, and a joint's global rotation is its parent's times its own.

The writing side: :func:`to_bvh_axes` and :func:`bvh_rotation_zxy` turn the suit's
parent-relative rotations into the channel values of the recorder's files, and
:func:`repair_bvh` makes a file whose writer was killed mid-line valid again. The recorder
itself (a daemon listener) is :class:`suitlink.host.bvh_recorder.BvhRecorder`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..fusion.quaternion import from_axis_angle, mul, to_matrix

__all__ = ["BODY_TO_BVH", "ENU_TO_BVH", "FRAMES_FIELD", "Bvh", "BvhError", "BvhJoint",
           "bvh_rotation_zxy", "parse_bvh", "repair_bvh", "to_bvh_axes"]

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
    # A header can claim any count: allocate only what the lines that follow could hold (a
    # shorter file is reported as truncated below, at the line where it ends).
    data = np.empty((min(frames, len(lines) - i), n_channels))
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


# body axes (x forward, y left, z up) → BVH axes (X left, Y up, Z forward): a cyclic permutation
BODY_TO_BVH = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
# ENU → BVH world with the N-pose facing north: X = west, Y = up, Z = north
ENU_TO_BVH = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
FRAMES_FIELD = 12  #: width of the recorder's frame count, rewritten in place


def to_bvh_axes(q_local: npt.ArrayLike) -> Array:
    """(…, 23, 4) parent-relative rotations (the root's global, ENU) → (…, 23, 3, 3) rotation
    matrices as the BVH file holds them: joints in BVH axes, the root from its rest frame to
    the BVH world (Y up, facing +Z)."""
    m = BODY_TO_BVH
    q = np.asarray(q_local, np.float64)
    rots: Array = m @ to_matrix(q) @ m.T
    rots[..., 0, :, :] = ENU_TO_BVH @ to_matrix(q[..., 0, :]) @ m.T
    return rots


def bvh_rotation_zxy(r: Array) -> Array:
    """(…, 3, 3) rotation matrices → (…, 3) angles in degrees (z, x, y) with R = Rz·Rx·Ry."""
    x = np.arcsin(np.clip(r[..., 2, 1], -1.0, 1.0))
    z = np.arctan2(-r[..., 0, 1], r[..., 1, 1])
    y = np.arctan2(-r[..., 2, 0], r[..., 2, 2])
    out: Array = np.degrees(np.stack([z, x, y], axis=-1))
    return out



def repair_bvh(path: Path) -> int:
    """Cut a partial last line and set the frame count to the complete lines; returns it."""
    data = path.read_bytes()
    head, sep, motion = data.partition(b"\nMOTION\n")
    if not sep:
        raise ValueError(f"{path}: no MOTION section")
    lines = motion.split(b"\n")
    if len(lines) < 2 or not lines[1].startswith(b"Frame Time:"):
        raise ValueError(f"{path}: no frame time")
    body = lines[2:]
    if not data.endswith(b"\n") and body:
        body = body[:-1]  # the writer died inside this line
    body = [ln for ln in body if ln.strip()]
    n_values = len(body[0].split()) if body else 0
    good = [ln for ln in body if len(ln.split()) == n_values]
    text = head + b"\nMOTION\nFrames: " + str(len(good)).encode().ljust(FRAMES_FIELD) + \
        b"\n" + lines[1] + b"\n" + b"".join(ln + b"\n" for ln in good)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(text)
    os.replace(tmp, path)
    return len(good)
