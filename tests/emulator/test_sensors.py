"""The sensor model against the motion it reads: ideal sensors give back the truth."""

from __future__ import annotations

import numpy as np

from suitlink.emulator.motion import build_script, move
from suitlink.emulator.sensors import Ranges, SensorErrors, Site, Suit
from suitlink.fusion import quaternion as qt
from suitlink.fusion.ekf import GRAVITY_M_S2


def test_ideal_sensors_read_the_truth() -> None:
    clip = move("walk", 4.0, 200.0)
    suit = Suit(clip, seed=2, errors=SensorErrors.ideal())
    _, gyr_lsb, mag_lsb = suit.ranges.lsb
    k = 300
    s = suit.sample(k)
    # gyroscope: sample k is the rate over the interval that ends at frame k, so integrating it
    # from frame k−1 gives frame k (and not frame k+1: the reading is not one sample early)
    w = s.counts[:, 3:6] * gyr_lsb
    prev = suit.sample(k - 1).q_sensor
    reached = qt.mul(prev, qt.from_rotvec(w / 200.0))
    assert np.degrees(qt.angle_between(reached, s.q_sensor)).max() < 0.01
    ahead = qt.mul(s.q_sensor, qt.from_rotvec(w / 200.0))
    assert np.degrees(qt.angle_between(ahead, s.q_sensor)).max() > 0.1  # the motion is real
    # magnetometer: the site's field seen from the sensor
    mag = s.counts[:, 6:9] * mag_lsb
    np.testing.assert_allclose(mag, qt.rotate_inverse(s.q_sensor, Site().field_enu()), atol=mag_lsb)


def test_accelerometer_is_gravity_at_rest_and_more_when_moving() -> None:
    suit = Suit(build_script("npose:2,squat:4", 100.0), seed=3, errors=SensorErrors.ideal())
    acc_lsb = suit.ranges.lsb[0]
    still = suit.sample(50)
    np.testing.assert_allclose(np.linalg.norm(still.counts[:, :3] * acc_lsb, axis=1),
                               GRAVITY_M_S2, atol=0.01)
    up = qt.rotate_inverse(still.q_sensor, [0, 0, 1.0])
    np.testing.assert_allclose(still.counts[:, :3] * acc_lsb / GRAVITY_M_S2, up, atol=0.002)
    norms = [np.linalg.norm(suit.sample(k).counts[:, :3] * acc_lsb, axis=1) for k in range(200, 600)]
    assert np.ptp(np.array(norms)) > 1.0  # the squat accelerates the segments


def test_sensors_are_mounted_off_axis() -> None:
    suit = Suit(move("npose", 1.0, 100.0), seed=4)
    angles = np.degrees(qt.angle_between(suit.mount, np.array([1.0, 0, 0, 0])))
    assert angles.max() > 5 and angles.max() <= 30.0 + 1e-9


def test_errors_are_seeded_and_reproducible() -> None:
    clip = move("idle", 2.0, 100.0)
    a = [Suit(clip, seed=9).sample(k).counts for k in range(20)]
    b = [Suit(clip, seed=9).sample(k).counts for k in range(20)]
    c = [Suit(clip, seed=10).sample(k).counts for k in range(20)]
    np.testing.assert_array_equal(np.array(a), np.array(b))
    assert not np.array_equal(np.array(a), np.array(c))


def test_saturation_is_flagged_at_the_full_scale() -> None:
    clip = move("turn", 4.0, 100.0)  # up to about 8 rad/s at the pelvis
    suit = Suit(clip, seed=1, errors=SensorErrors.ideal(), ranges=Ranges(gyr_dps=250))
    hits = [suit.sample(k) for k in range(400)]
    sat = np.array([h.saturated for h in hits])
    counts = np.array([h.counts for h in hits])
    assert sat.any()
    assert np.abs(counts[sat][:, 3:6]).max() >= 32767


def test_marker_jitter_does_not_become_acceleration() -> None:
    # A still body whose recorded positions jitter by a millimetre (as optical capture does):
    # the accelerometer must still read about 1 g, not the jitter's second difference.
    clip = move("npose", 3.0, 100.0)
    rng = np.random.default_rng(0)
    noisy = type(clip)(clip.rate_hz, clip.q, clip.root_m + rng.normal(0, 0.001, clip.root_m.shape))
    suit = Suit(noisy, seed=1, errors=SensorErrors.ideal())
    norms = np.linalg.norm(suit.force, axis=-1)
    # unsmoothed, the second difference of 1 mm jitter at 100 Hz has σ ≈ 24 m/s²
    assert np.std(norms - GRAVITY_M_S2) < 1.0 and np.abs(norms - GRAVITY_M_S2).max() < 3.0


