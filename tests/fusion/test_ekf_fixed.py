"""The integer twin: bit-exact vectors, determinism, and agreement with the float filter."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from suitlink.fusion import quaternion as qt
from suitlink.fusion.ekf import GRAVITY_M_S2, Ekf, EkfParams
from suitlink.fusion.ekf_fixed import ANGLE_UNIT_BITS, EkfFixed, FixedCoefficients, SensorScales
from suitlink.fusion.metrics import orientation_errors
from suitlink.fusion.offline import fuse, quantise
from suitlink.fusion.synthetic import imu_from_rates
from suitlink.fusion.vectors import build_vectors, check_vector, load_vectors

pytestmark = pytest.mark.xdist_group("ekf_fixed")  # shared fixtures: computed once, on one worker

SHIPPED = load_vectors()
SCENARIOS = SHIPPED["scenarios"]


def test_shipped_vectors_are_the_generator_output() -> None:
    assert build_vectors() == SHIPPED, (
        "fusion/vectors/ekf-v3/vectors.json is stale: run python -m suitlink.fusion.vectors")


@pytest.mark.parametrize("scenario", SCENARIOS, ids=[s["name"] for s in SCENARIOS])
def test_twin_reproduces_the_vectors_bit_for_bit(scenario: dict) -> None:
    assert check_vector(scenario, SHIPPED["coefficients"]) == []


def test_vectors_exercise_rest_and_disturbance() -> None:
    by_name = {s["name"]: s for s in SCENARIOS}
    bias = by_name["rest_bias"]["steps"][-1]["out"]["bias"]
    assert max(abs(b) for b in bias) > 0.005 * 2**25  # the rest detector learned the bias
    assert by_name["six_axis"]["steps"][0]["in"]["mag"] is None
    # the same samples on both sensors, only sensor 0's magnetometer calibrated: they part
    cal = by_name["calibrated"]
    assert cal["mag_calibrated"] == [True, False]
    assert cal["steps"][0]["in"]["mag"][0] == cal["steps"][0]["in"]["mag"][1]
    assert cal["steps"][-1]["out"]["q"][:4] != cal["steps"][-1]["out"]["q"][4:]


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


@pytest.mark.parametrize("native", [False, True], ids=["python", "c-core"])
def test_full_scale_at_a_long_period_stays_in_range(native) -> None:
    """A 1 Hz stream at the gyroscope's full scale with a saturated accelerometer (27 g): once
    int64 overflowed here (numpy wrapped silently); now every word stays int32, the quaternion a
    unit one, and the Python twin and the C core (where built) agree on it bit for bit."""
    f = EkfFixed(3, native=native)
    ref = EkfFixed(3, native=False)
    gyr = np.array([[32767, -32768, 32767], [32767, 32767, 32767], [0, 0, -32768]])
    acc = np.array([[32767, 32767, 32767], [-32768, -32768, -32768], [0, 0, 2048]])
    mag = np.array([[32767, -32768, 0], [100, 200, -300], [-32768, -32768, -32768]])
    for k in range(40):
        g = np.roll(gyr, k, axis=1)
        a = acc if k % 3 else np.roll(acc, 1, axis=0)
        q = f.step(g, a, mag, 999_999)
        ref.step(g, a, mag, 999_999)
        for name, w in f.state.words().items():
            assert all(-(2**31) <= x < 2**31 for x in w), name
        norm = np.linalg.norm(q.astype(float) / (1 << 30), axis=1)
        assert np.all(np.abs(norm - 1) < 1e-6)
    assert f.state.words() == ref.state.words()


@pytest.mark.parametrize("native", [False, True], ids=["python", "c-core"])
def test_the_twins_accelerometer_never_turns_the_heading(native) -> None:
    """The float filter's test of the same name, in Q formats: a P that couples tilt about x
    with the heading, a tilted specific force; the tilt is corrected, the heading stays (the
    optimal gain would turn it 1.5e-3 rad)."""
    lsb = SensorScales().acc_lsb_g
    f = EkfFixed(1, native=native)
    f.step(np.zeros((1, 3), np.int64), np.array([[0, 0, round(1 / lsb)]]), None, 10_000)
    unit = 2.0 ** (15 + 2 * ANGLE_UNIT_BITS)  # P's Q15 of the (2^-10 rad)² error unit
    f.state.p[0, 0, 0] = f.state.p[0, 2, 2] = int(0.01 * unit)
    f.state.p[0, 0, 2] = f.state.p[0, 2, 0] = int(0.009 * unit)
    q0 = f.state.q / float(1 << 30)
    tilted = np.round(np.array([[0, np.sin(0.05), np.cos(0.05)]]) / lsb).astype(np.int64)
    for _ in range(20):
        q = f.step(np.zeros((1, 3), np.int64), tilted, None, 10_000)
    vec = qt.to_rotvec(qt.mul(q / float(1 << 30), qt.conj(q0)))[0]
    assert vec[0] > 1e-3
    assert abs(vec[2]) < 1e-8


@pytest.mark.parametrize("native", [False, True], ids=["python", "c-core"])
def test_the_twins_tilt_noise_is_the_float_filters(native) -> None:
    """One predict of a tilted, turning sensor with and without the rate noise (no force, so
    no update): the twin's P grows by the float filter's (k |ω|)² dt (I − u uᵀ), to a few LSB
    of its Q15 words."""
    k, scales = 0.02, SensorScales()
    lsb = scales.acc_lsb_g
    tilted = np.round(np.array([[np.sin(0.4), 0.3, np.cos(0.4)]]) / lsb).astype(np.int64)
    omega = np.array([[1.5, -2.0, 0.7]])
    counts = np.round(np.degrees(omega) / scales.gyr_lsb_dps).astype(np.int64)
    lsb_q25 = FixedCoefficients.from_params(EkfParams(), scales).gyr_lsb_q25
    rate = counts[0] * (lsb_q25 / 2.0**25)  # the rate as the twin reads it, rad/s
    filters = [EkfFixed(1, EkfParams(tilt_rate_noise=x), native=native) for x in (0.0, k)]
    for f in filters:
        f.step(np.zeros((1, 3), np.int64), tilted, None, 10_000)
        f.step(counts, np.zeros((1, 3), np.int64), None, 10_000)  # no force: no update
    np.testing.assert_array_equal(filters[1].state.q, filters[0].state.q)
    unit = 2.0 ** (15 + 2 * ANGLE_UNIT_BITS)
    diff = (filters[1].state.p[0] - filters[0].state.p[0]) / unit
    q = filters[1].state.q / float(1 << 30)
    up = qt.rotate(qt.conj(q), np.array([0.0, 0.0, 1.0]))[0]
    expect = k**2 * float(rate @ rate) * 0.01 * (np.eye(3) - np.outer(up, up))
    np.testing.assert_allclose(diff[:3, :3], expect, rtol=0, atol=4 / unit)


def test_the_twin_refuses_a_tilt_noise_beyond_its_range() -> None:
    """k² is a factor of a product split at bit 30 (it must stay below 2^31 in Q34): a k the
    integers cannot hold is refused when the coefficients are made, not wrapped at a step."""
    EkfFixed(1, EkfParams(tilt_rate_noise=0.35))
    with pytest.raises(ValueError, match=r"tilt_rate_noise 0\.36 is beyond"):
        EkfFixed(1, EkfParams(tilt_rate_noise=0.36))


def wobble(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    f = rng.uniform(0.1, 0.8, 3)
    return np.stack([1.5 * np.sin(2 * np.pi * f[i] * t + i) for i in range(3)], axis=1)


def test_offline_fuse_runs_the_twin() -> None:
    tr = imu_from_rates(wobble(300, 9), 0.01, gyr_noise=0.01, acc_noise=0.05, mag_noise=0.5)
    q = fuse(tr.gyr_rad_s, tr.acc_m_s2, tr.mag_ut, 100.0, "ekf-fixed")
    assert q.shape == (300, 4) and np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    _, _, incl = orientation_errors(q, tr.q_true)
    assert np.degrees(incl[150:]).max() < 5.0


def test_twin_is_deterministic_and_restorable() -> None:
    tr = imu_from_rates(wobble(160, 2), 0.01, gyr_noise=0.01, acc_noise=0.05, mag_noise=0.5)
    sc = SensorScales()
    g = quantise(tr.gyr_rad_s, np.radians(sc.gyr_lsb_dps))
    a = quantise(tr.acc_m_s2, sc.acc_lsb_g * 9.80665)
    m = quantise(tr.mag_ut, sc.mag_lsb_ut)
    f = EkfFixed(1)
    for k in range(80):
        f.step(g[k], a[k], m[k], 10_000)
    snap = f.snapshot()
    first = [f.step(g[k], a[k], m[k], 10_000).copy() for k in range(80, 160)]
    f.restore(snap)
    again = [f.step(g[k], a[k], m[k], 10_000).copy() for k in range(80, 160)]
    np.testing.assert_array_equal(np.array(first), np.array(again))
    assert np.array(first).dtype == np.int64


@pytest.mark.parametrize("dt", [0, -5, 1.5, 1_000_000])
def test_bad_dt_is_refused(dt: object) -> None:
    with pytest.raises(ValueError, match="dt_us"):
        EkfFixed(1).step([0, 0, 0], [0, 0, 2048], None, dt)  # type: ignore[arg-type]


# -- float against fixed, in one pass -----------------------------------------------------------
# Five sensors of one float/fixed filter pair at 250 Hz (the twin costs milliseconds a step in
# numpy, whatever the number of sensors): three ordinary ones from random starts with a gyro
# bias, and two corners. The float filter sees exactly the values the counts stand for.

T = np.arange(1000) * 0.004  # 4 s at 250 Hz


@functools.cache
def twin_pass() -> dict[str, np.ndarray]:
    sc = SensorScales()
    n = T.size
    rng = np.random.default_rng(4)
    traces = []
    for s in range(3):
        f = rng.uniform(0.2, 1.0, 3)
        rates = np.stack([1.5 * np.sin(2 * np.pi * f[i] * T + i) for i in range(3)], axis=1)
        traces.append(imu_from_rates(rates, 0.004, qt.normalize(rng.standard_normal(4)),
                                     gyr_noise=0.01, gyr_bias=rng.normal(0, 0.01, 3),
                                     acc_noise=0.05, mag_noise=0.5, seed=s))
    # corner 1: rates up to 30 rad/s (the 2000 °/s range is 35) and a 9 g jolt, where an int64
    # product could overflow or a capped square root could change a weight
    spin = np.stack([30 * np.sin(2 * np.pi * 0.5 * T), 12 * np.cos(2 * np.pi * 0.3 * T),
                     20 * np.sin(2 * np.pi * 0.2 * T)], 1)
    lin = np.zeros((n, 3))
    lin[n // 3:n // 3 + 100] = [60.0, -40.0, 30.0]
    traces.append(imu_from_rates(spin, 0.004, gyr_noise=0.02, acc_noise=0.2, mag_noise=0.5,
                                 lin_acc_enu=lin, seed=3))
    # corner 2: dip 84° (the heading σ hits its cap), then a strong magnet (about 1200 µT)
    gentle = np.stack([2 * np.sin(2 * np.pi * 0.5 * T), np.cos(2 * np.pi * 0.3 * T),
                       1.5 * np.sin(2 * np.pi * 0.2 * T)], 1)
    tr = imu_from_rates(gentle, 0.004, gyr_noise=0.02, acc_noise=0.2, mag_noise=0.5,
                        field_enu=np.array([0.0, 5.0, -48.0]), seed=4)
    mag = tr.mag_ut.copy()
    mag[n // 2:n // 2 + 500] += [900.0, -700.0, 500.0]
    traces.append(dataclasses.replace(tr, mag_ut=mag))
    g = np.stack([quantise(t.gyr_rad_s, np.radians(sc.gyr_lsb_dps)) for t in traces], 1)
    a = np.stack([quantise(t.acc_m_s2, sc.acc_lsb_g * 9.80665) for t in traces], 1)
    m = np.stack([quantise(t.mag_ut, sc.mag_lsb_ut) for t in traces], 1)
    fl, fx = Ekf(len(traces)), EkfFixed(len(traces), scales=sc)
    worst = np.zeros(len(traces))
    q_fixed = np.empty((n, len(traces), 4))
    sane = True
    for k in range(n):
        qf = fl.step(g[k] * np.radians(sc.gyr_lsb_dps), a[k] * sc.acc_lsb_g * 9.80665,
                     m[k] * sc.mag_lsb_ut, 0.004)
        fx.step(g[k], a[k], m[k], 4000)
        q_fixed[k] = fx.quaternion()
        # the twin's words stay sane: a positive covariance diagonal, a unit quaternion
        sane &= bool(np.all(np.diagonal(fx.state.p, axis1=1, axis2=2) > 0))
        norm = (fx.state.q.astype(object) ** 2).sum(axis=1) / 2**60
        sane &= all(abs(float(v) - 1) < 1e-6 for v in norm)
        worst = np.maximum(worst, np.degrees(qt.angle_between(qf, q_fixed[k])))
    return {"worst": worst, "q_fixed": q_fixed, "sane": np.array(sane),
            "truth": np.stack([t.q_true for t in traces], 1)}


def test_float_and_fixed_agree_and_track_the_truth() -> None:
    r = twin_pass()
    assert r["worst"][:3].max() < 0.1, r["worst"]
    _, _, incl = orientation_errors(r["q_fixed"][:, :3], r["truth"][:, :3])
    incl_rmse = np.degrees(np.sqrt(np.mean(incl[400:] ** 2, axis=0)))
    # 4 s from a random start with a 0.01 rad/s σ gyro bias still being learned
    assert incl_rmse.max() < 3.0, incl_rmse


def test_twin_follows_the_float_in_the_corners() -> None:
    r = twin_pass()
    assert bool(r["sane"])
    # the dip-84° sensor with its magnet within half a degree; the 30 rad/s spin within one:
    # there the attitude variance sits at its cap, and each D P D scaling (P kept positive)
    # rounds apart in integers and floats a little more (0.7° at most over the run; 0.11° with
    # the old diagonal-only clamp, which let P lose its positiveness)
    assert r["worst"][4] < 0.5 and r["worst"][3] < 1.0, r["worst"]


def test_a_calibrated_magnetometer_and_its_relearning_follow_the_float() -> None:
    # two sensors wobbling, one calibrated; half way, both 8° off in heading and a new field
    # calibration: the twin opens the same heading variance as the float filter, leaves the
    # tilt, and pulls the heading back with it (the calibrated one within a second or two)
    sc = SensorScales()
    rates = np.stack([0.8 * np.sin(np.arange(1500) * 0.01 * f) for f in (1.3, 0.7, 1.9)], 1)
    traces = [imu_from_rates(rates, 0.01, gyr_noise=0.005, acc_noise=0.05, mag_noise=0.3, seed=s)
              for s in (1, 2)]
    g = np.stack([quantise(t.gyr_rad_s, np.radians(sc.gyr_lsb_dps)) for t in traces], 1)
    a = np.stack([quantise(t.acc_m_s2, sc.acc_lsb_g * 9.80665) for t in traces], 1)
    m = np.stack([quantise(t.mag_ut, sc.mag_lsb_ut) for t in traces], 1)
    fl, fx = Ekf(2), EkfFixed(2, scales=sc)
    fl.mag_calibrated[:] = fx.state.mag_calibrated[:] = [True, False]
    worst = 0.0
    for k in range(len(g)):
        if k == 700:
            turn = qt.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(8.0))
            fl.state.q = qt.mul(turn, fl.state.q)
            fx.state.q = np.round(qt.mul(turn, fx.quaternion()) * 2**30).astype(np.int64)
            fl.relearn_field([0, 1])
            before = fx.state.p.copy()
            fx.relearn_field([0, 1])
            unit = 2.0 ** -(2 * 10 + 15)  # Q16.15 in units of 2^-10 rad
            np.testing.assert_allclose(fx.state.p[:, :3, :3] * unit, fl.state.p[:, :3, :3],
                                       rtol=0, atol=2e-4 * fl.params.max_angle_var)
            np.testing.assert_array_equal(fx.state.p[:, 3:, 3:], before[:, 3:, 3:])
        qf = fl.step(g[k] * np.radians(sc.gyr_lsb_dps), a[k] * sc.acc_lsb_g * 9.80665,
                     m[k] * sc.mag_lsb_ut, 0.01)
        fx.step(g[k], a[k], m[k], 10_000)
        worst = max(worst, float(np.degrees(qt.angle_between(qf, fx.quaternion())).max()))
    assert worst < 0.05  # (0.001° here; without the calibrated flag the twin is 0.2° off)


def test_the_python_twin_takes_a_force_beyond_int16_as_the_float_filter_does() -> None:
    """A 60 g sample (a pelvis-corner sample of the daemon's input, beyond the router's ±16 g)
    takes the twin's Python path: its squared norm once wrapped int64 there, so the twin
    skipped the low-pass update the float filter made. Both now move the low-passed force by
    the same amount."""
    lsb = SensorScales().acc_lsb_g
    g = GRAVITY_M_S2
    twin, ekf = EkfFixed(1, native=False), Ekf(1)
    up = np.array([[0.0, 0.0, 1.0]])
    corner = np.array([[34.0, -30.0, 37.0]])  # g; |a| ≈ 58.5 g
    assert np.linalg.norm(corner) > 45 and np.abs(corner / lsb).max() > 32767
    for a_g in (up, up, up, corner):
        counts = np.round(a_g / lsb).astype(np.int64)
        before = (twin.state.acc_lp[0] / 2.0**26 * g, ekf.state.acc_lp_earth[0].copy())
        twin.step(np.zeros((1, 3), np.int64), counts, None, 4_000)
        ekf.step(np.zeros((1, 3)), counts * lsb * g, None, 0.004)
    moved_twin = twin.state.acc_lp[0] / 2.0**26 * g - before[0]
    moved_float = ekf.state.acc_lp_earth[0] - before[1]
    assert np.linalg.norm(moved_float) > 0.5  # the sample moved the float's low-pass
    np.testing.assert_allclose(moved_twin, moved_float, rtol=0, atol=0.01)
