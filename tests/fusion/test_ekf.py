"""The multiplicative EKF against synthetic IMU traces with a known truth."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import pytest

from suitlink.fusion import quaternion as qt
from suitlink.fusion.ekf import Ekf, EkfParams, initial_orientation
from suitlink.fusion.metrics import orientation_errors
from suitlink.fusion.synthetic import EARTH_FIELD_UT, ImuTrace, imu_from_rates

pytestmark = pytest.mark.xdist_group("ekf")  # shared fixtures: computed once, on one worker

DT = 0.01  # 100 Hz


def run(ekf: Ekf, traces: list[ImuTrace], *, mag: bool = True,
        start: int = 0, stop: int | None = None) -> np.ndarray:
    """Step ``ekf`` (one sensor per trace) and return the (T, N, 4) estimates."""
    t = traces[0].gyr_rad_s.shape[0] if stop is None else stop
    out = np.empty((t - start, len(traces), 4))
    for k in range(start, t):
        g = np.stack([tr.gyr_rad_s[k] for tr in traces])
        a = np.stack([tr.acc_m_s2[k] for tr in traces])
        m = np.stack([tr.mag_ut[k] for tr in traces]) if mag else None
        out[k - start] = ekf.step(g, a, m, DT)
    return out


def wobble(seconds: float, seed: int, amp: float = 1.5) -> np.ndarray:
    """Smooth random body rates (rad/s): a sum of sines per axis."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds / DT)) * DT
    f = rng.uniform(0.1, 1.0, (3, 3))
    ph = rng.uniform(0, 2 * np.pi, (3, 3))
    return amp * np.stack([np.sin(2 * np.pi * f[i, :, None] * t + ph[i, :, None]).sum(0) / 3
                           for i in range(3)], axis=1)


def deg(x: np.ndarray) -> np.ndarray:
    return np.degrees(x)


def test_first_sample_gives_the_true_orientation() -> None:
    q = qt.normalize(np.random.default_rng(1).standard_normal((50, 4)))
    g = qt.rotate_inverse(q, [0.0, 0.0, 9.81])
    m = qt.rotate_inverse(q, EARTH_FIELD_UT)
    err = qt.angle_between(initial_orientation(g, m), q)
    assert deg(err).max() < 1e-6


# -- the scenarios, as sensors of one filter ----------------------------------------------------
# Each scenario below is one or more sensors (columns) of a single vectorised Ekf stepped once
# over the longest scenario: the filter treats every sensor independently and causally, so a
# column padded after its own end (held still) scores exactly as a filter of its own would, and
# the whole file costs one pass instead of one per scenario. (test_sensors_are_independent...
# proves the independence this relies on.)

@dataclass
class Column:
    trace: ImuTrace  #: inputs and truth (mag may be replaced), sampled every trace.dt_s
    first_mag: np.ndarray | None = None  #: a different magnetometer sample at step 0


@dataclass
class Outcome:
    est: np.ndarray  #: (T, 4) over the scenario's own length
    truth: np.ndarray
    bias: np.ndarray  #: (T, 3) the filter's bias estimate at each step
    at_rest: np.ndarray  #: (T,) the rest detector at each step


