"""Euler angles per the seed paper's Table 2 as CSV: the file format, one row per pose.

Columns: ``time_s`` (device time of the sample), ``seq``, ``calibrated``, then for each segment
``<Segment>_roll_deg``, ``<Segment>_pitch_deg``, ``<Segment>_yaw_deg`` of its global orientation
(segment → ENU), with roll = atan2(R32, R33), pitch = asin(−R31), yaw = atan2(R21, R11) (see
docs/fusion.md). :class:`EulerCsvWriter` writes it; rows are flushed every 100.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..fusion.euler import quat_to_euler

__all__ = ["EulerCsvWriter", "euler_csv_header"]


def euler_csv_header(segments: Sequence[str]) -> list[str]:
    return ["time_s", "seq", "calibrated"] + [f"{s}_{a}_deg" for s in segments
                                              for a in ("roll", "pitch", "yaw")]


class EulerCsvWriter:
    def __init__(self, path: Path, segments: Sequence[str]) -> None:
        try:
            self._f = path.open("w", encoding="ascii", newline="\n")
        except OSError as e:
            raise ValueError(f"{path}: cannot write the Euler CSV there ({e})") from None
        self.path = path
        self.n = len(segments)
        self._f.write(",".join(euler_csv_header(segments)) + "\n")
        self.rows = 0

    def write(self, time_s: float, seq: int, calibrated: bool,
              q_global: npt.NDArray[np.float64]) -> None:
        """One row from the segments' (n, 4) global rotations, w first."""
        e = np.degrees(quat_to_euler(q_global)).reshape(-1)
        self._f.write(f"{time_s:.6f},{seq},{int(calibrated)},"
                      + ",".join(f"{v:.3f}" for v in e) + "\n")
        self.rows += 1
        if self.rows % 100 == 0:
            self._f.flush()

    def close(self) -> None:
        self._f.close()
