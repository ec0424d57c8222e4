"""The seed paper's Euler EKF: right near level, wrong near pitch ±90° where the main filter is not.

The three paths (20°, +100°, −100° of pitch while turning) run as three sensors of one filter,
once for each filter: one vectorised pass instead of six."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from suitlink.fusion.metrics import orientation_errors
from suitlink.fusion.offline import fuse
from suitlink.fusion.quaternion import from_axis_angle
from suitlink.fusion.synthetic import imu_from_rates, rates_from_orientations

pytestmark = pytest.mark.xdist_group("euler6")  # shared fixtures: computed once, on one worker

DT = 0.01


def path(pitch_deg: float, seconds: float = 12.0, rate: float = 0.5) -> np.ndarray:
    """Pitch up to ``pitch_deg`` in 5 s, then turn about earth-up at 0.5 rad/s while held there."""
    t = np.arange(int(seconds / DT)) * DT
    pitch = np.radians(pitch_deg) * np.clip(t / 5.0, 0, 1)
    yaw = rate * np.clip(t - 5.0, 0, None)
    return np.stack([
        np.cos(yaw / 2) * np.cos(pitch / 2), -np.sin(yaw / 2) * np.sin(pitch / 2),
        np.cos(yaw / 2) * np.sin(pitch / 2), np.sin(yaw / 2) * np.cos(pitch / 2)], axis=1)


PITCHES = (20.0, 100.0, -100.0)


@functools.cache
def errors(name: str, rate: float = 2.0) -> dict[float, np.ndarray]:
    """Per path of PITCHES: the orientation error (degrees) over time of filter ``name``."""
    traces = []
    for seed, pitch in enumerate(PITCHES):
        q = path(pitch, rate=rate)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        traces.append(imu_from_rates(rates_from_orientations(q, DT), DT, q[0], gyr_noise=0.005,
                                     acc_noise=0.03, mag_noise=0.3, seed=seed))
    stack = [np.stack([getattr(t, k) for t in traces], axis=1)
             for k in ("gyr_rad_s", "acc_m_s2", "mag_ut", "q_true")]
    est = fuse(stack[0], stack[1], stack[2], 1 / DT, name)  # type: ignore[arg-type]
    err = np.degrees(orientation_errors(est, stack[3])[0])
    return {p: err[:, i] for i, p in enumerate(PITCHES)}


def test_path_is_what_it_says() -> None:
    q = path(60.0)
    from suitlink.fusion.euler import quat_to_euler

    e = np.degrees(quat_to_euler(q / np.linalg.norm(q, axis=1, keepdims=True)))
    assert abs(e[-1, 1] - 60.0) < 1e-6 and abs(e[-1, 0]) < 1e-6
    assert np.allclose(q[0], from_axis_angle([1, 0, 0], 0.0))


def test_both_filters_are_right_near_level() -> None:
    assert errors("euler6")[20.0].max() < 5.0
    assert errors("ekf")[20.0].max() < 3.0


@pytest.mark.parametrize("pitch", [100.0, -100.0])
def test_euler6_fails_through_vertical_and_the_ekf_does_not(pitch: float) -> None:
    # Pitching through ±90° while turning: the Euler angles jump (roll and yaw by 180°) and the
    # body rates are no Euler rates there; the paper's filter loses the orientation.
    e6 = errors("euler6")[pitch]
    ekf = errors("ekf")[pitch]
    assert e6.max() > 15.0
    assert ekf.max() < 3.0
