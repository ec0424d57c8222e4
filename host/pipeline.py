"""decode → validate → fuse → calibrate → skeleton: stream frames in, poses out. Sans-IO, no clock.

:class:`Pipeline` takes the host session's stream frames (RAW_FRAMEs: the host runs the EKF for
all 17 sensors in one vectorised step; ORIENTATION_FRAMEs: the router ran it) and makes a
:class:`Pose` per sample: the 23 segments' global and local rotations and the root position,
in ENU and in Unity's frame. The root position comes from the feet (the lower foot on the
floor and not sliding, :mod:`suitlink.fusion.translation`), starting at the origin at each
calibration. Calibration (:mod:`.posecal`): the first still moment ``auto_calibrate_s`` or more
into the stream is taken as an N-pose (the emulator's scripts and the usual studio routine start
so), a requested one waits for stillness in its pose, and once a magnetometer calibration is
accepted (:mod:`suitlink.fusion.magcal`, fed every raw sample) the next still N-pose refreshes
it; until the first, poses carry ``calibrated=False`` and the sensors' orientations stand in
for the segments'. A magnetometer calibrated after the body calibration in use mends its
sensor's mount at once (:meth:`Pipeline._rehead`), and once calibrated the pelvis's
acceleration by the feet comes off every accelerometer before the filter
(:meth:`Pipeline._track_root`).

The pipeline is the daemon's validation boundary: nothing non-finite leaves it. A DEVICE_INFO
whose scales disagree with its ranges is refused (:class:`DeviceInfoError`, no poses until a
good one arrives); an orientation that is not a unit quaternion, or a sensor whose filter state
a sample made non-finite, is marked invalid for that sample (counted per sensor, the previous
estimate held, the filter restarted); a calibration that fails is reported and retried, never
raised.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from ..fusion.acccal import OnlineAccCal
from ..fusion.calibration import (
    CalibrationError,
    SensorToSegment,
    field_heading_error,
    heading_of,
    heading_reset,
    pose_orientations,
)
from ..fusion.ekf import GRAVITY_M_S2, Ekf, EkfParams
from ..fusion.gyrocal import OnlineGyroCal
from ..fusion.magcal import OnlineMagCal
from ..fusion.quaternion import conj, mul, rotate, rotate_inverse
from ..fusion.skeleton import (
    SENSOR_NAMES,
    BodyModel,
    local_rotations,
    segments_from_sensors,
    unity_local_rotation,
    unity_position,
    unity_root_rotation,
)
from ..fusion.translation import FootContact
from ..protocol import DeviceInfo, OrientationFrame, RawFrame
from ..protocol.catalogue import SensorStatusBits
from .posecal import CalibrationPlan, Stillness, npose_tilts

__all__ = [
    "OFFLINE_EKF_PARAMS",
    "SMOOTHED_EKF_PARAMS",
    "SUIT_EKF_PARAMS",
    "DeviceInfoError",
    "Pipeline",
    "PipelineStats",
    "Pose",
    "body_in_pose",
    "check_device_info",
    "reheaded_stretches",
]

Array = npt.NDArray[np.float64]
N = 17
_RIGHT_ARM = [SENSOR_NAMES.index(s) for s in ("RightUpperArm", "RightForeArm", "RightHand")]
_LEFT_ARM = [SENSOR_NAMES.index(s) for s in ("LeftUpperArm", "LeftForeArm", "LeftHand")]
_NONE = np.zeros(N, bool)
_NONE.flags.writeable = False
_UP = np.array([0.0, 0.0, 1.0])
_UNIT_TOLERANCE = 0.01  #: |‖q‖ − 1| allowed in an ORIENTATION_FRAME (Q30 rounding is ~1e-9)
#: The daemon's filter: the EKF's defaults (tuned on BROAD's hand-held IMUs). Without the
#: pelvis's acceleration taken off (``Pipeline.pelvis_aiding``) a worn suit wanted its
#: accelerometer averaged longer, 5 s: a swing repeated every stride leaves a ripple through
#: the low-pass that goes as 1/(ωτ); with it, the 3 s default is best again (2.5–8 s tried on
#: the CMU and procedural takes of benchmarks/accuracy_e2e.py), and the daemon's filter is the
#: router's
SUIT_EKF_PARAMS = EkfParams()
#: The offline second pass (host/reprocess.py), whose accelerometer has the skeleton's linear
#: acceleration taken off: what is left is gravity, so it is averaged over 1 s and not
#: de-weighted with the rate (chosen on the CMU and procedural takes of
#: benchmarks/accuracy_e2e.py, against the suit's own parameters)
OFFLINE_EKF_PARAMS = EkfParams(acc_lowpass_tau_s=1.0, acc_rate_gain_s=0.0, tilt_rate_noise=0.0)
#: The offline passes' filter (host/reprocess.py) before the smoother runs over it: the
#: daemon's, its gravity direction trusted eight times less (``acc_noise`` 0.4 for 0.05). A
#: smoother has every gyroscope sample before and after to hold the tilt, and what the
#: accelerometer adds then is mostly the swing's acceleration it mistakes for gravity (0.2,
#: 0.4 and 0.8 replayed on nine recorded captures of benchmarks/accuracy_e2e.py, three suits by
#: three motions: 0.4 took their mean from 0.69 to 0.67 degrees, all from the inclination)
SMOOTHED_EKF_PARAMS = replace(SUIT_EKF_PARAMS, acc_noise=0.4)
#: A calibrated magnetometer's heading is trusted ten times more than an uncalibrated one's at
#: rest (``mag_calibrated_scale`` 0.1): the gyroscope it corrects carries what is left of the
#: field fit's scale errors, and a turn's worth of them is more than the field's residual. Once
#: every gyroscope is calibrated from the accelerometer routine's turns (ten times better,
#: docs/fusion.md), the field's residual is the larger: the heading is then trusted as an
#: uncalibrated one's at rest, and less as the sensor turns (1.0 chosen among 0.1, 0.3 and 1.0
#: on seed 1 of benchmarks/accuracy_e2e.py --acc-routine, then run on all nine of its
#: suit-and-motion pairs: README)
TURNED_MAG_SCALE = 1.0
#: And the gyroscope's white noise the filter assumes then (rad/s/√Hz, default 0.005, tuned on
#: the BROAD trials' uncalibrated parts): a gyroscope known to a few hundredths of a percent
#: integrates a turn closer than that noise says, and with the larger value the smoother lets
#: the heading wander with the field's orientation-dependent residual between the N-pose and
#: the take (0.002 chosen among 0.0005, 0.001 and 0.002 on two CMU captures of
#: benchmarks/accuracy_e2e.py --acc-routine, then run on all nine of its pairs: README)
TURNED_GYR_NOISE_RAD_S = 0.002
#: And the two terms that stand for an uncalibrated gyroscope's scale errors in a turn (docs/
#: fusion.md, step 1) go back to what they were before the EKF had them: no process noise
#: growing with the rate, the accelerometer's σ growing by 0.1 × |ω| instead of the default
#: 0.7. A gyroscope known to a few hundredths of a percent has no such errors, and a worn
#: sensor's accelerometer carries its limb's acceleration (with the tilt noise dropped but the
#: rate gain kept at 0.7, the nine pairs of benchmarks/accuracy_e2e.py --acc-routine went from
#: a causal mean of 0.54° to 0.60°; with a tilt noise of 0.01 and the gain at 0.1, each of the
#: four pairs run was worse, by 0.03°–0.17°)
TURNED_ACC_RATE_GAIN_S = 0.1
GYRO_REFIT_S = 10.0  #: how often a calibrated sensor's gyroscope fit takes in the newer samples
FIELD_MEAN_S = 1.0  #: time constant of the still field's mean kept for a calibration's pose
STILL_RATE_RAD_S = 0.1  #: a sensor turning slower than this (5.7°/s, biases included) is still


def turned_params(params: EkfParams) -> EkfParams:
    """``params`` as the filter takes them once every gyroscope is calibrated from the
    accelerometer routine's turns (:data:`TURNED_MAG_SCALE`, :data:`TURNED_GYR_NOISE_RAD_S`,
    :data:`TURNED_ACC_RATE_GAIN_S`)."""
    return replace(params, mag_calibrated_scale=TURNED_MAG_SCALE,
                   gyr_noise_rad_s=TURNED_GYR_NOISE_RAD_S, tilt_rate_noise=0.0,
                   acc_rate_gain_s=TURNED_ACC_RATE_GAIN_S)


def body_in_pose(pose: str) -> Array:
    """The 17 sensed segments' orientations (body frame) in the N-pose or the T-pose."""
    return pose_orientations(N, "tpose" if pose == "tpose" else "npose", _RIGHT_ARM, _LEFT_ARM)


