"""The accelerometer's bias, scale and axes from still poses on every side (fusion/acccal.py):
recovered from the six sides and twelve edges, refused (saying why) where a side is missing or a
pose moved, and the poses found in a stream: a turn's first samples kept out, a sensor lying
still for long one pose."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from suitlink.fusion.acccal import (
    AccCalibration,
    AccCalParams,
    OnlineAccCal,
    Turn,
    fit_accelerometer,
    fit_gyro_turns,
)
from suitlink.fusion.calibration import CalibrationError
from suitlink.fusion.ekf import GRAVITY_M_S2 as G
from suitlink.fusion.gyrocal import GyroCalibration
from suitlink.fusion.quaternion import (
    conj,
    from_axis_angle,
    from_rotvec,
    mul,
    rotate_inverse,
    to_matrix,
    to_rotvec,
)
from suitlink.fusion.skeleton import slerp

SIDES = np.array([[0, 0, 1], [1, 0, 0], [0, 0, -1], [-1, 0, 0], [0, 1, 0], [0, -1, 0.0]])
EDGES = np.array([[a, b, 0] for a in (1, -1) for b in (1, -1)] +
                 [[a, 0, b] for a in (1, -1) for b in (1, -1)] +
                 [[0, a, b] for a in (1, -1) for b in (1, -1)], np.float64) / np.sqrt(2)


def _part(seed: int, scale: float = 0.005, axes_rad: float = np.radians(0.3),
          bias: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """A part's distortion D (scale and misalignment) and bias b: it reads D (f + b)."""
    rng = np.random.default_rng(seed)
    d = np.eye(3) + np.diag(rng.normal(0, scale, 3))
    off = rng.normal(0, axes_rad, (3, 3))
    np.fill_diagonal(off, 0.0)
    return d + off, rng.normal(0, bias, 3)


def _readings(d: np.ndarray, b: np.ndarray, ups: np.ndarray, turn: np.ndarray,
              noise: float, seed: int) -> np.ndarray:
    """Still readings with the part's up (its own axes) at ``ups`` turned by ``turn`` (the
    sensor's placing in its case), each the mean of a pose with ``noise`` left in it."""
    rng = np.random.default_rng(seed)
    f = G * ups @ to_matrix(turn).T
    return (f + b) @ d.T + rng.normal(0, noise, f.shape)


def _symmetric_inverse(d: np.ndarray) -> np.ndarray:
    m = np.linalg.inv(d)
    return (m + m.T) / 2  # the antisymmetric part is a rotation, which the fit cannot see


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 0.3), st.floats(0.0, 0.02))
def test_sides_and_edges_give_the_bias_and_matrix(seed: int, bias: float, scale: float) -> None:
    d, b = _part(seed, scale=scale, bias=bias)
    turn = from_rotvec(np.random.default_rng(seed + 1).normal(0, 0.3, 3))
    cal = fit_accelerometer(_readings(d, b, np.vstack([SIDES, EDGES]), turn, 0.0015, seed))
    assert np.abs(cal.bias_m_s2 - d @ b).max() < 0.003
    assert np.abs(cal.matrix - _symmetric_inverse(d)).max() < 5e-4
    assert cal.residual_m_s2 < 0.003 and cal.poses == 18
    assert cal.sigma_m_s2 < 0.003  # and it says it knows the bias that well


def test_six_sides_give_the_bias_the_edges_the_axes() -> None:
    d, b = _part(3, axes_rad=np.radians(0.5))
    turn = np.array([1.0, 0.0, 0.0, 0.0])
    six = fit_accelerometer(_readings(d, b, SIDES, turn, 0.0, 3))
    assert np.abs(six.bias_m_s2 - d @ b).max() < 0.002
    # the sides alone leave the off-diagonal terms at the prior (the identity): first order,
    # gravity along an axis does not see them
    truth = _symmetric_inverse(d)
    assert np.abs(six.matrix[0, 1]) < 0.2 * np.abs(truth[0, 1])
    both = fit_accelerometer(_readings(d, b, np.vstack([SIDES, EDGES]), turn, 0.0, 3))
    assert abs(both.matrix[0, 1] - truth[0, 1]) < 0.1 * abs(truth[0, 1])


