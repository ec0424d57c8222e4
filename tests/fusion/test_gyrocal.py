"""The gyroscope's scale and misalignment, fitted from a calibrated field as the sensor turns
(fusion/gyrocal.py): recovered where the motion excites them, left at the identity where it does
not, never fitted across a gap, and a fit replaces the one in use only if it knows more."""

from __future__ import annotations

import numpy as np
import pytest

from suitlink.fusion.calibration import CalibrationError, MagCalibration
from suitlink.fusion.gyrocal import GyroCalParams, OnlineGyroCal, fit_gyro
from suitlink.fusion.quaternion import from_rotvec, mul, normalize, rotate_inverse

RATE = 100.0
FIELD = np.array([0.0, 20.7, -44.4])  # µT, east-north-up: 49 µT at a dip of 65°


def _turning(seconds: float, seed: int, axes: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """A sensor turning about every axis (sums of sines up to ~300 °/s; ``axes`` (3,) weights
    them), as the magcal routine does: true rates (T, 3), the rate over the interval ending at
    each sample, and the field seen in the sensor's frame (T, 3) at each sample."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * RATE)) / RATE
    w = np.zeros((t.size, 3))
    for j in range(3):
        for f, a, ph in zip(rng.uniform(0.2, 1.5, 3), rng.uniform(0.5, 2.0, 3),
                            rng.uniform(0, 2 * np.pi, 3), strict=True):
            w[:, j] += a * np.sin(2 * np.pi * f * t + ph)
    if axes is not None:
        w *= axes
    q = np.empty((t.size, 4))
    q[0] = [1.0, 0.0, 0.0, 0.0]
    for k in range(1, t.size):  # sample k carries the rotation from k−1 to k
        q[k] = normalize(mul(q[k - 1], from_rotvec(w[k] / RATE)))
    field = rotate_inverse(q, np.broadcast_to(FIELD, (t.size, 3)))
    return w, field


def _distortion(seed: int, size: float = 0.01) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.eye(3) + rng.normal(0, size, (3, 3))


def test_scale_and_misalignment_are_recovered_from_a_turning_sensor() -> None:
    w, field = _turning(20.0, seed=1)
    d = _distortion(2, 0.005)  # half a percent per entry, as the emulator's parts
    raw = w @ d.T  # what the gyroscope reads (bias removed)
    truth = np.linalg.inv(d)
    exact = fit_gyro(field, raw, 1 / RATE)  # a noise-free field: only the discretisation
    assert np.abs(exact.matrix - truth).max() < 2e-4
    noisy = field + np.random.default_rng(3).normal(0, 0.3, field.shape)  # 0.3 µT per sample
    cal = fit_gyro(noisy, raw, 1 / RATE)
    rms = float(np.sqrt(np.mean((cal.matrix - truth) ** 2)))
    # less than a third of the error left, and within the fit's own uncertainty
    assert rms < 0.33 * np.sqrt(np.mean((truth - np.eye(3)) ** 2)), (cal.matrix, truth)
    assert np.abs(cal.matrix - truth).max() < 4 * cal.sigma_max
    assert cal.windows > 300 and cal.turned_rad > 8 * np.pi


def test_a_direction_the_motion_did_not_excite_stays_at_the_identity() -> None:
    # turning about z only: the rows of G acting on x and y rates are not observed
    w, field = _turning(20.0, seed=4, axes=np.array([0.0, 0.0, 1.0]))
    d = _distortion(5)
    cal = fit_gyro(field, w @ d.T, 1 / RATE)
    prior = GyroCalParams().prior_sigma
    assert cal.sigma[:, 0].min() > 0.9 * prior and cal.sigma[:, 1].min() > 0.9 * prior
    assert np.abs(cal.matrix[:, :2] - np.eye(3)[:, :2]).max() < 1e-3
    assert cal.sigma[:, 2].max() < 0.2 * prior  # the z column is


def test_a_sensor_that_barely_turned_is_refused() -> None:
    w, field = _turning(20.0, seed=6)
    with pytest.raises(CalibrationError, match="turned"):
        fit_gyro(field, 0.01 * w, 1 / RATE)


def test_samples_marked_unusable_never_enter_a_window() -> None:
    w, field = _turning(20.0, seed=7)
    d = _distortion(8)
    raw = w @ d.T
    spoilt = raw.copy()
    bad = np.zeros(len(raw), bool)
    bad[500:540] = True
    spoilt[bad] = 30.0  # a clipped burst the status bit marked
    clean = fit_gyro(field, raw, 1 / RATE)
    fitted = fit_gyro(field, spoilt, 1 / RATE, usable=~bad)
    np.testing.assert_allclose(fitted.matrix, clean.matrix, atol=2e-4)
    assert fitted.windows < clean.windows
    with pytest.raises(ValueError, match="dt_s"):
        fit_gyro(field, raw, 0.0)


def test_the_online_fit_uses_the_new_field_calibration_and_keeps_the_better_one() -> None:
    n = 2
    w, field = _turning(20.0, seed=9)
    d = [_distortion(10), _distortion(11)]
    hard = np.array([3.0, -2.0, 1.0])
    cal = MagCalibration(hard, np.eye(3), 49.0, 0.5, 0.9)
    gc = OnlineGyroCal(n, RATE, GyroCalParams(buffer_s=20.0))
    for k in range(len(w)):
        raw = np.stack([d[0] @ w[k], d[1] @ w[k]])
        gc.feed(np.stack([field[k] + hard] * n), raw, np.array([True, k % 50 != 0]))
    assert gc.refit(0, cal) and gc.refit(1, cal)
    np.testing.assert_allclose(gc.matrix[0], np.linalg.inv(d[0]), atol=1e-3)
    np.testing.assert_allclose(gc.apply(np.stack([d[0] @ w[5], d[1] @ w[5]]))[0], w[5],
                               atol=2e-3 * np.linalg.norm(w[5]))
    # a later fit from a few still seconds knows less: the routine's stays
    for _ in range(int(2 * RATE)):
        gc.feed(np.stack([field[-1] + hard] * n), np.zeros((n, 3)), np.ones(n, bool))
    before = gc.matrix[0].copy()
    gc.set_rate(2 * RATE)  # a new rate empties the buffer: nothing to fit
    assert not gc.refit(0, cal) and "no window" in gc.state[0].refused
    np.testing.assert_array_equal(gc.matrix[0], before)
    gc.load(1, np.eye(3) * 1.01, 0.004)
    assert gc.state[1].source == "file"
    np.testing.assert_allclose(gc.inverse[1] @ gc.matrix[1], np.eye(3), atol=1e-12)
    with pytest.raises(ValueError, match="sigma_max"):
        gc.load(1, np.eye(3), 0.5)  # wider than the prior: no fit gives that


def test_a_fit_that_knows_less_does_not_replace_the_one_in_use() -> None:
    w, field = _turning(20.0, seed=12)
    d = _distortion(13)
    cal = MagCalibration(np.zeros(3), np.eye(3), 49.0, 0.5, 0.9)
    gc = OnlineGyroCal(1, RATE)
    for k in range(len(w)):
        gc.feed(field[k:k + 1], (d @ w[k])[None], np.ones(1, bool))
    assert gc.refit(0, cal)
    good = gc.state[0].calibration
    # the buffer (20 s) now holds only turning about one axis
    w2, field2 = _turning(20.0, seed=14, axes=np.array([0.0, 0.0, 1.0]))
    for k in range(len(w2)):
        gc.feed(field2[k:k + 1], (d @ w2[k])[None], np.ones(1, bool))
    assert not gc.refit(0, cal)
    assert "less well known" in gc.state[0].refused and gc.state[0].calibration is good
    # a matrix from the file keeps its fit's σ: the next routine's fit, knowing more, replaces it
    gc.load(0, np.eye(3), good.sigma_max * 1.5)
    for k in range(len(w)):
        gc.feed(field[k:k + 1], (d @ w[k])[None], np.ones(1, bool))
    assert gc.refit(0, cal) and gc.state[0].source == "fit"


def test_an_update_with_newer_samples_is_the_fit_on_all_of_them() -> None:
    """OnlineGyroCal.update: the fit in use as the prior, only the samples since it as data —
    the result agrees with one fit on all the samples (to the noise estimate's difference), is
    better known than either part, and a second update with nothing new changes nothing."""
    w, field = _turning(20.0, seed=8)
    d = _distortion(9, 0.005)
    raw = w @ d.T
    noisy = field + np.random.default_rng(10).normal(0, 0.3, field.shape)
    mag = MagCalibration(np.zeros(3), np.eye(3), 48.0, 0.0, 1.0)  # the field as measured
    gc = OnlineGyroCal(1, RATE, GyroCalParams(buffer_s=20.0))
    half = len(w) // 2
    for k in range(half):
        gc.feed(noisy[k][None], raw[k][None], np.ones(1, bool))
    assert gc.refit(0, mag)
    first = gc.state[0].calibration
    for k in range(half, len(w)):
        gc.feed(noisy[k][None], raw[k][None], np.ones(1, bool))
    assert gc.update(0, mag)
    updated = gc.state[0].calibration
    whole = fit_gyro(noisy, raw, 1 / RATE)
    assert first is not None and updated is not None
    assert updated.sigma_max < first.sigma_max and updated.windows > first.windows
    assert np.abs(updated.matrix - whole.matrix).max() < 0.5 * whole.sigma_max
    assert not gc.update(0, mag) and gc.state[0].calibration is updated
