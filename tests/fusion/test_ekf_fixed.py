"""The integer twin: bit-exact vectors, determinism, and agreement with the float filter."""

from __future__ import annotations

import numpy as np
import pytest

from suitlink.fusion import quaternion as qt
from suitlink.fusion.ekf import Ekf
from suitlink.fusion.ekf_fixed import EkfFixed, SensorScales
from suitlink.fusion.metrics import orientation_errors
from suitlink.fusion.offline import fuse, quantise
from suitlink.fusion.synthetic import imu_from_rates
from suitlink.fusion.vectors import build_vectors, check_vector, load_vectors

SHIPPED = load_vectors()
SCENARIOS = SHIPPED["scenarios"]


def test_shipped_vectors_are_the_generator_output() -> None:
    assert build_vectors() == SHIPPED, (
        "fusion/vectors/ekf-v1/vectors.json is stale: run python -m suitlink.fusion.vectors")


@pytest.mark.parametrize("scenario", SCENARIOS, ids=[s["name"] for s in SCENARIOS])
def test_twin_reproduces_the_vectors_bit_for_bit(scenario: dict) -> None:
    assert check_vector(scenario, SHIPPED["coefficients"]) == []


def test_vectors_exercise_rest_and_disturbance() -> None:
    by_name = {s["name"]: s for s in SCENARIOS}
    bias = by_name["rest_bias"]["steps"][-1]["out"]["bias"]
    assert max(abs(b) for b in bias) > 0.005 * 2**25  # the rest detector learned the bias
    assert by_name["six_axis"]["steps"][0]["in"]["mag"] is None


def test_check_vector_finds_a_flipped_bit() -> None:
    s = SCENARIOS[0]
    steps = [dict(st) for st in s["steps"]]
    out = dict(steps[5]["out"])
    out["q"] = [out["q"][0] ^ 1, *out["q"][1:]]
    steps[5] = dict(steps[5], out=out)
    problems = check_vector(dict(s, steps=steps))
    assert problems and "step 5: q" in problems[0]


def test_state_words_are_int32() -> None:
    for s in SCENARIOS:
        for st in s["steps"]:
            for words in st["out"].values():
                assert all(-(2**31) <= w < 2**31 for w in words)


