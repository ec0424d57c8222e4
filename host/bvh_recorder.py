"""The BVH recorder: the 23-segment skeleton as a BVH file that Blender and BVH libraries read.

HIERARCHY: the 23 segments (names as docs/fusion.md, or a joint-name preset: :data:`PRESETS`,
for the tools people retarget in; a preset without a joint for a segment folds that segment into
its child, whose offset and rotation then span both), offsets from the body model in
centimetres, the rest pose being the N-pose facing +Z with Y up (BVH's usual axes). The root has
six channels (``Xposition Yposition Zposition Zrotation Xrotation Yrotation``), every other joint
three (``Zrotation Xrotation Yrotation``); rotations compose in that order. The leaves (head,
hands, toes) end in an End Site.

MOTION is written as poses come, at ``fps`` frames per second of device time (24 by default, as
in the seed system; any rate), each line flushed. The frame count in the header is a fixed-width
field rewritten after every flush, so a file whose writer was killed still says exactly how many
complete frames it holds; :meth:`BvhRecorder.repair` fixes a file cut mid-line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..formats.bvh import (
    BODY_TO_BVH,
    ENU_TO_BVH,
    FRAMES_FIELD,
    bvh_rotation_zxy,
    repair_bvh,
    to_bvh_axes,
)
from ..fusion.quaternion import conj, mul
from ..fusion.skeleton import PARENTS, SEGMENTS, BodyModel
from .pipeline import Pose

__all__ = ["PRESETS", "BvhRecorder", "bvh_rotation_zxy", "to_bvh_axes"]

Array = npt.NDArray[np.float64]
def _sided(common: dict[str, str], right: dict[str, str], left: dict[str, str]) -> dict[str, str]:
    return {**common, **{f"Right{k}": v for k, v in right.items()},
            **{f"Left{k}": v for k, v in left.items()}}


_LIMBS = ("Shoulder", "UpperArm", "ForeArm", "Hand", "UpperLeg", "LowerLeg", "Foot", "Toe")
_AUTODESK = dict(zip(_LIMBS, ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot",
                              "ToeBase"), strict=True))
#: joint names per preset: segment → joint; a segment left out is folded into its child
PRESETS: dict[str, dict[str, str]] = {
    "xsens": {s: s for s in SEGMENTS},
    # the CMU database's BVH conversion (Hips, LowerBack, Spine, Spine1, …, LeftUpLeg)
    "cmu": _sided({"Pelvis": "Hips", "L5": "LowerBack", "L3": "Spine", "T8": "Spine1",
                   "Neck": "Neck", "Head": "Head"},
                  {k: f"Right{v}" for k, v in _AUTODESK.items()},
                  {k: f"Left{v}" for k, v in _AUTODESK.items()}),
    # Mixamo's rig, as its FBX and BVH exports name it
    "mixamo": _sided({"Pelvis": "mixamorig:Hips", "L3": "mixamorig:Spine",
                      "T12": "mixamorig:Spine1", "T8": "mixamorig:Spine2",
                      "Neck": "mixamorig:Neck", "Head": "mixamorig:Head"},
                     {k: f"mixamorig:Right{v}" for k, v in _AUTODESK.items()},
                     {k: f"mixamorig:Left{v}" for k, v in _AUTODESK.items()}),
    # Unreal Engine's mannequin
    "unreal": _sided({"Pelvis": "pelvis", "L3": "spine_01", "T12": "spine_02", "T8": "spine_03",
                      "Neck": "neck_01", "Head": "head"},
                     dict(zip(_LIMBS, ("clavicle_r", "upperarm_r", "lowerarm_r", "hand_r",
                                       "thigh_r", "calf_r", "foot_r", "ball_r"), strict=True)),
                     dict(zip(_LIMBS, ("clavicle_l", "upperarm_l", "lowerarm_l", "hand_l",
                                       "thigh_l", "calf_l", "foot_l", "ball_l"), strict=True))),
    # Autodesk HumanIK (MotionBuilder, Maya): four spine joints, so nothing is folded
    "humanik": _sided({"Pelvis": "Hips", "L5": "Spine", "L3": "Spine1", "T12": "Spine2",
                       "T8": "Spine3", "Neck": "Neck", "Head": "Head"},
                      {k: f"Right{v}" for k, v in _AUTODESK.items()},
                      {k: f"Left{v}" for k, v in _AUTODESK.items()}),
}
_LEAVES = {"Head": (0.0, 0.0, 0.12), "RightHand": (0.0, 0.0, -0.10),
           "LeftHand": (0.0, 0.0, -0.10), "RightToe": (0.06, 0.0, 0.0),
           "LeftToe": (0.06, 0.0, 0.0)}


class BvhRecorder:
    """``fps`` None (the default) records at the device's sample rate, known from its
    DEVICE_INFO (:meth:`on_configure`; the header is written then); a number records at that
    rate whatever the device's."""

    def __init__(self, path: Path, model: BodyModel | None = None,
                 fps: float | None = None, names: str = "xsens") -> None:
        if fps is not None and not 0 < fps <= 1000:
            raise ValueError(f"BVH frame rate {fps} is outside (0, 1000]")
        if names not in PRESETS:
            raise ValueError(f"unknown BVH joint names {names!r}; choose from "
                             f"{', '.join(PRESETS)}")
        preset = PRESETS[names]
        #: the segments that are joints, in order (parents first), and each one's joint parent
        self.joints = [i for i, s in enumerate(SEGMENTS) if s in preset]
        self.joint_names = [preset[SEGMENTS[i]] for i in self.joints]
        self._anc = np.array([self._ancestor(i, preset) for i in self.joints[1:]])
        self.path = path
        self.name = f"bvh {path}"
        self.model = model or BodyModel.from_height(1.75)
        self.fps = fps
        self.frames = 0
        self._next_us: float | None = None
        try:
            self._f = path.open("w+", encoding="ascii", newline="\n")
        except OSError as e:
            raise ValueError(f"{path}: cannot record there ({e})") from None
        self._count_at = -1  # where the frame count goes, once the header is written
        if fps is not None:
            self._header(fps)

    def _header(self, fps: float) -> None:
        self.fps = fps
        self._f.write(self._hierarchy())
        self._f.write("MOTION\nFrames: ")
        self._count_at = self._f.tell()
        self._f.write(" " * FRAMES_FIELD + f"\nFrame Time: {1.0 / fps:.8f}\n")
        self._f.flush()

    def on_configure(self, rate_hz: float) -> None:
        """The device's sample rate: the recording's rate, unless one was given."""
        if self.fps is None and self._count_at < 0:
            self._header(float(rate_hz))

    @staticmethod
    def _ancestor(i: int, preset: dict[str, str]) -> int:
        p = PARENTS[i]
        while SEGMENTS[p] not in preset:
            p = PARENTS[p]
        return p

    def _hierarchy(self) -> str:
        # a folded segment's offset is added to its child's (in the N-pose every segment frame
        # is the body's, so offsets along a chain add)
        seg_off = self.model.offsets_m.copy()
        kept = set(self.joints)
        for i in range(len(SEGMENTS) - 1, 0, -1):
            if i in kept:
                j = PARENTS[i]
                while j not in kept:
                    seg_off[i] += self.model.offsets_m[j]
                    j = PARENTS[j]
        off = seg_off * 100.0 @ BODY_TO_BVH.T  # cm, BVH axes
        parent_of = dict(zip(self.joints[1:], self._anc.tolist(), strict=True))
        children: dict[int, list[int]] = {i: [] for i in self.joints}
        for i in self.joints[1:]:
            children[parent_of[i]].append(i)
        name = dict(zip(self.joints, self.joint_names, strict=True))
        lines = ["HIERARCHY"]

        def joint(i: int, depth: int) -> None:
            pad = "\t" * depth
            head = "ROOT" if i == 0 else "JOINT"
            o = np.zeros(3) if i == 0 else off[i]
            lines.append(f"{pad}{head} {name[i]}")
            lines.append(f"{pad}{{")
            lines.append(f"{pad}\tOFFSET {o[0]:.4f} {o[1]:.4f} {o[2]:.4f}")
            if i == 0:
                lines.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition Zrotation "
                             "Xrotation Yrotation")
            else:
                lines.append(f"{pad}\tCHANNELS 3 Zrotation Xrotation Yrotation")
            for c in children[i]:
                joint(c, depth + 1)
            if not children[i]:
                end = np.array(_LEAVES.get(SEGMENTS[i], (0.0, 0.0, 0.05))) * \
                    self.model.height_m * 100.0 @ BODY_TO_BVH.T
                lines.append(f"{pad}\tEnd Site")
                lines.append(f"{pad}\t{{")
                lines.append(f"{pad}\t\tOFFSET {end[0]:.4f} {end[1]:.4f} {end[2]:.4f}")
                lines.append(f"{pad}\t}}")
            lines.append(f"{pad}}}")

        joint(0, 0)
        return "\n".join(lines) + "\n"

    def on_pose(self, pose: Pose, now_s: float, wall_us: int) -> bool:
        """Listener entry: calibrated poses only (an uncalibrated body is not a take)."""
        if pose.calibrated:
            self.offer(pose)
        return False

    def offer(self, pose: Pose) -> bool:
        """Record ``pose`` if a frame is due at its device time; True if a frame was written."""
        if self.fps is None:  # no rate known yet (no DEVICE_INFO seen): the common 100 Hz
            self._header(100.0)
        assert self.fps is not None
        if self._next_us is None:
            self._next_us = float(pose.device_time_us)
        if pose.device_time_us < self._next_us:
            return False
        self._next_us += 1e6 / self.fps
        if pose.device_time_us > self._next_us + 1e6:  # a gap (link loss): resume from here
            self._next_us = pose.device_time_us + 1e6 / self.fps
        self._f.write(self._frame_line(pose) + "\n")
        self.frames += 1
        self._f.flush()
        self._write_count()
        return True

    def _frame_line(self, pose: Pose) -> str:
        if len(self.joints) == len(SEGMENTS):
            local = pose.q_local
        else:  # each joint relative to its joint parent: a folded segment's rotation included
            g = pose.q_global
            local = np.concatenate([g[:1], mul(conj(g[self._anc]), g[self.joints[1:]])])
        angles = bvh_rotation_zxy(to_bvh_axes(local))
        pos = ENU_TO_BVH @ pose.root_m * 100.0
        values = [*pos.tolist(), *angles.reshape(-1).tolist()]
        return " ".join(f"{v:.4f}" for v in values)

    def _write_count(self) -> None:
        end = self._f.tell()
        self._f.seek(self._count_at)
        self._f.write(f"{self.frames:<{FRAMES_FIELD}d}")
        self._f.seek(end)
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            if self._count_at >= 0:
                self._write_count()
            self._f.close()

    repair = staticmethod(repair_bvh)
