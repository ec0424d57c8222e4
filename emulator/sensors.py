"""Seventeen IMUs strapped on a moving body: what each would read, as int16 counts.

From a :class:`~.motion.MotionClip` (segment orientations and pelvis position):

* each sensor sits on its segment at a **mounting** rotation (not aligned with the segment) and
  a position on the segment (half way down the bone, a few centimetres off its axis);
* **gyroscope** = the sensor's body angular rate (the rate that carries one frame to the next);
* **accelerometer** = specific force in sensor axes: gravity plus the sensor's own linear
  acceleration, from the second difference of its forward-kinematics position;
* **magnetometer** = the site's earth field (strength and dip, configurable) plus any
  disturbance, in sensor axes;

then per sensor and axis: white noise at a noise density, a constant bias plus a bias random
walk (gyroscope), scale-factor and misalignment errors, saturation at the configured full scale
and int16 quantisation. Everything is drawn from one seed, so a seed gives the same counts; the
seed is the suit (its parts, its mountings), and ``session`` another day with it: the
accelerometers' biases a little elsewhere (``acc_bias_session_sigma``), all else the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..fusion.ekf import GRAVITY_M_S2
from ..fusion.quaternion import conj, from_rotvec, mul, normalize, rotate_inverse, to_rotvec
from ..fusion.skeleton import SENSOR_SEGMENTS, BodyModel
from ..fusion.synthetic import rates_from_orientations
from ..fusion.translation import bone_midpoints, point_accelerations
from .motion import MotionClip

__all__ = ["Ranges", "SensorErrors", "Site", "Suit", "SuitSample"]

Array = npt.NDArray[np.float64]
N_SENSORS = 17


@dataclass(frozen=True)
class Site:
    """The local geomagnetic field."""

    field_ut: float = 49.0
    dip_deg: float = 65.0
    declination_deg: float = 0.0

    def field_enu(self) -> Array:
        d, i = np.radians(self.declination_deg), np.radians(self.dip_deg)
        h = self.field_ut * np.cos(i)
        return np.array([h * np.sin(d), h * np.cos(d), -self.field_ut * np.sin(i)])


@dataclass(frozen=True)
class SensorErrors:
    """Error model, the same kind of MEMS part on every sensor (values drawn per sensor)."""

    gyr_noise_density: float = 1.75e-4  #: rad/s/√Hz (0.01 °/s/√Hz)
    gyr_bias_sigma: float = np.radians(0.5)  #: rad/s, per axis at power-up
    gyr_bias_walk: float = 2e-5  #: rad/s/√s
    acc_noise_density: float = 1.5e-3  #: m/s²/√Hz (150 µg/√Hz)
    acc_bias_sigma: float = 0.05  #: m/s²
    mag_noise_ut: float = 0.3  #: µT RMS per sample
    mag_hard_iron_sigma_ut: float = 2.0
    scale_sigma: float = 0.005  #: scale-factor error, fraction
    misalignment_sigma_rad: float = np.radians(0.3)
    mount_max_deg: float = 30.0  #: sensors are strapped on up to this far from the segment axes
    mount_offset_m: float = 0.04  #: and this far off the bone
    #: m/s² per axis: how far each accelerometer's bias moves from one session to the next (a
    #: part warming from a table to a body: tenths of a milli-g per kelvin over a few kelvin, an
    #: assumption): what a calibration taken in another session cannot know
    acc_bias_session_sigma: float = 0.01
    #: diagnostics: each kind's scale and misalignment errors (its matrix less the identity)
    #: times this, after the draw (1: the model; 0: that kind's axes ideal), so that every
    #: other draw of the suit stays the same
    acc_distortion: float = 1.0
    gyr_distortion: float = 1.0
    mag_distortion: float = 1.0

    @classmethod
    def ideal(cls) -> SensorErrors:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Ranges:
    acc_g: int = 16
    gyr_dps: int = 2000
    mag_ut: int = 4900

    @property
    def lsb(self) -> tuple[float, float, float]:
        """Physical value of one count: (m/s², rad/s, µT)."""
        return (self.acc_g * GRAVITY_M_S2 / 32768, np.radians(self.gyr_dps) / 32768,
                self.mag_ut / 32768)


@dataclass(frozen=True)
class SuitSample:
    counts: npt.NDArray[np.int16]  #: (17, 9) acc, gyr, mag
    saturated: npt.NDArray[np.bool_]  #: (17,)
    q_sensor: Array  #: (17, 4) true sensor orientation, sensor → ENU
    q_segment: Array  #: (23, 4) true segment orientations
    root_m: Array  #: (3,) true pelvis position, ENU metres


class Suit:
    """The 17 sensors on a body playing ``clip``; :meth:`sample` gives frame ``k`` (endless)."""

    def __init__(self, clip: MotionClip, *, seed: int = 0, errors: SensorErrors | None = None,
                 site: Site | None = None, model: BodyModel | None = None,
                 ranges: Ranges | None = None, session: int = 0) -> None:
        if clip.frames < 3:
            raise ValueError("a motion clip needs at least 3 frames")
        self.clip = clip
        self.errors = errors or SensorErrors()
        self.site = site or Site()
        self.model = model or BodyModel.from_height(1.75)
        self.ranges = ranges or Ranges()
        self.dt_s = 1.0 / clip.rate_hz
        rng = np.random.default_rng(seed)
        self._rng = np.random.default_rng(seed + 1)
        e = self.errors
        # fixed per-sensor draws
        axis = rng.standard_normal((N_SENSORS, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        angle = np.radians(e.mount_max_deg) * rng.uniform(0, 1, (N_SENSORS, 1))
        self.mount = from_rotvec(axis * angle)  #: (17, 4) sensor → segment
        seg_idx = np.array(SENSOR_SEGMENTS)
        self.mount_pos_m = self._mount_positions(rng)  #: (17, 3) in segment frames
        self.gyr_bias = rng.normal(0, e.gyr_bias_sigma, (N_SENSORS, 3))
        self.acc_bias = rng.normal(0, e.acc_bias_sigma, (N_SENSORS, 3))
        # the part's bias moved a little since another session of the same suit (a random
        # stream of its own, so that every other draw is the same whatever the session)
        moved = np.random.default_rng([seed & 0xFFFFFFFF, session, 0xACC])
        self.acc_bias += moved.normal(0, e.acc_bias_session_sigma, (N_SENSORS, 3))
        self.hard_iron = rng.normal(0, e.mag_hard_iron_sigma_ut, (N_SENSORS, 3))
        self.distortion = np.stack([np.eye(3) + np.diag(rng.normal(0, e.scale_sigma, 3)) +
                                    _skewish(rng, e.misalignment_sigma_rad)
                                    for _ in range(3 * N_SENSORS)]).reshape(N_SENSORS, 3, 3, 3)
        kinds = np.array([e.acc_distortion, e.gyr_distortion, e.mag_distortion])
        if np.any(kinds != 1.0):
            self.distortion = np.eye(3) + kinds[:, None, None] * (self.distortion - np.eye(3))
        self.disturbance_ut = np.zeros((N_SENSORS, 3))  #: set by a magnetic-disturbance fault
        self._walk = np.zeros((N_SENSORS, 3))
        # constants of every sample
        self._root_rate = np.sqrt(clip.rate_hz)  # white noise: density × √(sample rate)
        self._field_enu = self.site.field_enu()
        self._lsb9 = np.repeat(np.array(self.ranges.lsb), 3)  # acc, gyr, mag × x y z
        self._precompute(seg_idx)

    def _mount_positions(self, rng: np.random.Generator) -> Array:
        """Each sensor half way down its bone, a few centimetres off it to one side."""
        pos = bone_midpoints(self.model)
        for s in range(N_SENSORS):
            bone = 2.0 * pos[s]
            side = rng.standard_normal(3)
            side -= bone * (side @ bone) / max(float(bone @ bone), 1e-12)
            side *= self.errors.mount_offset_m / max(float(np.linalg.norm(side)), 1e-12)
            pos[s] += side
        return pos

    def _precompute(self, seg_idx: npt.NDArray[np.intp]) -> None:
        clip = self.clip
        q_seg = clip.q[:, seg_idx]  # (T, 17, 4)
        self.q_sensor = normalize(mul(q_seg, self.mount))  # (T, 17, 4) sensor → ENU
        # Body rate, by the convention of docs/emulator.md: sample k is the mean rate over the
        # interval that ends at frame k (the rotation from frame k−1 to k, in the sensor frame),
        # so a filter that integrates sample k over dt reaches frame k. Sample 0 has no interval
        # behind it and repeats sample 1.
        self.rate = rates_from_orientations(self.q_sensor, self.dt_s)
        # Into the next loop, frame 0 follows the last frame turned by the loop's heading: the
        # rotation between them is the rate of that first interval.
        yaw, _ = clip.loop_offset()
        wrap = mul(conj(self.q_sensor[-1]), normalize(mul(yaw, self.q_sensor[0])))
        self.rate_wrap = to_rotvec(wrap) / self.dt_s
        # Linear acceleration by central differences of positions smoothed first: recorded
        # motion (BVH) carries millimetres of marker jitter, which a second difference at
        # 100 Hz would turn into tens of m/s² no body produces. A zero-phase Gaussian of
        # σ = 25 ms (about 7 Hz, the usual cut-off for human movement) keeps the real motion.
        acc = point_accelerations(clip.q, clip.root_m, self.mount_pos_m, self.model,
                                  clip.rate_hz, 0.025)
        acc[..., 2] += GRAVITY_M_S2
        self.force = rotate_inverse(self.q_sensor, acc)  # specific force, sensor axes

    def sample(self, k: int) -> SuitSample:
        """Frame ``k`` of the endless motion, as counts with every error applied."""
        clip, e, rng = self.clip, self.errors, self._rng
        held = not clip.loops and k >= clip.frames  # a recorded take that ended: standing still
        i = clip.frames - 1 if held else k % clip.frames
        q_seg23, root_m = clip.frame(k)
        yaw = mul(q_seg23[0], conj(clip.q[i, 0]))  # the loop's heading offset (identity at first)
        q_s = normalize(mul(yaw, self.q_sensor[i]))
        if held:
            rate, force = np.zeros((N_SENSORS, 3)), rotate_inverse(q_s, [0.0, 0.0, GRAVITY_M_S2])
        else:
            rate = self.rate_wrap if i == 0 and k > 0 else self.rate[i]
            force = self.force[i]
        self._walk += e.gyr_bias_walk * np.sqrt(self.dt_s) * rng.standard_normal((N_SENSORS, 3))
        gyr = rate + self.gyr_bias + self._walk + \
            e.gyr_noise_density * self._root_rate * rng.standard_normal((N_SENSORS, 3))
        acc = force + self.acc_bias + \
            e.acc_noise_density * self._root_rate * rng.standard_normal((N_SENSORS, 3))
        field = self._field_enu + self.disturbance_ut
        mag = rotate_inverse(q_s, field) + self.hard_iron + \
            e.mag_noise_ut * rng.standard_normal((N_SENSORS, 3))
        phys = np.concatenate([acc, gyr, mag], axis=1)  # (17, 9)
        phys = np.einsum("nkij,nkj->nki", self.distortion, phys.reshape(N_SENSORS, 3, 3))
        raw = np.round(phys.reshape(N_SENSORS, 9) / self._lsb9)
        saturated = np.any(np.abs(raw) > 32767, axis=1)
        counts = np.clip(raw, -32768, 32767).astype(np.int16)
        return SuitSample(counts, saturated, q_s, q_seg23, root_m)


def _skewish(rng: np.random.Generator, sigma: float) -> Array:
    """Small misalignment: off-diagonal terms of the axis matrix."""
    m = rng.normal(0, sigma, (3, 3))
    np.fill_diagonal(m, 0.0)
    return m