def _integrated_error(suit: Suit, ks: range) -> float:
    """Largest angle (degrees) between frame k and frame k−1 carried by gyro sample k."""
    _, gyr_lsb, _ = suit.ranges.lsb
    worst = 0.0
    prev = suit.sample(ks.start - 1).q_sensor
    for k in ks:
        s = suit.sample(k)
        reached = qt.mul(prev, qt.from_rotvec(s.counts[:, 3:6] * gyr_lsb * suit.dt_s))
        worst = max(worst, float(np.degrees(qt.angle_between(reached, s.q_sensor)).max()))
        prev = s.q_sensor
    return worst


def test_a_procedural_loop_is_seen_by_the_gyroscope() -> None:
    # across the end of a looping clip the gyro reads the real step into the next loop
    clip = move("walk", 3.0, 100.0)
    suit = Suit(clip, seed=1, errors=SensorErrors.ideal())
    n = clip.frames
    assert _integrated_error(suit, range(n - 5, n + 5)) < 0.05


def test_a_recorded_take_ends_and_the_subject_stands_still() -> None:
    from suitlink.emulator.bvh import JointMap, bvh_motion, parse_bvh
    from support.data import cmu_bvh

    path = cmu_bvh()
    clip = bvh_motion(parse_bvh(path.read_text(), str(path)), JointMap.cmu(), 100.0)
    assert not clip.loops
    suit = Suit(clip, seed=1, errors=SensorErrors.ideal())
    n = clip.frames
    last = suit.sample(n - 1)
    for k in (n, n + 1, n + 250):  # after the end: the last frame, held, and nothing turns
        s = suit.sample(k)
        np.testing.assert_allclose(s.q_segment, last.q_segment)
        assert np.abs(s.counts[:, 3:6]).max() <= 1
        acc = s.counts[:, 0:3] * suit.ranges.lsb[0]
        np.testing.assert_allclose(np.linalg.norm(acc, axis=1), GRAVITY_M_S2, atol=0.02)
    assert _integrated_error(suit, range(n - 20, n + 20)) < 0.05


def test_another_session_moves_the_accelerometer_biases_only() -> None:
    clip = move("npose", 1.0, 100.0)
    day1, day2 = Suit(clip, seed=4), Suit(clip, seed=4, session=1)
    assert np.array_equal(day1.gyr_bias, day2.gyr_bias)
    assert np.array_equal(day1.mount, day2.mount) and np.array_equal(day1.hard_iron, day2.hard_iron)
    moved = day2.acc_bias - day1.acc_bias
    assert 0.003 < np.std(moved) < 0.03  # acc_bias_session_sigma, 0.01 m/s²
    no_drift = SensorErrors(acc_bias_session_sigma=0.0)
    assert np.array_equal(Suit(clip, seed=4, errors=no_drift).acc_bias,
                          Suit(clip, seed=4, session=1, errors=no_drift).acc_bias)


def test_one_kinds_axes_made_ideal_leave_every_other_draw_alone() -> None:
    """The diagnostic factors (``acc_distortion``, ``gyr_distortion``, ``mag_distortion``)
    scale that kind's scale and misalignment errors after the draw: 0 makes its matrix the
    identity, 0.5 halves its departure from it, and the other kinds, the biases, the iron and
    the mounts stay the suit's."""
    clip = move("npose", 1.0, 100.0)
    base = Suit(clip, seed=9)
    for k, name in enumerate(("acc_distortion", "gyr_distortion", "mag_distortion")):
        for factor in (0.0, 0.5):
            other = Suit(clip, seed=9, errors=SensorErrors(**{name: factor}))
            expect = np.eye(3) + factor * (base.distortion[:, k] - np.eye(3))
            np.testing.assert_allclose(other.distortion[:, k], expect, atol=1e-15)
            rest = [j for j in range(3) if j != k]
            assert np.array_equal(other.distortion[:, rest], base.distortion[:, rest])
            for attr in ("mount", "gyr_bias", "acc_bias", "hard_iron"):
                assert np.array_equal(getattr(other, attr), getattr(base, attr)), attr
    assert np.abs(base.distortion - np.eye(3)).max() > 1e-3  # the model has errors to remove