def _columns() -> dict[str, list[Column]]:
    rng = np.random.default_rng(3)
    cols: dict[str, list[Column]] = {}
    cols["tracks"] = [Column(imu_from_rates(
        wobble(60, s), DT, qt.normalize(rng.standard_normal(4)), gyr_noise=0.01,
        gyr_bias=rng.normal(0, 0.01, 3), acc_noise=0.05, mag_noise=0.5, seed=s))
        for s in range(4)]
    # the first sample taken mid-jolt, beside a magnet: 16° tilted and 25° off in heading (the
    # heading takes its time to come back: 90 s, standing still, sampled at 50 Hz)
    n = 4500
    lin = np.zeros((n, 3))
    lin[0] = [3.0, -1.0, 0.0]
    tr = imu_from_rates(np.zeros((n, 3)), 2 * DT, qt.from_axis_angle([1, 1, 0], 0.5),
                        lin_acc_enu=lin, acc_noise=0.05, mag_noise=0.5)
    first = qt.rotate_inverse(tr.q_true[0], qt.rotate(qt.from_axis_angle([0, 0, 1], 0.45),
                                                      EARTH_FIELD_UT))
    cols["wrong_start"] = [Column(tr, first)]
    # a magnet strapped to the sensor from sample 1000 to 3000, and the same motion without it
    tr = imu_from_rates(wobble(40, 9, amp=0.8), DT, acc_noise=0.05, mag_noise=0.3)
    mag = tr.mag_ut.copy()
    mag[1000:3000] += np.array([80.0, -40.0, 60.0])
    cols["magnet"] = [Column(ImuTrace(tr.q_true, tr.gyr_rad_s, tr.acc_m_s2, mag, DT)),
                      Column(tr)]
    # a field rotated about earth-up (norm and dip kept), after a start in the true field
    q0 = qt.from_axis_angle([1, 2, 0.5], 0.7)
    turned = qt.rotate(qt.from_axis_angle([0, 0, 1], np.radians(40)), EARTH_FIELD_UT)
    cols["turned_field"] = [Column(imu_from_rates(np.zeros((3000, 3)), DT, q0, field_enu=turned),
                                   qt.rotate_inverse(q0, EARTH_FIELD_UT))]
    lin = np.zeros((3000, 3))
    lin[1000:1300, 0] = 4.0  # 0.4 g sideways for 3 s
    cols["push"] = [Column(imu_from_rates(np.zeros((3000, 3)), DT,
                                          qt.from_axis_angle([0, 1, 0], 0.3), lin_acc_enu=lin,
                                          acc_noise=0.05))]
    cols["bias_at_rest"] = [Column(imu_from_rates(
        np.zeros((2000, 3)), DT, qt.from_axis_angle([1, 0, 0], 0.4),
        gyr_bias=np.array([0.02, -0.015, 0.01]), gyr_noise=0.005, acc_noise=0.03,
        mag_noise=0.3))]
    cols["yaw_bias"] = [Column(imu_from_rates(np.zeros((1000, 3)), DT,
                                              gyr_bias=np.array([0.0, 0.0, 0.02]),
                                              gyr_noise=0.005, mag_noise=0.3))]
    return cols


@functools.cache
def scenarios() -> dict[str, list[Outcome]]:
    """Every column stepped by one filter per sampling interval (a pass each)."""
    cols = _columns()
    found: dict[tuple[str, int], Outcome] = {}
    for dt in sorted({c.trace.dt_s for g in cols.values() for c in g}):
        flat = [(name, i, c) for name, g in cols.items() for i, c in enumerate(g)
                if c.trace.dt_s == dt]
        for (name, i, _), out in zip(flat, _one_pass([c for _, _, c in flat], dt), strict=True):
            found[name, i] = out
    return {name: [found[name, i] for i in range(len(g))] for name, g in cols.items()}


def _one_pass(flat: list[Column], dt: float) -> list[Outcome]:
    n_all, t_all = len(flat), max(c.trace.gyr_rad_s.shape[0] for c in flat)

    def padded(x: np.ndarray, still: np.ndarray) -> np.ndarray:
        out = np.empty((t_all, 3))
        out[:len(x)] = x
        out[len(x):] = still
        return out

    gyr = np.stack([padded(c.trace.gyr_rad_s, np.zeros(3)) for c in flat], 1)
    acc = np.stack([padded(c.trace.acc_m_s2, c.trace.acc_m_s2[-1]) for c in flat], 1)
    mag = np.stack([padded(c.trace.mag_ut, c.trace.mag_ut[-1]) for c in flat], 1)
    for i, c in enumerate(flat):
        if c.first_mag is not None:
            mag[0, i] = c.first_mag
    ekf = Ekf(n_all)
    est = np.empty((t_all, n_all, 4))
    bias = np.empty((t_all, n_all, 3))
    rest = np.empty((t_all, n_all), bool)
    for k in range(t_all):
        est[k] = ekf.step(gyr[k], acc[k], mag[k], dt)
        bias[k] = ekf.state.bias
        rest[k] = ekf.state.at_rest
    outs = []
    for i, c in enumerate(flat):
        n = c.trace.gyr_rad_s.shape[0]
        outs.append(Outcome(est[:n, i], c.trace.q_true, bias[:n, i], rest[:n, i]))
    return outs