def test_a_missing_side_is_named() -> None:
    d, b = _part(5)
    readings = _readings(d, b, SIDES[[0, 1, 2, 3, 4]], np.array([1.0, 0, 0, 0]), 0.0, 5)
    with pytest.raises(CalibrationError, match="−y axis pointing up"):
        fit_accelerometer(readings)
    with pytest.raises(CalibrationError, match=r"\(K, 3\)"):
        fit_accelerometer(np.zeros((4, 2)))
    with pytest.raises(CalibrationError, match="NaN"):
        fit_accelerometer(np.full((6, 3), np.nan))


def test_a_pose_taken_while_moving_is_refused() -> None:
    d, b = _part(7)
    readings = _readings(d, b, np.vstack([SIDES, EDGES]), np.array([1.0, 0, 0, 0]), 0.0, 7)
    readings[4] *= 1.02  # 0.2 m/s² of the sensor's own acceleration in one pose
    with pytest.raises(CalibrationError, match="taken while moving"):
        fit_accelerometer(readings)


def test_a_bias_beyond_a_part_is_not_a_calibration() -> None:
    d, _ = _part(9)
    readings = _readings(d, np.array([1.5, 0.0, 0.0]), np.vstack([SIDES, EDGES]),
                         np.array([1.0, 0, 0, 0]), 0.0, 9)
    with pytest.raises(CalibrationError, match="not a calibration"):
        fit_accelerometer(readings, AccCalParams(prior_bias_m_s2=5.0))


