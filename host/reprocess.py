"""Offline reprocessing of a take (``suitlink reprocess CAPTURE OUT``): the raw capture through
the daemon as it ran live, then a smoother over the whole of it, as studio suites reprocess a
take after recording.

1. The capture is replayed through the daemon's own reader, pipeline and calibration logic
   (:func:`~.replay.replay`), with the filter recording every step (:class:`EkfRecord`) and the
   pipeline noting every fused frame, every body calibration and every raw sample; its filter
   trusts the accelerometer less than the live one (:data:`~.pipeline.SMOOTHED_EKF_PARAMS`),
   since the smoother has the gyroscope on both sides of every sample.
2. :func:`~suitlink.fusion.smoother.rts_smooth` runs backwards over the filter's steps: each
   sensor's orientation from all the samples, before and after.
3. Every magnetometer and gyroscope is calibrated again on the whole take
   (:func:`sensor_calibrations`), with the tilt the smoothed orientations give every sample;
   the capture is replayed and smoothed again with those calibrations from the first sample
   on (``recalibrate=False`` keeps the live run's instead).
4. The body calibrations are taken again, at the first pass's samples, in the same poses and
   facings, from the smoothed orientations (a calibration is only as good as the orientation
   it was taken from; with the live calibrations, their mounts turned where the live pipeline
   turned them: :attr:`~.pipeline.Pipeline.heading_log`), and the take is rebuilt: segments,
   local rotations, the root by the feet.
5. With ``skeleton_pass``: the skeleton so rebuilt says where each sensor was at every
   sample, hence its linear acceleration (:func:`~suitlink.fusion.translation.
   sensor_accelerations`: the sensor half way down its bone, the root by the feet); the
   capture is replayed again with that taken off every accelerometer sample and a filter that,
   its accelerometer now nearly gravity alone, averages it over 1 s and no longer de-weights
   it in a swing (:data:`~.pipeline.OFFLINE_EKF_PARAMS`), then smoothed and rebuilt as above.
   A causal filter cannot do this: the linear acceleration it would need comes from the very
   poses it is making. It helps a take whose magnetometers were never calibrated; after a
   routine and step 3 it does not, so it is off by default.
6. The calibrated poses are written as BVH (``.bvh``, at the device's sample rate) or as a
   pose take file (``.npz``, :mod:`suitlink.formats.take`).

Raw mode only (a capture of ORIENTATION_FRAMEs has no samples to smooth).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..formats.calfile import CalibrationFileError, load_acc_calibrations, save_calibrations
from ..fusion.acccal import AccCalibration
from ..fusion.calibration import (
    CalibrationError,
    MagCalibration,
    SensorToSegment,
    fit_hard_iron_aided,
)
from ..fusion.ekf import EkfParams
from ..fusion.gyrocal import GyroCalibration, fit_gyro
from ..fusion.magcal import CELLS, cell_of
from ..fusion.quaternion import conj, mul, rotate, rotate_inverse
from ..fusion.skeleton import SENSOR_NAMES, BodyModel, local_rotations, segments_from_sensors
from ..fusion.smoother import EkfRecord, rts_smooth
from ..fusion.translation import root_trajectory, sensor_accelerations
from .bvh_recorder import BvhRecorder
from .daemon import Daemon
from .pipeline import (
    OFFLINE_EKF_PARAMS,
    SMOOTHED_EKF_PARAMS,
    Pose,
    body_in_pose,
    reheaded_stretches,
)
from .poses import PoseTake
from .replay import replay

__all__ = ["ReprocessError", "ReprocessReport", "SensorCalibrations", "reprocess",
           "sensor_calibrations"]

Array = npt.NDArray[np.float64]


class ReprocessError(ValueError):
    """A capture that cannot be reprocessed, or an output that cannot be written; says why."""


@dataclass(frozen=True)
class ReprocessReport:
    frames: int  #: RAW frames fused
    poses: int  #: calibrated poses written
    calibrations: int  #: body calibrations taken again on the smoothed orientations
    rate_hz: int | None
    #: the sensors' calibrations fitted on the whole take (None: ``recalibrate=False``)
    sensors: SensorCalibrations | None = None


#: the whole take's magnetometer fit: σ of each soft-iron entry about the identity, and of the
#: field along up (the smoothed tilt's error in it)
OFFLINE_SOFT_SIGMA = 0.01
OFFLINE_VERTICAL_NOISE_UT = 1.0


@dataclass(frozen=True)
class SensorCalibrations:
    """Every sensor's magnetometer and gyroscope calibration, fitted on the whole take."""

    mag: list[MagCalibration | None]  #: None: the sensor's field is left as it is
    gyro: Array  #: (17, 3, 3) ω = gyro @ (ω_raw − bias)
    gyro_sigma: Array  #: (17,) each gyroscope fit's largest posterior σ (NaN: not fitted)
    #: the sensors whose fit on the whole take failed, and why (they keep the live calibration,
    #: or, for a gyroscope, the identity)
    kept: dict[str, str]
    #: the accelerometers' calibrations as the live run had them (from the calibration file: a
    #: take on the body cannot fit them), None where it had none
    acc: list[AccCalibration | None]
    #: (17,) the gyroscopes whose matrix is the live run's from the accelerometer routine's
    #: turns (the filter trusts the field less once all are: host/pipeline.py)
    gyro_turns: npt.NDArray[np.bool_]