def test_tracks_motion_with_noise_and_bias() -> None:
    outs = scenarios()["tracks"]
    est = np.stack([o.est for o in outs], 1)
    truth = np.stack([o.truth for o in outs], 1)
    total, _, incl = orientation_errors(est, truth)
    settled = slice(1000, None)
    assert deg(np.sqrt(np.mean(incl[settled] ** 2))) < 1.5
    assert deg(np.sqrt(np.mean(total[settled] ** 2))) < 3.0


def test_converges_from_a_wrong_start() -> None:
    # the filter must recover from the honest samples that follow a bad first one
    o = scenarios()["wrong_start"][0]
    _, heading, incl = orientation_errors(o.est, o.truth)
    assert deg(incl[0]) > 10 and deg(heading[0]) > 10  # it really started wrong
    assert deg(incl[-500:]).max() < 0.5  # the last 10 s
    assert deg(heading[-500:]).max() < 3.0


def test_a_magnet_cannot_tilt_the_estimate() -> None:
    disturbed, ref = scenarios()["magnet"]
    _, heading, incl = orientation_errors(disturbed.est, disturbed.truth)
    _, _, incl_ref = orientation_errors(ref.est, ref.truth)
    window = slice(1000, 3000)
    assert deg(incl[window]).max() < deg(incl_ref[window]).max() + 0.2
    assert deg(heading[window]).max() < 5.0  # the disturbed field was rejected


def test_a_field_that_passes_the_gates_turns_but_never_tilts() -> None:
    # A field rotated about earth-up keeps its norm and dip: the gates accept it, the heading
    # follows it, and the inclination must not move.
    o = scenarios()["turned_field"][0]
    _, heading, incl = orientation_errors(o.est[1:], o.truth[1:])
    assert deg(heading[0]) < 1.0  # the truth never moves ...
    assert deg(heading[-1]) > 10  # ... but the estimate follows the turned field
    assert deg(incl).max() < 0.05  # and never tilts


def test_linear_acceleration_is_de_weighted() -> None:
    o = scenarios()["push"][0]
    _, _, incl = orientation_errors(o.est, o.truth)
    naive = np.degrees(np.arctan(4.0 / 9.81))  # what trusting the accelerometer would give
    peak = int(np.argmax(incl))
    assert deg(incl[peak]) < 0.6 * naive
    # no ringing: once past its peak the error only decays (the low-pass is not in a loop)
    assert np.all(np.diff(deg(incl[peak::50])) < 0.05)


def test_learns_gyro_bias_at_rest() -> None:
    o = scenarios()["bias_at_rest"][0]
    assert not o.at_rest[119]  # not yet still for rest_time_s
    assert o.at_rest[-1]
    np.testing.assert_allclose(o.bias[-1], [0.02, -0.015, 0.01], atol=0.002)


def test_bias_is_learned_faster_with_the_rest_detector() -> None:
    # a yaw bias: only the magnetometer or rest can see it; the detector off needs its own filter
    fast = scenarios()["yaw_bias"][0]
    tr = imu_from_rates(np.zeros((1000, 3)), DT, gyr_bias=np.array([0.0, 0.0, 0.02]),
                        gyr_noise=0.005, mag_noise=0.3)
    slow = Ekf(1, EkfParams(rest_gyr_rad_s=0.0))  # the detector never fires
    run(slow, [tr])
    err_slow = abs(slow.state.bias[0, 2] - 0.02)
    err_fast = abs(fast.bias[-1, 2] - 0.02)
    assert err_fast < 0.002 < err_slow


