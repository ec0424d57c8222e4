"""The pose take file as a daemon listener (``--poses FILE.npz``): every pose, in the truth's
convention (:mod:`suitlink.formats.take`)."""

from __future__ import annotations

from pathlib import Path

from ..formats.take import TakeWriter
from ..fusion.quaternion import conj, mul, rotate
from .pipeline import Pose

__all__ = ["PoseTake"]


class PoseTake:
    def __init__(self, path: Path, height_m: float) -> None:
        self._writer = TakeWriter(path, height_m)
        self.path = path
        self.name = f"poses {path}"

    @property
    def poses(self) -> int:
        return self._writer.poses

    def on_pose(self, pose: Pose, now_s: float, wall_us: int) -> bool:
        back = conj(pose.world)  # the output frame's heading reset undone
        self._writer.write(pose.seq, pose.device_time_us, pose.calibrated,
                           mul(back, pose.q_global), rotate(back, pose.root_m), pose.q_local,
                           pose.world, pose.present, pose.status)
        return False

    def close(self) -> None:
        self._writer.close()