def _stream(ups: np.ndarray, d: np.ndarray, b: np.ndarray, hold: int, turn: int,
            early: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) readings and (T,) rates of one sensor held still at each of ``ups`` for ``hold``
    samples, turned to the next (or picked up, after the last) over ``turn`` samples; with
    ``early``, each turn's first ``early`` samples already accelerate the sensor (0.5 m/s²)
    while its rate reads zero."""
    acc, rate = [], []
    for up in ups:
        still = (G * up + b) @ d.T
        acc += [still] * hold + [still + 0.5] * early + [np.zeros(3)] * turn
        rate += [0.0] * (hold + early) + [2.0] * turn
    return np.array(acc), np.array(rate)


def test_the_stream_gives_the_poses_and_the_fit() -> None:
    d, b = _part(11)
    acc, rate = _stream(np.vstack([SIDES, EDGES]), d, b, hold=200, turn=100, early=10)
    cal = OnlineAccCal(1, 100.0)
    fitted = []
    for a, r in zip(acc, rate, strict=True):
        cal.feed(a[None], np.array([[r, 0.0, 0.0]]), np.array([True]), 0.01)
        fitted += cal.update()
    st_ = cal.state[0]
    assert len(st_.poses) == 18 and cal.missing(0) == []
    assert fitted and st_.source == "fit"
    # the turns' first samples (0.1 s, inside the 0.2 s guard) never reached a pose: every
    # pose is its still reading to the digit, so the fit is the truth
    assert np.abs(st_.calibration.bias_m_s2 - d @ b).max() < 1e-6
    # calibrated, a still reading is g long on any side (its direction up to the rotation the
    # fit cannot see, which the body calibration takes up)
    tilted = (G * np.array([0.6, -0.48, 0.64]) + b) @ d.T
    assert abs(np.linalg.norm(cal.apply(tilted[None])[0]) - G) < 1e-5
    assert abs(np.linalg.norm(tilted) - G) > 0.01


def test_a_long_stillness_is_one_pose_and_a_moving_one_none() -> None:
    cal = OnlineAccCal(2, 100.0)
    rng = np.random.default_rng(0)
    for k in range(3000):  # 30 s: sensor 0 still, sensor 1 still by its rate but shaken
        acc = np.array([[0.0, 0.0, G], [0.0, 0.0, G + 0.3 * np.sin(k / 3)]])
        cal.feed(acc + rng.normal(0, 0.01, (2, 3)), np.zeros((2, 3)), np.ones(2, bool), 0.01)
    assert len(cal.state[0].poses) == 1  # every 3 s a pose, each replacing the one before
    assert len(cal.state[1].poses) == 0
    assert cal.missing(0) == ["+x", "−x", "+y", "−y", "−z"]
    assert cal.update() == []  # a sensor upright only is never fitted


def test_a_fit_knowing_less_does_not_replace_the_one_in_use() -> None:
    d, b = _part(13)
    many = fit_accelerometer(_readings(d, b, np.vstack([SIDES, EDGES]),
                                       np.array([1.0, 0, 0, 0]), 0.0015, 1))
    cal = OnlineAccCal(1, 100.0)
    cal.load(0, many)
    acc, rate = _stream(SIDES, d, b, hold=150, turn=50)  # six sides: the bias less well known
    for a, r in zip(acc, rate, strict=True):
        cal.feed(a[None], np.array([[r, 0.0, 0.0]]), np.array([True]), 0.01)
        assert cal.update() == []
    assert cal.state[0].source == "file" and "less well known" in cal.state[0].refused


def _turns(g_true: np.ndarray, bias: np.ndarray, ups: np.ndarray, rate_hz: float = 100.0,
           seconds: float = 1.0) -> list[Turn]:
    """A sensor tipped from each of ``ups`` (its up, in its own axes) to the next, each turn a
    smoothstep over ``seconds``, its gyroscope reading ``G⁻¹ ω + bias`` (the rate over the
    interval that ends at each sample) and its accelerometer gravity exactly."""
    unit = ups / np.linalg.norm(ups, axis=1, keepdims=True)
    z = np.array([0.0, 0.0, 1.0])
    q = [np.array([1.0, 0.0, 0.0, 0.0])]
    for u in unit[1:]:  # each position the least tip from the one before that brings u up
        now = rotate_inverse(conj(q[-1]), u)
        axis = np.cross(now, z)
        sin = np.linalg.norm(axis)
        tip = from_axis_angle(axis / sin if sin > 1e-9 else np.array([1.0, 0, 0]),
                              np.arctan2(sin, now @ z))
        q.append(mul(tip, q[-1]))
    n = round(seconds * rate_hz)
    d = np.linalg.inv(g_true)
    out = []
    for k in range(len(q) - 1):
        w = np.linspace(0, 1, n + 1)
        path = slerp(q[k], q[k + 1], w * w * (3 - 2 * w))
        omega = to_rotvec(mul(conj(path[:-1]), path[1:])) * rate_hz  # body frame, sample k
        out.append(Turn(G * unit[k], bias, G * unit[k + 1], bias, omega @ d.T + bias))
    return out


def test_the_turns_between_poses_give_the_gyroscopes_scale_and_axes() -> None:
    rng = np.random.default_rng(4)
    g_true = np.eye(3) + rng.normal(0, 0.006, (3, 3))  # scale and axes, a few tenths of a %
    turns = _turns(g_true, np.radians([0.4, -0.3, 0.2]), np.vstack([SIDES, EDGES, SIDES[:1]]))
    ideal = AccCalibration(np.zeros(3), np.eye(3), 0.0, 0.001, 18)
    fit = fit_gyro_turns([turns], [ideal], 0.01)[0]
    assert isinstance(fit, GyroCalibration)
    assert np.abs(fit.matrix - g_true).max() < 3e-4  # from errors of about 1 %
    assert np.abs(g_true - np.eye(3)).max() > 0.005
    assert fit.sigma_max < 1e-3 and fit.windows == 18
    # too few turns, and a turn whose end pose is off by a degree, are refused by name
    few = fit_gyro_turns([turns[:8]], [ideal], 0.01)[0]
    assert isinstance(few, CalibrationError) and "8 turns" in str(few)
    bad = list(turns)
    moved = np.array([np.sin(0.02), 0.0, np.cos(0.02)]) * G
    bad[5] = Turn(bad[5].acc_from, bad[5].gyr_from, moved, bad[5].gyr_to, bad[5].rates)
    off = fit_gyro_turns([bad], [ideal], 0.01)[0]
    assert isinstance(off, CalibrationError) and "RMS off the poses" in str(off)
