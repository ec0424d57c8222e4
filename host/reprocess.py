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
4. A second pass: the skeleton so rebuilt says where each sensor was at every sample, hence
   its linear acceleration (:func:`~suitlink.fusion.translation.sensor_accelerations`: the
   sensor half way down its bone, the root by the feet); the capture is replayed again with
   that taken off every accelerometer sample and a filter that, its accelerometer now nearly
   gravity alone, averages it over 1 s and no longer de-weights it in a swing
   (:data:`~.pipeline.OFFLINE_EKF_PARAMS`), then smoothed and rebuilt as above. A causal
   filter cannot do this: the linear acceleration it would need comes from the very poses it
   is making, and a swing's is known only once it is over.
5. The calibrated poses are written as BVH (``.bvh``, at the device's sample rate) or as a
   pose take file (``.npz``, :mod:`suitlink.formats.take`).

Raw mode only (a capture of ORIENTATION_FRAMEs has no samples to smooth).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..fusion.calibration import SensorToSegment
from ..fusion.ekf import EkfParams
from ..fusion.quaternion import conj, mul, rotate
from ..fusion.skeleton import BodyModel, local_rotations, segments_from_sensors
from ..fusion.smoother import EkfRecord, rts_smooth
from ..fusion.translation import root_trajectory, sensor_accelerations
from .bvh_recorder import BvhRecorder
from .daemon import Daemon
from .pipeline import (
    OFFLINE_EKF_PARAMS,
    SUIT_EKF_PARAMS,
    Pose,
    body_in_pose,
    reheaded_stretches,
)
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


@dataclass
class _Pass:
    """One replay of the capture with its filter recorded, smoothed and rebuilt."""

    frames: list[tuple[int, int, npt.NDArray[np.bool_], npt.NDArray[np.uint8], Array]]
    calibrations: int
    yaws: Array  #: (T, 4) the output frame's yaw at each frame
    q23: Array  #: (T, 23, 4) the segments, by the output frame
    root: Array  #: (T, 3)
    q_sensors: Array  #: (T, 17, 4) smoothed
    calibrated: npt.NDArray[np.bool_]  #: (T,) frames a body calibration serves
    rate_hz: int | None


def _smoothed_pass(capture: Path, model: BodyModel, params: EkfParams,
                   linear_acc: Array | None = None) -> _Pass:
    holder: list[Daemon] = []

    def prepare(daemon: Daemon) -> None:
        pipe = daemon.pipeline
        pipe.set_filter_params(params)
        pipe.ekf.record = EkfRecord()
        pipe.frame_tap = []
        pipe.linear_acc = linear_acc
        if linear_acc is not None:  # the whole skeleton's acceleration, the pelvis's included
            pipe.pelvis_aiding = False
        holder.append(daemon)

    report = replay(capture, height_m=model.height_m, prepare=prepare)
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
    rate = report.rate_hz
    # the take in stretches, each served by one calibration: rotations for a whole stretch at
    # once, the root by the feet carried on from stretch to stretch unless a calibration put it
    # back at the origin
    yaws = np.array([np.reshape(w, 4) for *_, w in frames])
    starts = [k for k, _, _, _ in cal_log] + [len(frames)]
    t = len(frames)
    q23 = np.tile([1.0, 0.0, 0.0, 0.0], (t, 23, 1))
    root = np.zeros((t, 3))
    calibrated = np.zeros(t, bool)
    xy = np.zeros(2)
    for (k0, pose, facing, refresh), k1 in zip(cal_log, starts[1:], strict=True):
        s2s = SensorToSegment.from_pose(q_s[k0], facing, "tpose" if pose == "tpose"
                                        else "npose", body_in_pose(pose))
        # the mounts turned where the live pipeline turned them (a magnetometer calibrated
        # after this pose), from the smoothed orientations at the pose
        sensors = np.concatenate([
            stretch.apply(q_s[a:b]) for a, b, stretch in
            reheaded_stretches(s2s, q_s[k0], k0, k1, pipe.heading_log)])
        q23[k0:k1] = segments_from_sensors(mul(yaws[k0:k1, None, :], sensors))
        root[k0:k1] = root_trajectory(q23[k0:k1], model,
                                      start_xy=xy if refresh else (0.0, 0.0))
        calibrated[k0:k1] = True
        xy = root[k1 - 1, :2]
    return _Pass(frames, len(cal_log), yaws, q23, root, q_s, calibrated, rate)


def reprocess(capture: Path, out: Path, height_m: float = 1.75,
              bvh_names: str = "xsens", skeleton_pass: bool = True) -> ReprocessReport:
    """Reprocess ``capture`` into ``out`` (.bvh or .npz); ``skeleton_pass=False`` stops after
    the first pass. Raises :class:`ReprocessError`, or
    :class:`~suitlink.formats.capture.CaptureError` for a file that is no capture."""
    if out.suffix not in (".bvh", ".npz"):
        raise ReprocessError(f"{out}: write .bvh or .npz (a pose take file)")
    model = BodyModel.from_height(height_m)
    first = _smoothed_pass(capture, model, SUIT_EKF_PARAMS)
    take = first if not skeleton_pass else _skeleton_pass(capture, model, first)
    rate = take.rate_hz
    local = local_rotations(take.q23)
    sink = BvhRecorder(out, model, float(rate or 100), bvh_names) if out.suffix == ".bvh" \
        else PoseTake(out, height_m)
    poses = 0
    try:
        for k, (seq, t_us, present, status, world) in enumerate(take.frames):
            if not take.calibrated[k]:
                continue
            sink.on_pose(Pose(seq, t_us, None, 0.0, take.q23[k], local[k], take.root[k],
                              True, False, present, status, world), 0.0, 0)
            poses += 1
    finally:
        sink.close()
    return ReprocessReport(len(take.frames), poses, take.calibrations, rate)


def _skeleton_pass(capture: Path, model: BodyModel, first: _Pass) -> _Pass:
    """The capture again, each accelerometer sample less the linear acceleration the first
    pass's skeleton gives that sensor, through a filter that then trusts it more."""
    # what the first pass's skeleton says each sensor's linear acceleration was (in the output
    # frame, whose yaw the sensors' orientations do not carry: turned back first)
    q_earth = mul(conj(first.yaws)[:, None, :], first.q23)
    root_earth = rotate(conj(first.yaws), first.root)
    lin = sensor_accelerations(q_earth, root_earth, first.q_sensors, model,
                               float(first.rate_hz or 100))
    lin[~first.calibrated] = 0.0  # no skeleton before the first calibration
    return _smoothed_pass(capture, model, OFFLINE_EKF_PARAMS, lin)
