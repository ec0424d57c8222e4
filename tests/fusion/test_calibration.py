"""Calibration against known synthetic distortions, mountings and poses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from suitlink.fusion import calibration as cal
from suitlink.fusion import quaternion as qt
from suitlink.fusion.synthetic import EARTH_FIELD_UT

RNG = np.random.default_rng(21)


def random_q(n: int, seed: int) -> np.ndarray:
    return Rotation.random(n, random_state=seed).as_quat()[:, [3, 0, 1, 2]]


# -- gyroscope ---------------------------------------------------------------------------------

def test_gyro_bias_from_rest() -> None:
    bias = np.array([[0.01, -0.02, 0.005], [0.0, 0.03, -0.01]])
    g = bias + 0.003 * RNG.standard_normal((500, 2, 3))
    got = cal.gyro_bias(g)
    np.testing.assert_allclose(got.bias_rad_s, bias, atol=0.0005)
    assert got.samples == 500 and np.all(got.noise_rad_s < 0.004)


def test_gyro_bias_refuses_motion() -> None:
    g = 0.003 * RNG.standard_normal((500, 2, 3))
    g[200:300, 1, 2] += 0.5
    with pytest.raises(cal.CalibrationError, match=r"not at rest.*sensor index \[1\]"):
        cal.gyro_bias(g)


@pytest.mark.parametrize(("data", "match"), [(np.zeros((5, 3)), "at least 10"),
                                             (np.zeros((20, 2)), "must be"),
                                             (np.full((20, 3), np.nan), "NaN")])
def test_gyro_bias_bad_input(data: np.ndarray, match: str) -> None:
    with pytest.raises(cal.CalibrationError, match=match):
        cal.gyro_bias(data)


# -- magnetometer ------------------------------------------------------------------------------

SOFT = np.array([[1.15, 0.08, -0.05], [0.08, 0.9, 0.04], [-0.05, 0.04, 1.05]])


def distorted_sweep(n: int = 2000, noise: float = 0.2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = random_q(n, 3)
    true = qt.rotate_inverse(q, EARTH_FIELD_UT)  # what a perfect sensor would read
    hard = np.array([25.0, -40.0, 12.0])
    raw = true @ SOFT.T + hard + noise * RNG.standard_normal((n, 3))
    return raw, true, hard


def test_recovers_a_known_distortion() -> None:
    raw, true, hard = distorted_sweep()
    c = cal.fit_magnetometer(raw, field_ut=float(np.linalg.norm(EARTH_FIELD_UT)))
    np.testing.assert_allclose(c.hard_iron_ut, hard, atol=0.2)
    # A symmetric soft iron is recovered itself (a general one only up to a rotation, which
    # the sensor-to-segment alignment absorbs): the fitted matrix undoes the distortion.
    np.testing.assert_allclose(c.soft_iron @ SOFT, np.eye(3), atol=0.005)
    fixed = c.apply(raw)
    np.testing.assert_allclose(np.linalg.norm(fixed, axis=1), 49.0, rtol=0.02)
    np.testing.assert_allclose(fixed, true, atol=1.5)
    assert c.residual_pct < 1.0 and c.coverage > 0.9 and c.good
    np.testing.assert_allclose(c.soft_iron, c.soft_iron.T, atol=1e-12)


def test_scale_defaults_to_the_sensors_own() -> None:
    raw, _, _ = distorted_sweep()
    c = cal.fit_magnetometer(raw)
    assert 40 < c.field_ut < 60


def test_a_flat_sweep_has_low_coverage() -> None:
    angles = np.linspace(0, 2 * np.pi, 400)
    q = qt.from_axis_angle([0, 0, 1], angles)  # turned about one axis only
    tilt = qt.from_axis_angle([1, 0, 0], 0.3 * np.sin(5 * angles))
    raw = qt.rotate_inverse(qt.mul(q, tilt), EARTH_FIELD_UT) + 0.1 * RNG.standard_normal((400, 3))
    try:
        c = cal.fit_magnetometer(raw)
    except cal.CalibrationError as e:  # refusing is also a right answer for such a sweep
        assert "ellipsoid" in str(e) or "degenerate" in str(e)
    else:
        assert c.coverage < 0.3 and not c.good


def test_magnetometer_bad_input() -> None:
    with pytest.raises(cal.CalibrationError, match="at least 50"):
        cal.fit_magnetometer(np.ones((10, 3)))
    with pytest.raises(cal.CalibrationError, match=r"\(T, 3\)"):
        cal.fit_magnetometer(np.ones((100, 2)))


# -- sensor to segment -------------------------------------------------------------------------

RIGHT, LEFT = [1, 2], [3, 4]  # arm segments of a five-segment test body


def body_motion(n_seg: int, seed: int) -> np.ndarray:
    return random_q(n_seg, seed)


def sensors_for(segments: np.ndarray, mount: np.ndarray) -> np.ndarray:
    """Sensor orientations when each sensor sits on its segment at ``mount`` (sensor → segment)."""
    return qt.mul(segments, mount)


@pytest.mark.parametrize("pose", ["npose", "tpose"])
def test_sensor_to_segment_recovers_arbitrary_mounting(pose: str) -> None:
    mount = random_q(5, 30)
    facing = 0.7
    body = cal.pose_orientations(5, pose, RIGHT, LEFT)  # type: ignore[arg-type]
    seg_pose = qt.mul(qt.from_axis_angle([0, 0, 1], facing), body)
    s2s = cal.SensorToSegment.from_pose(sensors_for(seg_pose, mount), facing, pose,  # type: ignore[arg-type]
                                        body)
    later = body_motion(5, 31)  # any later pose
    got = s2s.apply(sensors_for(later, mount))
    assert np.degrees(qt.angle_between(got, later)).max() < 1e-5


def test_facing_from_n_and_t_pose() -> None:
    mount = random_q(5, 40)
    for facing in (-2.5, 0.0, 1.2):
        yaw = qt.from_axis_angle([0, 0, 1], facing)
        n = sensors_for(qt.mul(yaw, cal.pose_orientations(5, "npose")), mount)
        t = sensors_for(qt.mul(yaw, cal.pose_orientations(5, "tpose", RIGHT, LEFT)), mount)
        got = cal.facing_from_poses(n, t, RIGHT, LEFT)
        assert abs(np.angle(np.exp(1j * (got - facing)))) < 1e-9


def test_facing_refuses_a_missing_t_pose() -> None:
    n = random_q(5, 41)
    with pytest.raises(cal.CalibrationError, match="barely moved"):
        cal.facing_from_poses(n, n, RIGHT, LEFT)


def test_noisy_pose_gives_bounded_error() -> None:
    mount = random_q(5, 50)
    seg = qt.mul(qt.from_axis_angle([0, 0, 1], 0.3), cal.pose_orientations(5, "npose"))
    noise = qt.from_rotvec(np.radians(1.0) * RNG.standard_normal((5, 3)) / np.sqrt(3))
    s2s = cal.SensorToSegment.from_pose(qt.mul(sensors_for(seg, mount), noise), 0.3)
    later = body_motion(5, 51)
    err = np.degrees(qt.angle_between(s2s.apply(sensors_for(later, mount)), later))
    assert err.max() < 3.0


def test_a_mount_taken_with_a_heading_error_is_mended_by_the_field_at_its_pose() -> None:
    """A sensor whose heading was ``err`` off when the body was calibrated (its magnetometer
    not yet calibrated) carries that error in its mount; the field at the pose, corrected by a
    later calibration, says how far, and the reheaded mount then gives the segment exactly
    from the sensor's true orientation. The other sensors' mounts are left alone."""
    mount = random_q(5, 70)
    seg = qt.mul(qt.from_axis_angle([0, 0, 1], 0.4), cal.pose_orientations(5, "npose"))
    true = sensors_for(seg, mount)
    err = np.radians([0.0, 7.0, 0.0, -12.0, 0.0])
    estimated = qt.mul(qt.from_axis_angle([0, 0, 1], err[:, None]).reshape(5, 4), true)
    s2s = cal.SensorToSegment.from_pose(estimated, 0.4)
    field = qt.rotate_inverse(true, EARTH_FIELD_UT)  # what the sensors measure, calibrated
    delta = cal.field_heading_error(estimated, field)
    np.testing.assert_allclose(delta, err, atol=1e-12)
    mended = s2s.reheaded([1, 3], estimated, delta[[1, 3]])
    later = body_motion(5, 71)
    got = np.degrees(qt.angle_between(mended.apply(sensors_for(later, mount)), later))
    before = np.degrees(qt.angle_between(s2s.apply(sensors_for(later, mount)), later))
    assert got[[1, 3]].max() < 1e-6 and before[[1, 3]].min() > 3.0
    np.testing.assert_array_equal(mended.segment_in_sensor[[0, 2, 4]],
                                  s2s.segment_in_sensor[[0, 2, 4]])


def test_heading_reset_turns_only_the_heading() -> None:
    q = random_q(20, 60)
    reset = cal.heading_reset(q[0], facing_rad=np.pi / 2)
    turned = qt.mul(reset, q)
    assert abs(cal.heading_of(turned[0]) - np.pi / 2) < 1e-9
    up = np.array([0.0, 0.0, 1.0])
    # the up axis seen from each segment is unchanged: no tilt
    np.testing.assert_allclose(qt.rotate_inverse(turned, up), qt.rotate_inverse(q, up), atol=1e-12)


def test_bad_pose_name() -> None:
    with pytest.raises(cal.CalibrationError, match="unknown pose"):
        cal.pose_orientations(3, "ipose")  # type: ignore[arg-type]


def test_the_field_aided_hard_iron_fit_refuses_what_cannot_fix_it() -> None:
    field = EARTH_FIELD_UT
    up = np.tile([0.0, 0.0, 1.0], (40, 1))
    one_way = np.tile(field + np.array([1.0, 2.0, 3.0]), (40, 1))  # the sensor never turned
    with pytest.raises(cal.CalibrationError, match="degenerate"):
        cal.fit_hard_iron_aided(one_way, up, 49.0, float(field[2]))
    with pytest.raises(cal.CalibrationError, match="must match"):
        cal.fit_hard_iron_aided(one_way, up[:5], 49.0, float(field[2]))
    with pytest.raises(cal.CalibrationError, match="along up"):
        cal.fit_hard_iron_aided(one_way, up, 49.0, -60.0)


def test_the_aided_fit_takes_a_rings_soft_iron_too() -> None:
    """A sensor turned round the vertical (at most 8° of tilt) with 1 % of soft iron in its
    plane and the up the filter would give it (0.5° off): the hard-iron-only fit leaves the
    field's heading wandering with the turn, the fit with soft iron (held to the identity by
    its prior where the ring says nothing) takes most of that out."""
    rng = np.random.default_rng(11)
    n = 1500
    yaw = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi, (n, 1)))
    tilt = Rotation.from_rotvec(np.column_stack([rng.uniform(-0.14, 0.14, (n, 2)), np.zeros(n)]))
    rot = (yaw * tilt).as_matrix()  # sensor → earth
    field = np.einsum("tji,j->ti", rot, EARTH_FIELD_UT)  # in the sensor's axes
    distortion = np.array([[1.012, 0.006, 0.0], [0.006, 0.991, 0.0], [0.0, 0.0, 1.0]])
    hard = np.array([3.0, -2.0, 1.5])
    clean = field @ distortion.T + hard
    raw = clean + rng.normal(0, 0.3, (n, 3))
    up_err = Rotation.from_rotvec(rng.normal(0, np.radians(0.5) / np.sqrt(2), (n, 3)))
    up = up_err.apply(rot[:, 2, :])  # Rᵀ ẑ, a little off
    strength = float(np.linalg.norm(EARTH_FIELD_UT))

    def heading_wander(c: cal.MagCalibration) -> float:
        """How far the heading the calibrated field gives wanders as the sensor turns (the
        noise-free field: the calibration's own error)."""
        m_e = np.einsum("tij,tj->ti", rot, c.apply(clean))
        psi = np.degrees(np.arctan2(m_e[:, 0], m_e[:, 1]))
        return float(np.std(psi))

    hard_only = cal.fit_hard_iron_aided(raw, up, strength, float(EARTH_FIELD_UT[2]))
    # weighed as the online cells would be: 100 cells' worth of samples against the prior
    soft = cal.fit_hard_iron_aided(raw, up, strength, float(EARTH_FIELD_UT[2]),
                                   weights=np.full(n, 100 / n), soft_sigma=0.01)
    np.testing.assert_array_equal(hard_only.soft_iron, np.eye(3))
    assert heading_wander(hard_only) > 0.4
    assert heading_wander(soft) < 0.35 * heading_wander(hard_only), heading_wander(soft)
    assert soft.residual_pct < hard_only.residual_pct
    # what the turn shows, and a heading is made of: the distortion's anisotropy in the ring's
    # plane (its overall scale there is the field strength's), a third of it left at most
    left = soft.soft_iron @ distortion
    assert abs(left[0, 0] - left[1, 1]) < abs(distortion[0, 0] - distortion[1, 1]) / 3
    assert abs(left[0, 1]) < abs(distortion[0, 1]) / 3
    with pytest.raises(cal.CalibrationError, match="one per sample"):
        cal.fit_hard_iron_aided(raw, up, strength, float(EARTH_FIELD_UT[2]),
                                weights=np.ones(5))