def test_covariance_stays_symmetric_positive_definite() -> None:
    rng = np.random.default_rng(5)
    traces = [imu_from_rates(wobble(15, s, amp=3.0), DT, qt.normalize(rng.standard_normal(4)),
                             gyr_noise=0.02, acc_noise=0.2, mag_noise=2.0, seed=s) for s in range(3)]
    ekf = Ekf(3)
    for k in range(1500):
        ekf.step(np.stack([t.gyr_rad_s[k] for t in traces]),
                 np.stack([t.acc_m_s2[k] for t in traces]),
                 np.stack([t.mag_ut[k] for t in traces]), DT)
        if k % 100 == 0:
            p = ekf.state.p
            np.testing.assert_allclose(p, p.transpose(0, 2, 1), atol=1e-15)
            assert np.linalg.eigvalsh(p).min() > 0


@pytest.mark.parametrize("native", [False, True])
def test_the_covariance_stays_positive_where_its_variances_hit_their_caps(native: bool) -> None:
    # half-second periods at several rad/s: the attitude variance goes past its cap at most
    # steps; the cap scales that row and column down together, so P stays positive definite
    rng = np.random.default_rng(11)
    ekf = Ekf(4, native=native)
    worst = np.inf
    for _ in range(80):
        g = rng.normal(0, rng.choice([0.01, 4.0]), (4, 3))
        a = rng.normal(0, 4.0, (4, 3)) + np.array([0.0, 0.0, 9.81])
        m = rng.normal(0, 0.5, (4, 3)) + np.array([0.0, 20.0, -40.0])
        ekf.step(g, a, m if rng.random() < 0.7 else None, 0.5)
        worst = min(worst, float(np.linalg.eigvalsh(ekf.state.p).min()))
        d = np.diagonal(ekf.state.p, axis1=1, axis2=2)
        assert (d[:, :3] <= ekf.params.max_angle_var).all() and \
            (d[:, 3:] <= ekf.params.max_bias_var).all()
    assert worst > 0


@pytest.mark.parametrize("native", [False, True])
def test_the_accelerometer_levels_but_never_turns_the_heading(native: bool) -> None:
    # A level sensor whose P couples its tilt about x with its heading (about z, earth-up), as
    # a turn leaves it. A tilted specific force must correct the tilt; the optimal gain would
    # also turn the heading through the coupling (a heel strike turning a foot); this one may not.
    ekf = Ekf(1, native=native)
    g = np.array([[0.0, 0.0, 9.80665]])
    ekf.step(np.zeros((1, 3)), g, None, DT)
    s = ekf.state
    s.p[0, 0, 0] = s.p[0, 2, 2] = 0.01
    s.p[0, 0, 2] = s.p[0, 2, 0] = 0.009
    q0 = s.q.copy()
    tilted = 9.80665 * np.array([[0.0, np.sin(0.05), np.cos(0.05)]])
    for _ in range(20):
        ekf.step(np.zeros((1, 3)), tilted, None, DT)
    vec = qt.to_rotvec(qt.mul(ekf.state.q, qt.conj(q0)))[0]  # earth-frame turn since q0
    assert abs(vec[0]) > 1e-3  # the tilt was corrected (towards the measured one) ...
    # ... and the heading not touched (the optimal gain turns it 1.5e-3 rad here; what is left
    # is the second order of composing the corrections)
    assert abs(vec[2]) < 1e-8
    p = ekf.state.p[0]
    np.testing.assert_allclose(p, p.T, atol=1e-15)
    assert np.linalg.eigvalsh(p).min() > 0