_Fixed = tuple[SensorCalibrations, list[tuple[int, str, float, bool]]]


@dataclass
class _Pass:
    """One replay of the capture with its filter recorded, smoothed and rebuilt."""

    frames: list[tuple[int, int, npt.NDArray[np.bool_], npt.NDArray[np.uint8], Array]]
    serial: int | None  #: the router's, from its DEVICE_INFO
    cal_log: list[tuple[int, str, float, bool]]
    samples: list[tuple[Array, Array, npt.NDArray[np.bool_]]]  #: the pipeline's sample tap
    live_mag: list[MagCalibration | None]  #: the magnetometer calibrations at the end
    live_acc: list[AccCalibration | None]  #: the accelerometer calibrations at the end
    #: the gyroscope matrices at the end that the live run did not fit from the field (the
    #: calibration file's, the accelerometer routine's turns): None for the others; and which
    #: of them came from the turns
    live_gyro: list[GyroCalibration | None]
    live_gyro_turns: npt.NDArray[np.bool_]
    yaws: Array  #: (T, 4) the output frame's yaw at each frame
    q23: Array  #: (T, 23, 4) the segments, by the output frame
    root: Array  #: (T, 3)
    q_sensors: Array  #: (T, 17, 4) smoothed
    calibrated: npt.NDArray[np.bool_]  #: (T,) frames a body calibration serves
    rate_hz: int | None


def _smoothed_pass(capture: Path, model: BodyModel, params: EkfParams,
                   linear_acc: Array | None = None, fixed: _Fixed | None = None,
                   keep_samples: bool = False, calibration_file: Path | None = None) -> _Pass:
    """The capture replayed with ``params``; with ``fixed``, with those calibrations from the
    first sample on (none learnt from the stream) and its body calibrations taken at the
    given frames (the first pass's: the same poses), else from ``calibration_file`` as the
    live run was; ``keep_samples``: the raw samples too, for :func:`sensor_calibrations`."""
    holder: list[Daemon] = []

    def prepare(daemon: Daemon) -> None:
        pipe = daemon.pipeline
        pipe.set_filter_params(params)
        pipe.ekf.record = EkfRecord()
        pipe.frame_tap = []
        pipe.sample_tap = [] if keep_samples else None
        pipe.linear_acc = linear_acc
        if fixed is not None:
            cals = fixed[0]
            pipe.calibrate_online = False
            for i, cal in enumerate(cals.mag):
                if cal is not None:
                    pipe.magcal.load(i, cal)
            for g in np.flatnonzero(np.isfinite(cals.gyro_sigma)).tolist():  # others: identity
                pipe.gyrocal.load(g, cals.gyro[g], float(cals.gyro_sigma[g]),
                                  turns=bool(cals.gyro_turns[g]))
            for i, acc in enumerate(cals.acc):
                if acc is not None:
                    pipe.acccal.load(i, acc)
        if linear_acc is not None:  # the whole skeleton's acceleration, the pelvis's included
            pipe.pelvis_aiding = False
        holder.append(daemon)

    report = replay(capture, height_m=model.height_m, prepare=prepare,
                    calibration_file=calibration_file if fixed is None else None)
    pipe = holder[0].pipeline
    frames, cal_log = pipe.frame_tap or [], pipe.calibration_log
    heading_log = pipe.heading_log
    if fixed is not None:  # the first pass's poses; the field calibrated there already
        cal_log, heading_log = fixed[1], []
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
            reheaded_stretches(s2s, q_s[k0], k0, k1, heading_log)])
        q23[k0:k1] = segments_from_sensors(mul(yaws[k0:k1, None, :], sensors))
        root[k0:k1] = root_trajectory(q23[k0:k1], model,
                                      start_xy=xy if refresh else (0.0, 0.0))
        calibrated[k0:k1] = True
        xy = root[k1 - 1, :2]
    return _Pass(frames, None if pipe.info is None else pipe.info.serial, list(cal_log),
                 pipe.sample_tap or [],
                 [st.calibration for st in pipe.magcal.state],
                 [st.calibration for st in pipe.acccal.state],
                 [st.calibration if st.source in ("file", "turns") else None
                  for st in pipe.gyrocal.state], pipe.gyrocal.turns.copy(), yaws, q23, root, q_s,
                 calibrated, rate)


