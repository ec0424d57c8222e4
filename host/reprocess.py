"""Offline reprocessing of a take (``suitlink reprocess CAPTURE OUT``): the raw capture through
the daemon as it ran live, then a smoother over the whole of it, as studio suites reprocess a
take after recording.

1. The capture is replayed through the daemon's own reader, pipeline and calibration logic
   (:func:`~.replay.replay`), with the filter recording every step (:class:`EkfRecord`) and the
   pipeline noting every fused frame and every body calibration.
2. :func:`~suitlink.fusion.smoother.rts_smooth` runs backwards over the filter's steps: each
   sensor's orientation from all the samples, before and after.
3. The body calibrations are taken again, at the same samples, in the same poses and facings,
   from the smoothed orientations (a calibration is only as good as the orientation it was
   taken from), their mounts turned where the live pipeline turned them (a magnetometer
   calibrated after the pose: :attr:`~.pipeline.Pipeline.heading_log`), and the take is
   rebuilt: segments, local rotations, the root by the feet.
4. The calibrated poses are written as BVH (``.bvh``, at the device's sample rate) or as a
   pose take file (``.npz``, :mod:`suitlink.formats.take`).

Raw mode only (a capture of ORIENTATION_FRAMEs has no samples to smooth).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..fusion.calibration import SensorToSegment
from ..fusion.quaternion import mul
from ..fusion.skeleton import BodyModel, local_rotations, segments_from_sensors
from ..fusion.smoother import EkfRecord, rts_smooth
from ..fusion.translation import root_trajectory
from .bvh_recorder import BvhRecorder
from .daemon import Daemon
from .pipeline import Pose, body_in_pose, reheaded_stretches
from .poses import PoseTake
from .replay import replay

__all__ = ["ReprocessError", "ReprocessReport", "reprocess"]

Array = npt.NDArray[np.float64]


class ReprocessError(ValueError):
    """A capture that cannot be reprocessed, or an output that cannot be written; says why."""


@dataclass(frozen=True)
class ReprocessReport:
    frames: int  #: RAW frames fused
    poses: int  #: calibrated poses written
    calibrations: int  #: body calibrations taken again on the smoothed orientations
    rate_hz: int | None


def reprocess(capture: Path, out: Path, height_m: float = 1.75,
              bvh_names: str = "xsens") -> ReprocessReport:
    """Reprocess ``capture`` into ``out`` (.bvh or .npz). Raises :class:`ReprocessError`, or
    :class:`~suitlink.formats.capture.CaptureError` for a file that is no capture."""
    if out.suffix not in (".bvh", ".npz"):
        raise ReprocessError(f"{out}: write .bvh or .npz (a pose take file)")
    holder: list[Daemon] = []

    def prepare(daemon: Daemon) -> None:
        daemon.pipeline.ekf.record = EkfRecord()
        daemon.pipeline.frame_tap = []
        holder.append(daemon)

    report = replay(capture, height_m=height_m, prepare=prepare)
    pipe = holder[0].pipeline
    frames, cal_log = pipe.frame_tap or [], pipe.calibration_log
    record = pipe.ekf.record
    if not frames:
        raise ReprocessError(f"{capture}: no raw frames to smooth (a capture of the router's "
                             "orientations, or of no stream)")
    if not cal_log:
        raise ReprocessError(f"{capture}: the body was never calibrated in it (no still "
                             "moment): nothing to rebuild")
    assert isinstance(record, EkfRecord) and len(record) == len(frames)
    q_s = rts_smooth(record)
    model = BodyModel.from_height(height_m)
    rate = report.rate_hz
    sink = BvhRecorder(out, model, float(rate or 100), bvh_names) if out.suffix == ".bvh" \
        else PoseTake(out, height_m)
    # the take in stretches, each served by one calibration: rotations for a whole stretch at
    # once, the root by the feet carried on from stretch to stretch unless a calibration put it
    # back at the origin
    seq, t_us, present, status, world = (list(col) for col in zip(*frames, strict=True))
    yaws = np.array([np.reshape(w, 4) for w in world])
    starts = [k for k, _, _, _ in cal_log] + [len(frames)]
    xy = np.zeros(2)
    poses = 0
    try:
        for (k0, pose, facing, refresh), k1 in zip(cal_log, starts[1:], strict=True):
            s2s = SensorToSegment.from_pose(q_s[k0], facing, "tpose" if pose == "tpose"
                                            else "npose", body_in_pose(pose))
            # the mounts turned where the live pipeline turned them (a magnetometer calibrated
            # after this pose), from the smoothed orientations at the pose
            sensors = np.concatenate([
                stretch.apply(q_s[a:b]) for a, b, stretch in
                reheaded_stretches(s2s, q_s[k0], k0, k1, pipe.heading_log)])
            q23 = segments_from_sensors(mul(yaws[k0:k1, None, :], sensors))
            local = local_rotations(q23)
            root = root_trajectory(q23, model, start_xy=xy if refresh else (0.0, 0.0))
            xy = root[-1, :2]
            for j, k in enumerate(range(k0, k1)):
                sink.on_pose(Pose(seq[k], t_us[k], None, 0.0, q23[j], local[j], root[j], True,
                                  False, present[k], status[k], world[k]), 0.0, 0)
            poses += k1 - k0
    finally:
        sink.close()
    return ReprocessReport(len(frames), poses, len(cal_log), rate)