@pytest.mark.parametrize("native", [False, True])
def test_the_tilt_noise_grows_with_the_rate_and_leaves_the_heading_alone(native: bool) -> None:
    # One predict of a tilted sensor turning at ω, with and without the rate noise (no
    # accelerometer or magnetometer update: NaN and None): the two P differ by exactly
    # (k |ω|)² dt (I − u uᵀ), u earth-up in the sensor frame, so the variance about earth-up
    # (the heading) is untouched and each tilt axis grows by (k |ω|)² dt.
    k = 0.02
    filters = [Ekf(1, EkfParams(tilt_rate_noise=x), native=native) for x in (0.0, k)]
    tilted = 9.80665 * np.array([[np.sin(0.4), 0.3, np.cos(0.4)]])
    omega = np.array([[1.5, -2.0, 0.7]])
    no_acc = np.full((1, 3), np.nan)
    for f in filters:
        f.step(np.zeros((1, 3)), tilted, None, DT)
        f.step(omega, no_acc, None, DT)
    q = filters[1].state.q
    np.testing.assert_array_equal(q, filters[0].state.q)  # the noise moves P only
    up = qt.rotate(qt.conj(q), np.array([0.0, 0.0, 1.0]))[0]
    diff = filters[1].state.p[0] - filters[0].state.p[0]
    w2 = float(omega[0] @ omega[0])
    expect = np.zeros((6, 6))
    expect[:3, :3] = k**2 * w2 * DT * (np.eye(3) - np.outer(up, up))
    np.testing.assert_allclose(diff, expect, rtol=0, atol=1e-15)
    assert abs(up @ diff[:3, :3] @ up) < 1e-15
    assert np.trace(diff) == pytest.approx(2 * k**2 * w2 * DT, rel=1e-9)


@pytest.mark.parametrize("bad", [-0.01, float("nan"), float("inf")])
def test_a_tilt_noise_that_is_no_noise_is_refused_by_name(bad: float) -> None:
    with pytest.raises(ValueError, match="tilt_rate_noise"):
        EkfParams(tilt_rate_noise=bad)


def test_sensors_are_independent_and_vectorised() -> None:
    rng = np.random.default_rng(8)
    traces = [imu_from_rates(wobble(5, s), DT, qt.normalize(rng.standard_normal(4)),
                             gyr_noise=0.01, acc_noise=0.05, mag_noise=0.5, seed=s) for s in range(3)]
    together = run(Ekf(3), traces)
    for i, tr in enumerate(traces):
        alone = run(Ekf(1), [tr])
        np.testing.assert_allclose(together[:, i], alone[:, 0], atol=1e-12)


def test_nan_rows_skip_only_that_sensor() -> None:
    traces = [imu_from_rates(wobble(5, s), DT, seed=s) for s in range(2)]
    ekf, ref = Ekf(2), Ekf(1)
    for k in range(500):
        g = np.stack([t.gyr_rad_s[k] for t in traces])
        a = np.stack([t.acc_m_s2[k] for t in traces])
        m = np.stack([t.mag_ut[k] for t in traces])
        if 200 <= k < 210:
            g[0] = a[0] = m[0] = np.nan
        out = ekf.step(g, a, m, DT)
        expect = ref.step(g[1], a[1], m[1], DT)
        assert np.all(np.isfinite(out))
        np.testing.assert_allclose(out[1], expect[0], atol=1e-12)


def test_snapshot_restore_replays_exactly() -> None:
    tr = imu_from_rates(wobble(4, 2), DT, gyr_noise=0.01, acc_noise=0.05, mag_noise=0.5)
    ekf = Ekf(1)
    run(ekf, [tr], stop=200)
    snap = ekf.snapshot()
    first = run(ekf, [tr], start=200)
    ekf.restore(snap)
    again = run(ekf, [tr], start=200)
    np.testing.assert_array_equal(first, again)
    with pytest.raises(ValueError, match="1 sensors, filter has 2"):
        Ekf(2).restore(snap)