def reheaded_stretches(base: SensorToSegment, q_pose: Array, k0: int, k1: int,
                       fixes: Sequence[tuple[int, int, Array]]
                       ) -> list[tuple[int, int, SensorToSegment]]:
    """The body calibration ``base``, taken at frame ``k0`` with the sensors at ``q_pose``
    and serving up to ``k1``, as the pipeline turned its mounts (:attr:`Pipeline.heading_log`:
    (frame, sensor, field at the pose)) for any filter's orientations at the pose: the
    stretches (start, end, calibration) it splits into."""
    out = []
    start, current = k0, base
    latest: dict[int, Array] = {}
    for k, sensor, at_pose in sorted((f for f in fixes if k0 < f[0] < k1), key=lambda f: f[0]):
        if k > start:
            out.append((start, k, current))
            start = k
        latest[sensor] = at_pose
        which = sorted(latest)
        delta = field_heading_error(q_pose[which], np.array([latest[w] for w in which]))
        current = base.reheaded(which, q_pose, delta)
    out.append((start, k1, current))
    return out


class DeviceInfoError(ValueError):
    """A DEVICE_INFO the pipeline cannot use; the message names the field and the value."""


def check_device_info(info: DeviceInfo) -> list[str]:
    """What is wrong with a device's declared settings, in words (empty: usable).

    The spec gives each kind a range and a scale per count (physical = count × lsb). A scale
    must be finite and positive, and full scale (32768 counts) must lie within a factor of two
    of the declared range: anything else is a broken or hostile device, whose counts would turn
    into meaningless or infinite physical values.
    """
    problems = []
    for kind, lsb, rng, unit in (("acc", info.acc_lsb_g, info.acc_range_g, "g"),
                                 ("gyr", info.gyr_lsb_dps, info.gyr_range_dps, "°/s"),
                                 ("mag", info.mag_lsb_ut, info.mag_range_ut, "µT")):
        if not (np.isfinite(lsb) and lsb > 0):
            problems.append(f"{kind} scale {lsb!r} {unit}/count is not a positive number")
        elif not 0.5 <= lsb * 32768 / rng <= 2.0:
            problems.append(f"{kind} scale {lsb:.6g} {unit}/count does not fit its range "
                            f"±{rng} {unit} (full scale {lsb * 32768:.6g} {unit})")
    if info.sensor_count > N:
        problems.append(f"{info.sensor_count} sensor slots, this pipeline has {N}")
    return problems