def reprocess(capture: Path, out: Path, height_m: float = 1.75,
              bvh_names: str = "xsens", recalibrate: bool = True,
              skeleton_pass: bool = False, save_calibration: Path | None = None,
              calibration_file: Path | None = None) -> ReprocessReport:
    """Reprocess ``capture`` into ``out`` (.bvh or .npz); ``recalibrate=False`` keeps the
    sensor calibrations the live run learnt, ``skeleton_pass=True`` adds the skeleton's pass,
    ``save_calibration`` stores the whole take's calibrations in that calibration file (for the
    capture's router, as ``suitlink host --calibration`` reads it: the next run starts with
    them); ``calibration_file``: the one the live run started from (read only; its
    accelerometers' calibrations, which a take cannot fit, serve every pass). Raises
    :class:`ReprocessError`, or :class:`~suitlink.formats.capture.CaptureError` for a file
    that is no capture."""
    if save_calibration is not None and not recalibrate:
        raise ReprocessError("--save-calibration stores the whole take's calibrations: not "
                             "with --keep-calibration")
    if out.suffix not in (".bvh", ".npz"):
        raise ReprocessError(f"{out}: write .bvh or .npz (a pose take file)")
    if calibration_file is not None:  # named, so it must be there and readable
        if not calibration_file.is_file():
            raise ReprocessError(f"{calibration_file}: no such calibration file")
        try:
            load_acc_calibrations(calibration_file, 0)
        except CalibrationFileError as e:
            raise ReprocessError(str(e)) from None
    model = BodyModel.from_height(height_m)
    take = first = _smoothed_pass(capture, model, SMOOTHED_EKF_PARAMS, keep_samples=recalibrate,
                                  calibration_file=calibration_file)
    fixed = None
    if recalibrate:
        fixed = (sensor_calibrations(first), first.cal_log)
        if save_calibration is not None:
            _save(save_calibration, first.serial, fixed[0])
        take = _smoothed_pass(capture, model, SMOOTHED_EKF_PARAMS, fixed=fixed)
    if skeleton_pass:
        take = _skeleton_pass(capture, model, take, fixed, calibration_file)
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
    return ReprocessReport(len(take.frames), poses, len(take.cal_log), rate,
                           None if fixed is None else fixed[0])


def _save(path: Path, serial: int | None, cals: SensorCalibrations) -> None:
    if serial is None:
        raise ReprocessError(f"{path}: the capture names no router (no DEVICE_INFO): nothing "
                             "to store the calibrations under")
    mags = {i: c for i, c in enumerate(cals.mag) if c is not None}
    gyro = {i: (cals.gyro[i], float(cals.gyro_sigma[i])) for i in mags
            if np.isfinite(cals.gyro_sigma[i])}
    try:
        save_calibrations(path, serial, mags, SENSOR_NAMES, gyro)
    except CalibrationFileError as e:
        raise ReprocessError(str(e)) from None