def test_six_axis_mode_keeps_inclination() -> None:
    tr = imu_from_rates(wobble(20, 4), DT, gyr_noise=0.01, acc_noise=0.05)
    est = run(Ekf(1), [tr], mag=False)
    _, _, incl = orientation_errors(est[:, 0], tr.q_true)
    assert deg(np.sqrt(np.mean(incl[500:] ** 2))) < 1.5


@pytest.mark.parametrize("dt", [0.0, -0.01, float("nan")])
def test_bad_dt_is_refused(dt: float) -> None:
    with pytest.raises(ValueError, match="dt_s"):
        Ekf(1).step(np.zeros(3), [0, 0, 9.81], None, dt)


def test_a_saturated_gyro_is_not_trusted_and_the_filter_reacquires() -> None:
    # A 0.3 s flick at 60 rad/s about a horizontal axis, beyond the ±2000 °/s (34.9 rad/s) range:
    # the reading clips, and integrating it leaves the estimate far off. Two sensors of one
    # filter read the same clipped samples; only sensor 0 is told they saturated.
    rng_ = np.radians(2000.0)
    t = np.arange(800) * DT
    rates = np.zeros((800, 3))
    rates[200:230] = [60.0, 20.0, 0.0]
    rates[230:] = 0.3 * np.stack([np.sin(t[230:]), np.cos(0.7 * t[230:]), 0 * t[230:]], 1)
    tr = imu_from_rates(rates, DT, gyr_noise=0.005, acc_noise=0.05, mag_noise=0.3)
    gyr = np.clip(tr.gyr_rad_s, -rng_, rng_)
    sat = np.abs(tr.gyr_rad_s).max(axis=1) > rng_
    assert sat[200:230].all() and not sat[230:].any()
    ekf = Ekf(2)
    est = np.empty((800, 2, 4))
    for k in range(800):
        est[k] = ekf.step(np.stack([gyr[k]] * 2), np.stack([tr.acc_m_s2[k]] * 2),
                          np.stack([tr.mag_ut[k]] * 2), DT, saturated=[sat[k], False])
    told = deg(orientation_errors(est[:, 0], tr.q_true)[0])
    blind = deg(orientation_errors(est[:, 1], tr.q_true)[0])
    after = slice(230 + 200, None)  # from 2 s after the saturation ended
    assert blind[430:450].min() > 20.0  # trusting the clipped rate: still far off by then
    assert told[after].max() < 5.0  # re-acquired within 2 s
    assert told[:200].max() < 3.0 and not ekf.state.reacquire.any()


def test_a_calibrated_magnetometer_sets_the_heading_at_rest_and_less_while_turning() -> None:
    # three sensors start 10° off in heading: at rest uncalibrated, at rest calibrated, and
    # calibrated while turning about the vertical at 2 rad/s (an ideal gyroscope: only the
    # magnetometer moves the heading)
    n = 240
    rates = np.zeros((3, n, 3))
    rates[2, :, 2] = 2.0
    traces = [imu_from_rates(rates[i], DT, mag_noise=0.3, seed=i) for i in range(3)]
    ekf = Ekf(3)
    ekf.mag_calibrated[:] = [False, True, True]
    run(ekf, traces, stop=1)
    turn = qt.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(10.0))
    ekf.state.q = qt.mul(turn, ekf.state.q)
    ekf.relearn_field(np.array([True, True, True]))
    est = run(ekf, traces, start=1)
    head = np.abs(deg(orientation_errors(est, np.stack([tr.q_true[1:] for tr in traces], 1))[1]))
    at_1s = head[100]
    assert at_1s[1] < 1.0 < at_1s[0]  # calibrated: trusted at rest, within a second
    assert at_1s[2] > 2 * at_1s[1]  # while turning, less