@dataclass(frozen=True)
class Pose:
    seq: int  #: sequence number of the frame it came from
    device_time_us: int
    host_time_s: float | None  #: when it was sampled, on the host's clock (after time sync)
    arrival_s: float  #: when its frame was decoded
    q_global: Array  #: (23, 4) segment → ENU
    q_local: Array  #: (23, 4) parent-relative
    root_m: Array  #: (3,) ENU
    calibrated: bool
    from_device: bool  #: orientations computed by the router (ORIENTATION_FRAME)
    present: npt.NDArray[np.bool_]  #: (17,) sensors in this frame
    status: npt.NDArray[np.uint8]  #: (17,) SensorStatusBits
    #: the yaw (w first) from the magnetic-field-referenced ENU frame of the sensors (the
    #: emulator's truth frame) to this pose's output frame, where the subject faced north at
    #: the last heading reset: ``q_global = world ⊗ q_magnetic``, ``root_m = world · p``
    world: Array = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))

    def unity(self) -> tuple[Array, Array]:
        """(root position, local rotations) in Unity's left-handed Y-up frame, w first: every
        rotation relative to its parent, in the parent's segment axes, the root's relative to
        the world as a body facing north (the avatar's bind pose facing +z), so an N-pose
        facing north is the identity everywhere."""
        rot = unity_local_rotation(self.q_local)
        rot[0] = unity_root_rotation(self.q_local[0])
        return unity_position(self.root_m), rot


@dataclass
class PipelineStats:
    frames: int = 0
    poses: int = 0
    missing_samples: int = 0  #: sensor samples absent from frames (radio loss, dropouts)
    saturated_samples: int = 0
    mag_disturbed_samples: int = 0
    dt_anomalies: int = 0  #: sample gaps outside 0.2–5 periods (clamped)
    poses_skipped: int = 0  #: frames fused but not posed, because newer ones were waiting
    frames_refused: int = 0  #: frames whose mask names a slot beyond the 17
    frames_unconfigured: int = 0  #: frames before a usable DEVICE_INFO (none yet, or refused)
    device_info_refused: int = 0  #: DEVICE_INFOs refused by :func:`check_device_info`
    invalid_samples: npt.NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(N, np.int64))  #: per sensor: non-unit / non-finite
    nonfinite_poses: int = 0  #: poses withheld because a value was not finite (never sent)
    calibration_failures: int = 0
    last_seen_us: npt.NDArray[np.int64] = field(
        default_factory=lambda: np.full(N, -1, np.int64))  #: device time each was last seen