def sensor_calibrations(first: _Pass) -> SensorCalibrations:
    """Every sensor's magnetometer, then gyroscope, fitted on the whole take, with the tilt
    the smoothed pass gives every sample (the live run fitted them on the routine's cells
    alone, with the causal filter's tilt).

    The field: soft and hard iron by :func:`~suitlink.fusion.calibration.fit_hard_iron_aided`
    on every usable sample (each direction cell weighing one sample, however many it holds),
    the field's strength and its part along up the medians over the sensors the live run
    calibrated; a sensor whose fit fails keeps its live calibration. The gyroscope:
    :func:`~suitlink.fusion.gyrocal.fit_gyro` on every sample with that field, unless the live
    run had one from elsewhere that is better known (the accelerometer routine's turns, by the
    calibration file)."""
    mag_raw, rate_raw, usable = (np.array(column) for column in zip(*first.samples,
                                                                      strict=True))
    usable &= np.isfinite(mag_raw).all(axis=2) & np.isfinite(rate_raw).all(axis=2)
    up = rotate_inverse(first.q_sensors, np.broadcast_to([0.0, 0.0, 1.0],
                                                         (*first.q_sensors.shape[:-1], 3)))
    live = first.live_mag
    known = [(i, c) for i, c in enumerate(live) if c is not None and usable[:, i].any()]
    n = mag_raw.shape[1]
    gyro = np.tile(np.eye(3), (n, 1, 1))
    gyro_sigma = np.full(n, np.nan)
    if not known:  # nothing says what the field is: the live run's (none) stands
        return SensorCalibrations(list(live), gyro, gyro_sigma,
                                  {"all": "no magnetometer was calibrated in the live run"},
                                  list(first.live_acc), np.zeros(len(live), bool))
    strength = float(np.median([c.field_ut for _, c in known]))
    vertical = float(np.median([np.median(np.sum(c.apply(mag_raw[usable[:, i], i]) *
                                                 up[usable[:, i], i], axis=1))
                                for i, c in known]))
    mags: list[MagCalibration | None] = list(live)
    kept: dict[str, str] = {}
    turns = np.zeros(len(live), bool)
    dt_s = 1.0 / float(first.rate_hz or 100)
    for i in range(n):
        ok = usable[:, i]
        m, u = mag_raw[ok, i], up[ok, i]
        was = live[i]
        if not len(m):
            kept[f"magnetometer {i}"] = "no usable sample"
            continue
        centre = was.hard_iron_ut if was is not None else np.median(m, axis=0)
        cells = cell_of((m - centre) / np.maximum(
            np.linalg.norm(m - centre, axis=1, keepdims=True), 1e-9))
        weights = 1.0 / np.bincount(cells, minlength=CELLS)[cells]
        try:
            mags[i] = fit_hard_iron_aided(
                m, u, strength, vertical, weights=weights, soft_sigma=OFFLINE_SOFT_SIGMA,
                vertical_noise_ut=OFFLINE_VERTICAL_NOISE_UT)
        except CalibrationError as e:  # the live calibration stands
            kept[f"magnetometer {i}"] = str(e)
        cal = mags[i]
        if cal is not None:
            try:
                g = fit_gyro(cal.apply(mag_raw[:, i]), rate_raw[:, i], dt_s, usable=ok)
                gyro[i], gyro_sigma[i] = g.matrix, g.sigma_max
            except CalibrationError as e:  # turned too little: the identity
                kept[f"gyroscope {i}"] = str(e)
        had = first.live_gyro[i]
        if had is not None and not had.sigma_max >= gyro_sigma[i]:  # (NaN: none fitted)
            # the live run's (from the calibration file, or the accelerometer routine's turns)
            # is known better: it stands
            gyro[i], gyro_sigma[i] = had.matrix, had.sigma_max
            turns[i] = first.live_gyro_turns[i]
            kept[f"gyroscope {i}"] = (f"the live run's (σ {100 * had.sigma_max:.3f} %) is "
                                      "better known than the whole take's fit")
    return SensorCalibrations(mags, gyro, gyro_sigma, kept, list(first.live_acc), turns)


def _skeleton_pass(capture: Path, model: BodyModel, first: _Pass,
                   fixed: _Fixed | None = None, calibration_file: Path | None = None) -> _Pass:
    """The capture again, each accelerometer sample less the linear acceleration the first
    pass's skeleton gives that sensor, through a filter that then trusts it more."""
    # what the first pass's skeleton says each sensor's linear acceleration was (in the output
    # frame, whose yaw the sensors' orientations do not carry: turned back first)
    q_earth = mul(conj(first.yaws)[:, None, :], first.q23)
    root_earth = rotate(conj(first.yaws), first.root)
    lin = sensor_accelerations(q_earth, root_earth, first.q_sensors, model,
                               float(first.rate_hz or 100))
    lin[~first.calibrated] = 0.0  # no skeleton before the first calibration
    return _smoothed_pass(capture, model, OFFLINE_EKF_PARAMS, lin, fixed,
                          calibration_file=calibration_file)