def test_a_new_field_calibration_opens_the_heading_and_keeps_the_tilt() -> None:
    tr = imu_from_rates(wobble(3.0, seed=5), DT, gyr_noise=0.005, acc_noise=0.05, mag_noise=0.3)
    ekf = Ekf(1)
    run(ekf, [tr])
    p0 = ekf.state.p[0].copy()
    up = qt.rotate_inverse(ekf.state.q, np.array([0.0, 0.0, 1.0]))[0]  # earth-up, sensor frame
    ekf.relearn_field([0])
    p1 = ekf.state.p[0]
    assert up @ p1[:3, :3] @ up == pytest.approx(EkfParams().max_angle_var)
    horiz = np.linalg.svd(np.eye(3) - np.outer(up, up))[0][:, :2]  # the two tilt axes
    np.testing.assert_allclose(horiz.T @ p1[:3, :3] @ horiz, horiz.T @ p0[:3, :3] @ horiz,
                               atol=1e-15)
    np.testing.assert_allclose(p1[3:, 3:], p0[3:, 3:])  # the bias as known as before
    assert np.all(np.linalg.eigvalsh(p1) > 0)


def test_a_re_acquisition_does_not_keep_the_linear_acceleration_of_its_sample() -> None:
    # a flick beyond full scale, then still; the first quiet sample (the one the orientation is
    # taken again from) carries 0.4 m/s² of sideways acceleration: 2.3° of tilt in that sample
    n = 600
    rates = np.zeros((n, 3))
    rates[200:230] = [60.0, 0.0, 0.0]
    lin = np.zeros((n, 3))
    lin[230] = [0.4, 0.0, 0.0]
    tr = imu_from_rates(rates, DT, acc_noise=0.02, mag_noise=0.3, lin_acc_enu=lin)
    clip = np.radians(2000.0)
    gyr = np.clip(tr.gyr_rad_s, -clip, clip)
    sat = np.abs(tr.gyr_rad_s).max(axis=1) > clip
    ekf = Ekf(1)
    est = np.empty((n, 1, 4))
    for k in range(n):
        est[k] = ekf.step(gyr[k:k + 1], tr.acc_m_s2[k:k + 1], tr.mag_ut[k:k + 1], DT,
                          saturated=sat[k:k + 1])
        if k == 230:
            assert not ekf.state.reacquire[0]  # taken again from this sample
    tilt = deg(orientation_errors(est[:, 0], tr.q_true)[2])
    assert tilt[231] > 1.5  # the sample's own tilt error ...
    # ... averaged away with the samples after it, not held by a 3 s low-pass (which would
    # still carry 85 % of it after half a second)
    assert tilt[280] < 0.5 and tilt[330:].max() < 0.5


def test_the_synthetic_gyroscope_keeps_the_devices_timing() -> None:
    """Rate sample k of a synthetic trace is the rate over the interval that ends at k (the
    emulator's and the device's convention, docs/emulator.md), so the filter's predict step,
    given nothing but the gyroscope, lands on the true orientation of every sample: a trace a
    sample ahead (the forward difference) would leave it |ω|·dt behind, about a degree here."""
    rates = wobble(4, 11, amp=3.0)
    tr = imu_from_rates(rates, DT, qt.from_axis_angle([0, 1, 0], 0.4))
    ekf = Ekf(1, native=False)
    ekf.state.q[0] = tr.q_true[0]
    ekf.state.initialised[0] = True
    nan = np.full((1, 3), np.nan)  # no accelerometer, no magnetometer: the predict step alone
    q = np.array([ekf.step(tr.gyr_rad_s[k][None], nan, nan, DT)[0] for k in range(1, len(rates))])
    err = deg(qt.angle_between(q, tr.q_true[1:]))
    ahead = deg(qt.angle_between(tr.q_true[:-1], tr.q_true[1:]))  # one sample's turn
    assert err.max() < 0.01 and np.median(ahead) > 0.5, (err.max(), np.median(ahead))
