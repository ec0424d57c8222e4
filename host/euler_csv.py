"""The Euler CSV as a daemon listener: every pose a row of :mod:`suitlink.formats.csv`."""

from __future__ import annotations

from pathlib import Path

from ..formats.csv import EulerCsvWriter
from ..fusion.skeleton import SEGMENTS
from .pipeline import Pose

__all__ = ["EulerCsv"]


class EulerCsv:
    def __init__(self, path: Path) -> None:
        self._writer = EulerCsvWriter(path, SEGMENTS)
        self.name = f"euler-csv {path}"

    @property
    def rows(self) -> int:
        return self._writer.rows

    def on_pose(self, pose: Pose, now_s: float, wall_us: int) -> bool:
        self.write(pose)
        return False

    def write(self, pose: Pose) -> None:
        self._writer.write(pose.device_time_us / 1e6, pose.seq, pose.calibrated, pose.q_global)

    def close(self) -> None:
        self._writer.close()
