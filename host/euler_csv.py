"""Euler angles per the seed paper's Table 2, as CSV for analysis: one row per pose.

Columns: ``time_s`` (device time of the sample), ``seq``, ``calibrated``, then for each of the 23
segments ``<Segment>_roll_deg``, ``<Segment>_pitch_deg``, ``<Segment>_yaw_deg`` of its global
orientation (segment → ENU), with roll = atan2(R32, R33), pitch = asin(−R31),
yaw = atan2(R21, R11) (see docs/fusion.md). Rows are flushed every second of data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..fusion.euler import quat_to_euler
from ..fusion.skeleton import SEGMENTS
from .pipeline import Pose

__all__ = ["EulerCsv"]


class EulerCsv:
    def __init__(self, path: Path) -> None:
        try:
            self._f = path.open("w", encoding="ascii", newline="\n")
        except OSError as e:
            raise ValueError(f"{path}: cannot write the Euler CSV there ({e})") from None
        cols = ["time_s", "seq", "calibrated"] + [f"{s}_{a}_deg" for s in SEGMENTS
                                                  for a in ("roll", "pitch", "yaw")]
        self._f.write(",".join(cols) + "\n")
        self.rows = 0
        self.name = f"euler-csv {path}"

    def on_pose(self, pose: Pose, now_s: float, wall_us: int) -> bool:
        self.write(pose)
        return False

    def write(self, pose: Pose) -> None:
        e = np.degrees(quat_to_euler(pose.q_global)).reshape(-1)
        self._f.write(f"{pose.device_time_us / 1e6:.6f},{pose.seq},{int(pose.calibrated)},"
                      + ",".join(f"{v:.3f}" for v in e) + "\n")
        self.rows += 1
        if self.rows % 100 == 0:
            self._f.flush()

    def close(self) -> None:
        self._f.close()
