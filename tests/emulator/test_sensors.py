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
    # gyroscope: integrating the reading carries the true orientation to the next frame
    w = s.counts[:, 3:6] * gyr_lsb
    nxt = qt.mul(s.q_sensor, qt.from_rotvec(w / 200.0))
    err = np.degrees(qt.angle_between(nxt, suit.sample(k + 1).q_sensor))
    assert err.max() < 0.01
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