def wobble(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    f = rng.uniform(0.1, 0.8, 3)
    return np.stack([1.5 * np.sin(2 * np.pi * f[i] * t + i) for i in range(3)], axis=1)


def test_float_and_fixed_agree_and_track_the_truth() -> None:
    # Three sensors of one filter pair, on the same counts; and the twin against the truth.
    sc = SensorScales()
    rng = np.random.default_rng(4)
    n = 2000
    traces = [imu_from_rates(wobble(n, s), 0.01, qt.normalize(rng.standard_normal(4)),
                             gyr_noise=0.01, gyr_bias=rng.normal(0, 0.01, 3), acc_noise=0.05,
                             mag_noise=0.5, seed=s) for s in range(3)]
    # the float filter sees exactly the values the counts stand for
    gyr = np.stack([quantise(t.gyr_rad_s, np.radians(sc.gyr_lsb_dps)) for t in traces], 1)
    acc = np.stack([quantise(t.acc_m_s2, sc.acc_lsb_g * 9.80665) for t in traces], 1)
    mag = np.stack([quantise(t.mag_ut, sc.mag_lsb_ut) for t in traces], 1)
    fl, fx = Ekf(3), EkfFixed(3, scales=sc)
    worst = 0.0
    q_fixed = np.empty((n, 3, 4))
    for k in range(n):
        qf = fl.step(gyr[k] * np.radians(sc.gyr_lsb_dps), acc[k] * sc.acc_lsb_g * 9.80665,
                     mag[k] * sc.mag_lsb_ut, 0.01)
        fx.step(gyr[k], acc[k], mag[k], 10_000)
        q_fixed[k] = fx.quaternion()
        worst = max(worst, float(np.degrees(qt.angle_between(qf, q_fixed[k])).max()))
    assert worst < 0.1
    truth = np.stack([t.q_true for t in traces], 1)
    _, _, incl = orientation_errors(q_fixed, truth)
    incl_rmse = np.degrees(np.sqrt(np.mean(incl[500:] ** 2, axis=0)))
    assert incl_rmse.max() < 2.0, incl_rmse  # with a gyro bias of 0.01 rad/s σ to learn


def test_offline_fuse_runs_the_twin() -> None:
    tr = imu_from_rates(wobble(600, 9), 0.01, gyr_noise=0.01, acc_noise=0.05, mag_noise=0.5)
    q = fuse(tr.gyr_rad_s, tr.acc_m_s2, tr.mag_ut, 100.0, "ekf-fixed")
    assert q.shape == (600, 4) and np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    _, _, incl = orientation_errors(q, tr.q_true)
    assert np.degrees(incl[200:]).max() < 5.0


def test_twin_is_deterministic_and_restorable() -> None:
    tr = imu_from_rates(wobble(300, 2), 0.01, gyr_noise=0.01, acc_noise=0.05, mag_noise=0.5)
    sc = SensorScales()
    g = quantise(tr.gyr_rad_s, np.radians(sc.gyr_lsb_dps))
    a = quantise(tr.acc_m_s2, sc.acc_lsb_g * 9.80665)
    m = quantise(tr.mag_ut, sc.mag_lsb_ut)
    f = EkfFixed(1)
    for k in range(150):
        f.step(g[k], a[k], m[k], 10_000)
    snap = f.snapshot()
    first = [f.step(g[k], a[k], m[k], 10_000).copy() for k in range(150, 300)]
    f.restore(snap)
    again = [f.step(g[k], a[k], m[k], 10_000).copy() for k in range(150, 300)]
    np.testing.assert_array_equal(np.array(first), np.array(again))
    assert np.array(first).dtype == np.int64


@pytest.mark.parametrize("dt", [0, -5, 1.5, 1_000_000])
def test_bad_dt_is_refused(dt: object) -> None:
    with pytest.raises(ValueError, match="dt_us"):
        EkfFixed(1).step([0, 0, 0], [0, 0, 2048], None, dt)  # type: ignore[arg-type]


def corner_runs(cases: list[tuple[np.ndarray, np.ndarray | None, bool, bool]]) -> np.ndarray:
    """Largest float–fixed gap (degrees) per case over one run in which every case is one
    sensor of the same filter pair, checking the twin's words stay sane throughout."""
    sc = SensorScales()
    n = cases[0][0].shape[0]
    g, a, m = [], [], []
    for i, (rates, field, magnet, jolt) in enumerate(cases):
        lin = np.zeros((n, 3))
        if jolt:
            lin[n // 3:n // 3 + 100] = [60.0, -40.0, 30.0]  # a 9 g jolt
        tr = imu_from_rates(rates, 0.004, gyr_noise=0.02, acc_noise=0.2, mag_noise=0.5,
                            lin_acc_enu=lin, field_enu=field, seed=3 + i)
        mag = tr.mag_ut.copy()
        if magnet:
            mag[n // 2:n // 2 + 500] += [900.0, -700.0, 500.0]
        g.append(quantise(tr.gyr_rad_s, np.radians(sc.gyr_lsb_dps)))
        a.append(quantise(tr.acc_m_s2, sc.acc_lsb_g * 9.80665))
        m.append(quantise(mag, sc.mag_lsb_ut))
    gg, aa, mm = (np.stack(x, 1) for x in (g, a, m))
    fl, fx = Ekf(len(cases)), EkfFixed(len(cases), scales=sc)
    worst = np.zeros(len(cases))
    for k in range(n):
        qf = fl.step(gg[k] * np.radians(sc.gyr_lsb_dps), aa[k] * sc.acc_lsb_g * 9.80665,
                     mm[k] * sc.mag_lsb_ut, 0.004)
        fx.step(gg[k], aa[k], mm[k], 4000)
        assert np.all(np.diagonal(fx.state.p, axis1=1, axis2=2) > 0)
        norm = (fx.state.q.astype(object) ** 2).sum(axis=1) / 2**60
        assert all(abs(float(v) - 1) < 1e-6 for v in norm)
        worst = np.maximum(worst, np.degrees(qt.angle_between(qf, fx.quaternion())))
    return worst


T = np.arange(2000) * 0.004


def test_twin_follows_the_float_in_the_corners() -> None:
    # Sensor 0: rates up to 30 rad/s (the 2000 °/s range is 35) and a 9 g jolt, the corners
    # where an int64 product could overflow or a capped square root could change a weight.
    # Sensor 1: dip 84° (the heading σ hits its cap), then a strong magnet (about 1200 µT).
    spin = np.stack([30 * np.sin(2 * np.pi * 0.5 * T), 12 * np.cos(2 * np.pi * 0.3 * T),
                     20 * np.sin(2 * np.pi * 0.2 * T)], 1)
    gentle = np.stack([2 * np.sin(2 * np.pi * 0.5 * T), np.cos(2 * np.pi * 0.3 * T),
                       1.5 * np.sin(2 * np.pi * 0.2 * T)], 1)
    worst = corner_runs([(spin, None, False, True),
                         (gentle, np.array([0.0, 5.0, -48.0]), True, False)])
    assert worst.max() < 0.5, worst