class Pipeline:
    def __init__(self, model: BodyModel | None = None, auto_calibrate_s: float = 1.5) -> None:
        self.model = model or BodyModel.from_height(1.75)
        self.auto_calibrate_s = auto_calibrate_s
        self.stats = PipelineStats()
        self.info: DeviceInfo | None = None
        self.s2s: SensorToSegment | None = None
        self.reset_q = np.array([1.0, 0.0, 0.0, 0.0])
        self._q_sensors = np.tile([1.0, 0.0, 0.0, 0.0], (N, 1))
        self._last_us: int | None = None
        self._now_us = 0  #: the latest sample's device time
        self._pose: Literal["npose", "tpose"] = "npose"  #: the pose of the next calibration
        self.plan = CalibrationPlan(auto_calibrate_s)
        self.stillness = Stillness(N)
        self.magcal = OnlineMagCal(N)
        #: accelerometer bias, scale and axes from still poses on every side (fusion/acccal.py):
        #: a routine off the body, loaded from the calibration file on the body
        self.acccal = OnlineAccCal(N)
        self.acc_accepted: list[int] = []  #: sensors whose accelerometer calibration changed
        self._params = SUIT_EKF_PARAMS  #: the filter's, the turned gyroscopes' change aside
        self._turned = False  #: the filter trusts the field as for turned gyroscopes
        self.ekf = self._filter(SUIT_EKF_PARAMS)
        self.mag_accepted: list[int] = []  #: sensors whose magnetometer calibration changed
        #: sensors whose gyroscope fit changed with their magnetometer's unchanged: every
        #: GYRO_REFIT_S the fit in use is updated with the samples buffered since it
        self.gyro_accepted: list[int] = []
        self._gyro_refit_us: int | None = None  #: device time of the next periodic refit
        #: gyroscope scale and misalignment, fitted from the field whenever a magnetometer
        #: calibration changes (fusion/gyrocal.py); the rate is the device's, set by configure
        self.gyrocal = OnlineGyroCal(N, 100.0)
        self._frame_no = 0
        self._gyro_still_s = np.zeros(N)  #: how long each gyroscope has read under STILL_RATE
        #: a list to collect, per RAW frame fused, what the filter got: (device µs, the (17, 3)
        #: rates in rad/s, calibrated, bias not removed; the (17, 3) field samples, calibrated;
        #: the sensors whose magnetometer calibration was accepted just before; the (17, 3)
        #: specific force in m/s², the pelvis's acceleration taken off): for benchmarks that
        #: feed other filters the same input; None (the default): nothing
        self.filter_tap: list[tuple[int, Array, Array, list[int], Array]] | None = None
        #: a list to collect, per RAW frame fused: (seq, device µs, present, status, the output
        #: frame's yaw); and the body calibrations, (index in that list, pose, facing, refresh):
        #: what an offline pass (host/reprocess.py) needs to rebuild the take; None: nothing
        self.frame_tap: list[tuple[int, int, npt.NDArray[np.bool_], npt.NDArray[np.uint8],
                                   Array]] | None = None
        self.calibration_log: list[tuple[int, str, float, bool]] = []
        #: a list to collect, per RAW frame fused, the raw samples the sensor calibrations work
        #: on: (the (17, 3) raw field in µT, the (17, 3) raw rate less the filter's bias in raw
        #: units, the (17,) sensors whose samples are usable); None (the default): nothing
        self.sample_tap: list[tuple[Array, Array, npt.NDArray[np.bool_]]] | None = None
        #: calibrate magnetometers and gyroscopes from the stream (the default); False keeps
        #: the calibrations loaded before the first frame (an offline pass that fitted them on
        #: the whole take, host/reprocess.py)
        self.calibrate_online = True
        #: with ``frame_tap``: each sensor mount turned by a magnetometer calibrated after the
        #: body calibration it belongs to, (index in ``frame_tap`` from which it holds, sensor,
        #: the field at that calibration's pose, corrected by the new magnetometer calibration,
        #: in sensor axes): another filter's orientations at the pose give their own turn
        self.heading_log: list[tuple[int, int, Array]] = []
        #: (frames, 17, 3) m/s², sensor axes: a linear acceleration to take off each RAW
        #: frame's accelerometer, by the order they are fused (an offline pass that knows it from
        #: the skeleton, host/reprocess.py); None (the default): nothing
        self.linear_acc: Array | None = None
        #: take the pelvis's acceleration, by the feet (:meth:`_track_root`), off every sensor's
        #: accelerometer before the filter, once the body is calibrated (an offline pass that
        #: takes the whole skeleton's off turns it off)
        self.pelvis_aiding = True
        self._roots: list[tuple[int, Array]] = []  #: (device µs, root in the output frame)
        self._pelvis_acc: Array | None = None  #: (3,) m/s², earth frame, for the next sample
        #: the raw field, averaged while still (τ = FIELD_MEAN_S): what a still pose's field was
        self._field_mean = np.full((N, 3), np.nan)
        self._field_n = np.zeros(N, np.int64)  #: samples in it since each sensor came to rest
        #: the pose of the body calibration in use: the sensors' orientations, the field then
        #: (raw; NaN where absent or disturbed) and the calibration as taken there
        self._pose_q = np.tile([1.0, 0.0, 0.0, 0.0], (N, 1))
        self._pose_field = np.full((N, 3), np.nan)
        self._pose_s2s: SensorToSegment | None = None
        self._mag_every = 1
        self.quality: dict[str, object] = {}  #: of the latest pose calibration
        self.facing_rad = np.pi / 2
        self.root_m = self.model.offsets_m[0].copy()  #: until calibrated: the N-pose height
        self.contact = FootContact(self.model)
        self.invalid = np.zeros(N, bool)  #: sensors whose latest sample was refused
        self.refused_info: str | None = None  #: why the latest DEVICE_INFO was refused
        self.calibration_error: str | None = None  #: why the latest calibration failed

    def configure(self, info: DeviceInfo) -> None:
        """Device info (LSB scales, rate) from the session; a new rate restarts the timing.
        Raises :class:`DeviceInfoError` (and takes no poses until a usable one comes) if the
        device's declared settings cannot be right."""
        self._last_us = None
        problems = check_device_info(info)
        if problems:
            self.info = None
            self.stats.device_info_refused += 1
            self.refused_info = "; ".join(problems)
            raise DeviceInfoError(f"DEVICE_INFO refused: {self.refused_info}")
        self.info = info
        self.refused_info = None
        # the magnetometer calibration takes a sample in 25 ms: plenty for its direction cells
        self._mag_every = max(1, round(info.rate_hz / 40))
        self.gyrocal.set_rate(info.rate_hz)
        self.acccal.set_rate(info.rate_hz)

    def set_filter_params(self, params: EkfParams) -> None:
        """A new filter with these parameters (before the first frame: an offline pass runs its
        own, host/reprocess.py), seeing the magnetometer calibrations as the old one did."""
        self._params = params
        self._turned = False
        self.ekf = self._filter(params)

    def _filter(self, params: EkfParams) -> Ekf:
        ekf = Ekf(N, params)
        ekf.mag_calibrated = self.magcal.calibrated  # one array: the filter sees each fit
        return ekf

    def _retune(self) -> None:
        """The filter's trust in the calibrated field as the gyroscopes now stand (see
        :func:`turned_params`): a filter with the other parameters takes over the state,
        and the record an offline pass keeps, where the gyroscopes changed kind."""
        turned = bool(self.gyrocal.turns.all())
        if turned == self._turned:
            return
        self._turned = turned
        params = turned_params(self._params) if turned else self._params
        old, self.ekf = self.ekf, self._filter(params)
        self.ekf.restore(old.state)
        self.ekf.record = old.record

    def restart(self) -> None:
        """After a link loss or a reboot: keep the calibration, forget the timing (the
        device's clock may have started again, which the calibration plan sees for itself;
        stillness must be seen again)."""
        self._last_us = None
        self._gyro_still_s[:] = 0.0
        self._field_n[:] = 0
        self._forget_root()
        self._gyro_refit_us = None  # the device's clock may have started again

    def request_calibration(self, pose: str = "npose", countdown_s: float = 0.0) -> str:
        """Calibrate in the N-pose or T-pose (sensor-to-segment and heading) at the first
        still moment after ``countdown_s``; returns what to tell the subject."""
        if pose not in ("npose", "tpose"):
            raise ValueError(f"unknown pose {pose!r}: npose or tpose")
        if not (np.isfinite(countdown_s) and 0 <= countdown_s <= 60):
            raise ValueError(f"countdown {countdown_s} s is outside 0..60 s")
        return self.plan.ask("npose" if pose == "npose" else "tpose", self._now_us, countdown_s)

    def push(self, frame_msg: RawFrame | OrientationFrame, seq: int, device_time_us: int,
             host_time_s: float | None, arrival_s: float, want_pose: bool = True) -> Pose | None:
        """Fuse one frame (always: the filter must see every sample) and, if ``want_pose``,
        build its pose; a frame fused without a pose is counted in ``poses_skipped``."""
        info = self.info
        st = self.stats
        if info is None:
            st.frames_unconfigured += 1
            return None
        try:
            if isinstance(frame_msg, RawFrame):
                samples, status, present = frame_msg.to_slots(N)
            else:
                quat, status, present = frame_msg.to_slots(N)
        except ValueError:  # the mask names a slot this 17-sensor pipeline does not have
            st.frames_refused += 1
            return None
        st.frames += 1
        if isinstance(frame_msg, RawFrame):
            q = self._fuse(samples, present, status, device_time_us, info)
            from_device = False
            if self.frame_tap is not None:
                self.frame_tap.append((seq, device_time_us, present, status, self.reset_q))
            any_bad = not np.isfinite(q).all()
            bad = np.asarray(~np.isfinite(q).all(axis=1)) if any_bad else _NONE
            if any_bad:  # a sample drove a filter non-finite: hold, and start it again
                self.ekf.forget(bad)
        else:
            qd = quat / float(1 << 30)
            norm = np.sqrt(np.einsum("ni,ni->n", qd, qd))
            bad = np.asarray(present & (np.abs(norm - 1.0) > _UNIT_TOLERANCE))
            any_bad = bool(bad.any())
            # absent sensors hold their estimate; bad ones are held below, with the RAW ones
            q = np.where(present[:, None], qd / np.maximum(norm, 1e-9)[:, None], self._q_sensors)
            from_device = True
        st.missing_samples += int(N - present.sum())
        if any_bad:
            q = np.where(bad[:, None], self._q_sensors, q)
            st.invalid_samples += bad
            present = present & ~bad
        self.invalid = bad
        self._q_sensors = q
        st.saturated_samples += int(np.count_nonzero(status & SensorStatusBits.SATURATED))
        st.mag_disturbed_samples += int(np.count_nonzero(status & SensorStatusBits.MAG_DISTURBED))
        st.last_seen_us[present] = device_time_us
        self._now_us = device_time_us
        still_s = self.stillness.update(q, present, device_time_us)
        if not from_device and present.any():
            # raw samples: stillness from the gyroscopes themselves, which a filter still
            # settling after a move does not fool
            still_s = float(self._gyro_still_s[present].min())
        s2s = self.s2s
        # how upright each segment stands by the calibration in use: asked for only when a
        # calibration is to be judged (and then its quality figure)
        tilts_of = None if s2s is None else lambda: npose_tilts(mul(self.reset_q, s2s.apply(q)))
        due = self.plan.due(device_time_us, still_s, s2s is not None, tilts_of)
        if due is not None:
            self._pose = due
            tilts = None if tilts_of is None else tilts_of()
            try:
                self.calibrate(q, refresh=self.plan.kind == "refresh")
                self.quality = {"pose": due, "kind": self.plan.kind,
                                "device_time_us": device_time_us,
                                "facing_deg": round(float(np.degrees(self.facing_rad)), 3),
                                "still_for_s": round(still_s, 2),
                                "motion_deg": np.round(self.stillness.motion_deg, 2).tolist(),
                                "tilt_deg": None if tilts is None else
                                np.round(tilts, 1).tolist()}
            except CalibrationError as e:  # reported in the status; the automatic one retries
                st.calibration_failures += 1
                self.calibration_error = str(e)
                self._pose = "npose"
        if not want_pose:  # (the feet, and the pelvis's acceleration, wait for a posed frame)
            st.poses_skipped += 1
            return None
        if self.s2s is not None:
            segs = mul(self.reset_q, self.s2s.apply(q))
            calibrated = True
        else:
            segs = q
            calibrated = False
        q23 = segments_from_sensors(segs)
        if not np.isfinite(q23).all():  # local rotations of finite unit quaternions are finite
            st.nonfinite_poses += 1  # cannot happen past the checks above; never sent if it does
            return None
        root = self.contact.step(q23) if calibrated else self.root_m
        if calibrated and self.pelvis_aiding and not from_device:
            self._track_root(device_time_us, root)
        st.poses += 1
        return Pose(seq, device_time_us, host_time_s, arrival_s, q23, local_rotations(q23),
                    root, calibrated, from_device, present, status, self.reset_q)

    def calibrate(self, q_sensors: Array | None = None, refresh: bool = False) -> None:
        """Calibration now, in the requested pose (N-pose unless a T-pose was asked for),
        facing north (Unity's forward), from these orientations; the root back at the origin.
        A ``refresh`` (after a magnetometer calibration) keeps the output frame and the root
        where they are, and the facing: north, the first calibration's, if the body's mean
        heading by the calibration before is within 20° of it, else that mean heading. A T-pose is
        checked against the calibration before it, when there is one: with the upper arms
        still hanging, it is refused (:class:`CalibrationError` naming their angles), the
        calibration kept."""
        q = self._q_sensors if q_sensors is None else q_sensors
        if self._pose == "tpose" and self.s2s is not None:
            self._check_arms_raised(q)
        body = body_in_pose(self._pose)
        old = self.s2s
        facing = np.pi / 2
        if refresh and old is not None:
            # the way the body faces, by the calibration before: every segment's heading (the
            # same in an N-pose), averaged round the circle — each carries the heading error
            # its own magnetometer had at that calibration, and those errors differ
            psi = heading_of(old.apply(q))
            mean = float(np.arctan2(np.sin(psi).sum(), np.cos(psi).sum()))
            # within 20° of the way the first calibration was taken to face, it is that way
            # (the studio routine faces the same way for every N-pose): the mean's own error,
            # a degree or two, is what the refresh removes
            off = (mean - np.pi / 2 + np.pi) % (2 * np.pi) - np.pi
            facing = np.pi / 2 if abs(off) < np.radians(20.0) else mean
        self.facing_rad = facing  #: the heading the body was taken to face (magnetic frame)
        self.s2s = SensorToSegment.from_pose(q, facing, self._pose, body)
        self._keep_pose(q)
        if self.frame_tap is not None:
            self.calibration_log.append((len(self.frame_tap) - 1, self._pose, facing,
                                         bool(refresh and old is not None)))
        self._pose = "npose"
        self.calibration_error = None
        self._forget_root()
        if refresh and old is not None:
            self.contact.reanchor()
            return
        self.reset_q = heading_reset(self.s2s.apply(q)[0], np.pi / 2)
        self.contact.reanchor((0.0, 0.0))

    def _check_arms_raised(self, q: Array) -> None:
        assert self.s2s is not None
        segs = mul(self.reset_q, self.s2s.apply(q))
        # the upper arm's bone points down its segment's −z in the N-pose
        bone = rotate(segs[[_RIGHT_ARM[0], _LEFT_ARM[0]]], [0.0, 0.0, -1.0])
        from_down = np.degrees(np.arccos(np.clip(-bone[:, 2], -1.0, 1.0)))
        if (from_down < 45.0).all():
            raise CalibrationError(
                f"T-pose refused: the upper arms hang {from_down[0]:.0f}° and "
                f"{from_down[1]:.0f}° from vertical (a T-pose has them at about 90°): raise both "
                "arms sideways to shoulder height and hold still")

    def heading_reset(self) -> None:
        """Turn the whole body to face north (Unity's forward) again; tilt is untouched."""
        if self.s2s is None:
            raise RuntimeError("heading reset needs a calibration first")
        pelvis = mul(self.reset_q, self.s2s.apply(self._q_sensors))[0]
        self.reset_q = mul(heading_reset(pelvis, np.pi / 2), self.reset_q)
        self.contact.reanchor()  # the world turns about the pelvis, which stays where it is
        self._forget_root()

    def calibrate_to(self, q_segments17: Array) -> None:
        """Calibrate against a known pose: the 17 sensed segments' true orientations (→ ENU) at
        the latest sample (a pose measured some other way, or an emulator's ground truth)."""
        self.s2s = SensorToSegment.from_pose(self._q_sensors, 0.0, "npose",
                                             np.asarray(q_segments17, np.float64))
        self._keep_pose(self._q_sensors)
        self.reset_q = np.array([1.0, 0.0, 0.0, 0.0])
        self.contact.reanchor((0.0, 0.0))
        self._forget_root()

    def _track_root(self, t_us: int, root_m: Array) -> None:
        """The pelvis's acceleration (earth frame) from its last three positions by the feet
        (posed frames: under a backlog they are further apart, which the differences allow
        for): every sensor rides on the pelvis, and a walking pelvis bounces and sways by a few
        m/s² that its sensors' accelerometers read as tilt. The feet give it without lag (a
        stance foot stays where it is, and the legs' rotations are this sample's), so the
        filter can take it off the next sample (``pelvis_aiding``).

        Where the lowest point or the anchor passes from one contact point to another (a heel to
        its ball, one foot to the other) the position's rate of change has a corner, and the
        second difference across it is one sample of tens of m/s² (peaks of 23–62 g on seed 1's
        takes: benchmarks/accuracy_e2e.py prints them): the velocity's whole change at once. It
        is kept: it is what makes the accelerations taken off add up to the pelvis's change of
        velocity, which the filter's low-passed gravity reference needs (dropping such samples
        left every sensor tilted by some 8° in benchmarks/accuracy_e2e.py, VQF's as much); the
        filter's update weighs a sample that far from 1 g next to nothing, and its low-pass
        spreads it over seconds."""
        hist = self._roots
        hist.append((t_us, root_m))  # in the output frame, which is fixed until forgotten
        del hist[:-3]
        self._pelvis_acc = None
        if len(hist) == 3:
            (t0, r0), (t1, r1), (t2, r2) = hist
            d1, d2 = (t1 - t0) * 1e-6, (t2 - t1) * 1e-6
            if d1 > 0 and d2 > 0:
                a = 2.0 * ((r2 - r1) / d2 - (r1 - r0) / d1) / (d1 + d2)
                self._pelvis_acc = rotate(conj(self.reset_q), a)

    def _forget_root(self) -> None:
        """The root moved by a calibration, a heading reset or a gap: no acceleration from it."""
        self._roots.clear()
        self._pelvis_acc = None

    def _refit_gyro(self, sensor: int, update: bool = False) -> bool:
        """Fit the sensor's gyroscope on the buffered samples with its magnetometer calibration
        (kept only if it knows every entry at least as well as the fit in use), or with
        ``update`` the fit in use updated with the samples since it."""
        gc = self.gyrocal
        cal = self.magcal.state[sensor].calibration
        before = gc.inverse[sensor].copy()
        if cal is None or not (gc.update(sensor, cal) if update else gc.refit(sensor, cal)):
            return False
        self._carry_bias(sensor, before)
        return True

    def _use_gyro(self, sensor: int, matrix: Array, sigma_max: float, source: str) -> None:
        """A gyroscope matrix fitted outside the gyroscope's own calibration (the accelerometer
        routine's turns) taken into use, and saved with the others."""
        before = self.gyrocal.inverse[sensor].copy()
        self.gyrocal.load(sensor, matrix, sigma_max, source)
        self._carry_bias(sensor, before)
        self.gyro_accepted.append(sensor)

    def _carry_bias(self, sensor: int, before: Array) -> None:
        """The filter's bias is in the rates it was given: carried into the new matrix's."""
        b = self.ekf.state.bias
        b[sensor] = self.gyrocal.matrix[sensor] @ (before @ b[sensor])

    def _keep_pose(self, q: Array) -> None:
        """Remember the pose the calibration just taken was taken in (for :meth:`_rehead`)."""
        self._pose_q = q.copy()
        self._pose_s2s = self.s2s
        at_pose = self._field_mean.copy()
        at_pose[self.ekf.state.mag_disturbed] = np.nan  # the filter did not believe it then
        self._pose_field = at_pose

    def _rehead(self, accepted: list[int]) -> None:
        """Magnetometers calibrated after the body calibration in use: the heading each sensor
        had at its pose came from the field as it was then calibrated (or not at all), and went
        into the sensor's mount; the filter now turns to the newly calibrated field, so the
        mount is taken again with the heading that field gives at the pose (the field there,
        corrected now, and the orientation's tilt then). Without it a sensor calibrated after
        the last still N-pose carries its old heading error in its segment for the rest of the
        take."""
        base = self._pose_s2s
        if base is None or self.s2s is None:
            return
        which = [i for i in accepted if np.isfinite(self._pose_field[i]).all()]
        if not which:
            return
        corrected = self.magcal.apply(self._pose_field)[which]
        delta = field_heading_error(self._pose_q[which], corrected)
        turned = base.reheaded(which, self._pose_q, delta)
        r = self.s2s.segment_in_sensor.copy()
        r[which] = turned.segment_in_sensor[which]
        self.s2s = SensorToSegment(r)
        if self.frame_tap is not None:
            self.heading_log.extend((len(self.frame_tap), i, f) for i, f in
                                    zip(which, corrected, strict=True))

    def _fuse(self, samples: npt.NDArray[np.int16], present: npt.NDArray[np.bool_],
              status: npt.NDArray[np.uint8], t_us: int, info: DeviceInfo) -> Array:
        period = 1e6 / info.rate_hz
        if self._last_us is None:
            dt_us = period
        else:
            dt_us = float(t_us - self._last_us)
            if not 0.2 * period <= dt_us <= 5 * period:
                self.stats.dt_anomalies += 1
                dt_us = float(np.clip(dt_us, 0.2 * period, 5 * period))
        # frames lost before this one, or a new start: it does not follow the one before
        gap = self._last_us is None or dt_us > 1.5 * period
        self._last_us = t_us
        s = samples.astype(np.float64)
        acc = s[:, 0:3] * (info.acc_lsb_g * GRAVITY_M_S2)
        gyr = s[:, 3:6] * np.radians(info.gyr_lsb_dps)
        rate = np.sqrt(np.einsum("ni,ni->n", gyr, gyr))
        self._gyro_still_s = (self._gyro_still_s + dt_us * 1e-6) * \
            ((rate < STILL_RATE_RAD_S) | ~present)
        mag = s[:, 6:9] * info.mag_lsb_ut
        absent = ~present
        if absent.any():
            acc[absent] = np.nan
            gyr[absent] = np.nan
            mag[absent] = np.nan
        # a sample whose reading hit full scale is not trusted, and the filter re-acquires after
        saturated = (status & SensorStatusBits.SATURATED).astype(bool) & present
        usable = present & ~saturated  # the samples the calibrations may learn from
        # magnetometers: calibrated as the suit moves (fusion/magcal.py); a sensor whose new
        # calibration was accepted takes its heading from the corrected field, and the next
        # still N-pose refreshes the body calibration its old heading went into
        self._frame_no += 1
        if self.calibrate_online:
            self.acccal.feed(acc, gyr, usable, dt_us * 1e-6, gap)
            fitted = self.acccal.update()
            if fitted:  # the tilts change: the next still N-pose takes the body calibration again
                self.acc_accepted.extend(fitted)
                self.plan.refresh_pending = True
            for sensor in self.acccal.update_gyro():  # the gyroscope, from the turns between
                turned = self.acccal.state[sensor].gyro
                assert turned is not None
                self._use_gyro(sensor, turned.matrix, turned.sigma_max, "turns")
        acc = self.acccal.apply(acc)
        lin = self.linear_acc
        if lin is not None and self._frame_no <= len(lin):  # an offline pass's own knowledge
            acc = acc - lin[self._frame_no - 1]
        if self.calibrate_online and self._frame_no % self._mag_every == 0:
            st = self.ekf.state  # up in each sensor's axes, by the filter's inclination
            up = rotate_inverse(st.q, _UP)
            up[~st.initialised | st.reacquire] = np.nan
            self.magcal.feed(mag, usable, up)
        # the field's mean since each sensor came to rest (a moving one starts it again), an
        # exponential one of time constant FIELD_MEAN_S from then on: a still pose's own field
        self._field_n[rate >= STILL_RATE_RAD_S] = 0
        fresh = usable & np.isfinite(mag).all(axis=1)
        if fresh.any():
            self._field_n[fresh] += 1
            a = np.maximum(dt_us * 1e-6 / FIELD_MEAN_S, 1.0 / self._field_n[fresh])[:, None]
            m0 = self._field_mean
            before = np.nan_to_num(m0[fresh])  # (NaN only before a sensor's first sample)
            m0[fresh] = before + a * (mag[fresh] - before)
        # the gyroscope: its samples kept with the filter's bias taken off (in raw units), for
        # the fit that follows each magnetometer calibration
        gc = self.gyrocal
        rate_raw = gyr - np.einsum("nij,nj->ni", gc.inverse, self.ekf.state.bias)
        if self.sample_tap is not None:
            self.sample_tap.append((mag.copy(), rate_raw, usable))
        accepted = self._calibrate(mag, rate_raw, usable, gap, t_us) \
            if self.calibrate_online else []
        mag = self.magcal.apply(mag)
        gyr = gc.apply(gyr)
        if gap:
            self._forget_root()
        elif self._pelvis_acc is not None:  # the pelvis's acceleration, in each sensor's axes
            es = self.ekf.state
            pelvis = rotate_inverse(es.q, np.broadcast_to(self._pelvis_acc, (N, 3)))
            acc = np.where((es.initialised & present)[:, None], acc - pelvis, acc)
        if self.filter_tap is not None:
            self.filter_tap.append((t_us, gyr, mag, accepted, acc))
        self._retune()
        return self.ekf.step(gyr, acc, mag, dt_us * 1e-6, saturated=saturated).copy()

    def _calibrate(self, mag: Array, rate_raw: Array, usable: npt.NDArray[np.bool_], gap: bool,
                   t_us: int) -> list[int]:
        """This frame's raw samples into the magnetometer and gyroscope calibrations, and
        whatever they accept from them taken into use; returns the sensors whose magnetometer
        calibration was accepted."""
        self.gyrocal.feed(mag, rate_raw, usable, gap)
        accepted = self.magcal.update()
        if accepted:
            self.ekf.relearn_field(np.array(accepted))
            self.mag_accepted.extend(accepted)
            self.plan.refresh_pending = True
            for i in accepted:
                self._refit_gyro(i)
            self._rehead(accepted)
        if self._gyro_refit_us is None:
            self._gyro_refit_us = int(t_us) + round(GYRO_REFIT_S * 1e6)
        elif t_us >= self._gyro_refit_us:  # the buffer has moved on: maybe a better fit now
            self._gyro_refit_us = int(t_us) + round(GYRO_REFIT_S * 1e6)
            for sensor in np.flatnonzero(self.magcal.calibrated).tolist():
                if self._refit_gyro(sensor, update=True):
                    self.gyro_accepted.append(sensor)
        return accepted

