"""The calibration a user expects without typing a command: `emulate --motion
npose:3,magcal:...,npose:4` and `host URL` — calibrated at the first still N-pose, the
magnetometers (and from them the gyroscopes' scale and axes) calibrated from the routine, the
body calibration refreshed at the next still N-pose, and the calibration file the next run
starts from. Then the pieces: the guided
calibration's words, and the calibration file's format and failures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.sensors import SensorErrors
from suitlink.emulator.sim import SimulatedCable
from suitlink.formats.calfile import (
    CalibrationFileError,
    load_acc_calibrations,
    load_calibrations,
    load_gyro_calibrations,
    save_calibrations,
)
from suitlink.fusion.acccal import AccCalibration
from suitlink.fusion.calibration import MagCalibration
from suitlink.fusion.quaternion import angle_between, conj, mul, rotate
from suitlink.fusion.skeleton import SENSOR_SEGMENTS
from suitlink.host.daemon import Daemon, DaemonConfig
from suitlink.host.pipeline import SUIT_EKF_PARAMS, turned_params
from suitlink.host.posecal import CalibrationPlan
from support.hosting import run_simulated

pytestmark = pytest.mark.xdist_group("calibration-flow")
RATE = 50
SCRIPT = "npose:3,magcal:16,npose:4"  # the second N-pose from 19 s to 23 s


def _connected(router: Router, calfile: Path | None, url: str = "mem://suit"
               ) -> tuple[Daemon, SimulatedCable, list[float]]:
    """A daemon on ``router`` over a simulated cable, in simulated time, started from the
    calibration file ``calfile``: the daemon, the cable and the clock to step them by."""
    cable, clock = SimulatedCable(router), [0.0]
    daemon = Daemon(DaemonConfig(url, rate_hz=RATE, calibration_file=calfile),
                    clock=lambda: clock[0], link_factory=cable.factory)
    return daemon, cable, clock


def _errors_deg(router: Router, daemon: Daemon) -> np.ndarray | None:
    """The latest pose against the truth of its sample, per sensed segment (heading included:
    the output frame's yaw undone, as in the take file)."""
    pose = daemon.last_pose
    tr = router.truth
    if pose is None or not pose.calibrated:
        return None
    i = int(np.searchsorted(np.asarray(tr["time_us"]), pose.device_time_us))
    q_true = np.asarray(tr["q_segment"][i])[list(SENSOR_SEGMENTS)]
    q_est = mul(conj(pose.world), pose.q_global)[list(SENSOR_SEGMENTS)]
    return np.degrees(angle_between(q_est, q_true))


@pytest.fixture(scope="module")
def flow(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    calfile = tmp_path_factory.mktemp("cal") / "calibration.json"
    router = Router(lambda r: build_script(SCRIPT, r),
                    RouterConfig(rate_hz=RATE, seed=2, record_truth=True))
    daemon, cable, clock = _connected(router, calfile)
    t, first, before = 0.0, None, None
    while t < 23.0:
        t = run_simulated(daemon, cable, clock, 0.25, start=t)
        if first is None and daemon.pipeline.s2s is not None:
            first = daemon.pipeline.quality
        if 19.3 <= t < 19.6:
            before = _errors_deg(router, daemon)  # in the N-pose, before the refresh
    after = _errors_deg(router, daemon)
    status = daemon.status()
    daemon.close()
    return {"router": router, "status": status, "first": first, "before": before,
            "after": after, "calfile": calfile}


def test_the_first_still_moment_is_the_first_calibration(flow: dict[str, object]) -> None:
    first = flow["first"]
    assert isinstance(first, dict) and first["pose"] == "npose"
    assert 1.5e6 <= first["device_time_us"] - 0 < 3e6 and first["still_for_s"] >= 1.0


def test_the_routine_calibrates_the_magnetometers(flow: dict[str, object]) -> None:
    status = flow["status"]
    router = flow["router"]
    assert isinstance(status, dict) and isinstance(router, Router)
    mags = status["magnetometers"]
    done = [i for i, m in enumerate(mags) if m["calibrated"]]
    assert len(done) >= 15, [m["refused"] for m in mags]
    err = [np.linalg.norm(np.array(mags[i]["hard_iron_ut"]) - router.suit.hard_iron[i])
           for i in done]
    true = np.linalg.norm(router.suit.hard_iron[done], axis=1)
    assert np.median(err) < 0.6 and np.median(err) < 0.25 * np.median(true)


def test_the_routine_calibrates_the_gyroscopes_from_the_field(flow: dict[str, object]) -> None:
    status, router, calfile = flow["status"], flow["router"], flow["calfile"]
    assert isinstance(status, dict) and isinstance(router, Router) and isinstance(calfile, Path)
    gyros = status["gyroscopes"]
    fitted = [i for i, g in enumerate(gyros) if g["calibrated"]]
    # a gyroscope is fitted where its magnetometer was and the routine turned it enough
    assert len(fitted) >= 12 and all(status["magnetometers"][i]["calibrated"] for i in fitted)
    stored = load_gyro_calibrations(calfile, router.session.info.serial)
    assert sorted(stored) == fitted
    ratios = []
    for i in fitted:  # against the emulator's own scale and misalignment of that gyroscope
        truth = np.linalg.inv(router.suit.distortion[i, 1])
        ratios.append(np.sqrt(np.mean((stored[i][0] - truth) ** 2)) /
                      np.sqrt(np.mean((np.eye(3) - truth) ** 2)))
    assert np.mean(np.array(ratios) < 1.0) >= 0.8 and np.median(ratios) < 0.85, ratios


def test_the_next_still_n_pose_refreshes_the_body_calibration(flow: dict[str, object]) -> None:
    status = flow["status"]
    assert isinstance(status, dict)
    assert status["pose_refreshes"] >= 1
    at = status["pose_calibration"]["device_time_us"] / 1e6
    assert 20.0 <= at <= 23.0  # in the second N-pose, once still
    before, after = flow["before"], flow["after"]
    assert isinstance(before, np.ndarray) and isinstance(after, np.ndarray)
    # the first calibration carried the uncalibrated field's heading errors; the refreshed
    # one, on calibrated magnetometers, does not
    assert np.median(after) < 1.5 and np.median(after) < 0.5 * np.median(before)
    assert status["calibration_state"] == "calibrated"


def test_the_next_run_starts_from_the_calibration_file(flow: dict[str, object]) -> None:
    status, router, calfile = flow["status"], flow["router"], flow["calfile"]
    assert isinstance(status, dict) and isinstance(router, Router) and isinstance(calfile, Path)
    data = json.loads(calfile.read_text())
    serial = f"{router.session.info.serial:08x}"
    assert data["format"] == "suitlink-calibration" and serial in data["routers"]
    stored = data["routers"][serial]["sensors"]
    assert len(stored) == sum(m["calibrated"] for m in status["magnetometers"])
    # a new daemon, a new connection to the same router: calibrated from the file at once
    router2 = Router(lambda r: build_script("npose:2", r), RouterConfig(rate_hz=RATE, seed=2))
    daemon, cable, clock = _connected(router2, calfile, "mem://suit2")
    run_simulated(daemon, cable, clock, 0.5)
    mags = daemon.status()["magnetometers"]
    gyros = daemon.status()["gyroscopes"]
    daemon.close()
    assert [i for i, g in enumerate(gyros) if g["source"] == "file"] == \
        sorted(int(k) for k, e in stored.items() if "gyro_matrix" in e)
    for slot, entry in stored.items():
        assert mags[int(slot)]["source"] == "file"
        np.testing.assert_allclose(mags[int(slot)]["hard_iron_ut"], entry["hard_iron_ut"],
                                   atol=0.01)


def _tilts_deg(daemon: Daemon, router: Router) -> np.ndarray:
    """Each sensor's inclination error: its filter's up against the truth's, in sensor axes."""
    q_est = daemon.pipeline.ekf.state.q
    q_true = np.asarray(router.truth["q_sensor"][-1])
    up = [0.0, 0.0, 1.0]
    est = rotate(conj(q_est), np.broadcast_to(up, (17, 3)))
    true = rotate(conj(q_true), np.broadcast_to(up, (17, 3)))
    return np.degrees(np.arccos(np.clip(np.sum(est * true, axis=1), -1.0, 1.0)))


def _standing_tilts_deg(calfile: Path | None, errors: SensorErrors) -> np.ndarray:
    """Each sensor's inclination error after 12 s standing in the N-pose, the suit of seed 3
    on session 0, the daemon started from ``calfile``; checks the file's accelerometers were
    taken into use."""
    router = Router(lambda r: build_script("npose:14", r),
                    RouterConfig(rate_hz=RATE, seed=3, record_truth=True, errors=errors))
    daemon, cable, clock = _connected(router, calfile)
    run_simulated(daemon, cable, clock, 12.0)  # the filters settled on their accelerometers
    status = daemon.status()
    tilts = _tilts_deg(daemon, router)
    daemon.close()
    # every gyroscope from the routine's turns (by the file): the field and the gyroscope's
    # noise are trusted as turned gyroscopes allow
    params = daemon.pipeline.ekf.params
    assert turned_params(SUIT_EKF_PARAMS) != SUIT_EKF_PARAMS
    if calfile is not None:
        assert status["calibration_file"]["loaded_acc"] == 17
        assert [a["source"] for a in status["accelerometers"]] == ["file"] * 17
        assert daemon.pipeline.gyrocal.turns.all() and params == turned_params(SUIT_EKF_PARAMS)
    else:
        assert params == SUIT_EKF_PARAMS
    return tilts


def test_the_accelerometer_routine_calibrates_them_for_the_next_days(tmp_path: Path) -> None:
    calfile = tmp_path / "calibration.json"
    # parts whose axes are square (the rotation of an accelerometer's axes against the
    # sensor's, which no still pose shows, is the body calibration's to take up, not this
    # test's to measure): the tilt below is then the bias and scale alone
    errors = SensorErrors(misalignment_sigma_rad=0.0)
    router = Router(lambda r: build_script("acccal:42", r),
                    RouterConfig(rate_hz=RATE, seed=3, session=1, errors=errors))
    daemon, cable, clock = _connected(router, calfile)
    run_simulated(daemon, cable, clock, 43.0)
    accs = daemon.status()["accelerometers"]
    gyros = daemon.status()["gyroscopes"]
    fitted = [daemon.pipeline.gyrocal.matrix[s].copy() for s in range(17)]
    # the filter took the turned gyroscopes' trust in the field as they came, its state kept
    assert daemon.pipeline.ekf.params == turned_params(SUIT_EKF_PARAMS)
    assert np.isfinite(daemon.pipeline.ekf.state.q).all()
    assert daemon.pipeline.ekf.state.initialised.all()
    # asked again: the poses start afresh, the calibrations stay in use until better ones
    assert "six sides" in json.loads(daemon.command("calibrate acc"))["ok"]
    again = daemon.status()["accelerometers"]
    assert [a["poses"] for a in again] == [0] * 17 and all(a["calibrated"] for a in again)
    assert "usage: calibrate acc" in json.loads(daemon.command("calibrate acc 500"))["error"]
    daemon.close()
    suit = router.suit
    # the part reads D (f + b): its calibration's bias is D b, in milli-g
    truth_mg = 1e3 * np.einsum("nij,nj->ni", suit.distortion[:, 0], suit.acc_bias) / 9.80665
    assert [a["source"] for a in accs] == ["fit"] * 17
    assert all(a["missing"] == [] and a["poses"] == 18 for a in accs)
    assert np.abs(np.array([a["bias_mg"] for a in accs]) - truth_mg).max() < 0.3
    stored = load_acc_calibrations(calfile, router.session.info.serial)
    assert sorted(stored) == list(range(17))
    # the gyroscopes from the turns between the poses: the part reads D ω; in the calibrated
    # accelerometer's axes (which the fit makes the gyroscope's) the truth is M D_acc D⁻¹
    assert [g["source"] for g in gyros] == ["turns"] * 17
    for s in range(17):
        target = stored[s].matrix @ suit.distortion[s, 0] @ np.linalg.inv(suit.distortion[s, 1])
        assert np.abs(fitted[s] - target).max() < 1.5e-3, s
        assert np.abs(np.linalg.inv(suit.distortion[s, 1]) - np.eye(3)).max() > 2e-3, s
    entries = json.loads(calfile.read_text())["routers"][f"{router.session.info.serial:08x}"]
    assert {e.get("gyro_from") for e in entries["sensors"].values()} == {"turns"}
    # another day (session 0: the biases moved a milli-g or so): the daemon starts from the
    # file, and its filters stand better upright than a daemon's without it
    tilts = {name: _standing_tilts_deg(path, errors) for name, path in
             (("file", calfile), ("none", None))}
    assert np.sqrt(np.mean(tilts["file"] ** 2)) < 0.4 * np.sqrt(np.mean(tilts["none"] ** 2))


def test_a_guided_calibration_says_what_to_do_and_waits() -> None:
    plan = CalibrationPlan(auto_calibrate_s=0.0, hold_s=1.0, timeout_s=5.0)
    say = plan.ask("npose", 0, countdown_s=3.0)
    assert "arms straight down" in say and "in 3 s" in say
    assert plan.words(1_000_000).startswith("npose in 2 s")
    upright, tilted = np.zeros(17), np.zeros(17)
    tilted[4] = 80.0  # the right upper arm out to the side
    assert plan.due(2_000_000, 5.0, True, lambda: upright) is None  # still counting down
    assert plan.due(3_100_000, 0.2, True, lambda: upright) is None  # not still yet
    assert plan.due(3_500_000, 2.0, True, lambda: tilted) is None  # still, not an N-pose
    assert "RightUpperArm tilted 80°" in plan.words(3_500_000)
    assert plan.due(3_600_000, 2.0, True, lambda: upright) == "npose"
    plan.ask("tpose", 4_000_000)
    assert plan.due(9_100_000, 0.0, True, None) is None  # never still within 5 s
    assert plan.refused is not None and "no still pose within 5 s" in plan.refused


def test_the_calibration_file_keeps_other_routers_and_refuses_what_it_cannot_read(
        tmp_path: Path) -> None:
    path = tmp_path / "sub" / "cal.json"
    cal = MagCalibration(np.array([1.0, 2.0, 3.0]), np.eye(3) * 1.01, 48.0, 0.5, 0.9)
    save_calibrations(path, 0xBEEF, {3: cal})
    save_calibrations(path, 0xCAFE, {0: cal})
    assert set(json.loads(path.read_text())["routers"]) == {"0000beef", "0000cafe"}
    got = load_calibrations(path, 0xBEEF)
    assert list(got) == [3]
    np.testing.assert_allclose(got[3].hard_iron_ut, cal.hard_iron_ut)
    assert load_calibrations(path, 0x1234) == {}
    g = np.eye(3) + 0.004
    save_calibrations(path, 0xBEEF, {}, gyro={3: (g, 0.004)})  # later: the entry kept
    got_g, got_sigma = load_gyro_calibrations(path, 0xBEEF)[3]
    np.testing.assert_allclose(got_g, g)
    assert got_sigma == pytest.approx(0.004)
    np.testing.assert_allclose(load_calibrations(path, 0xBEEF)[3].hard_iron_ut, cal.hard_iron_ut)
    assert load_gyro_calibrations(path, 0xCAFE) == {}
    with pytest.raises(ValueError, match="without its magnetometer"):
        save_calibrations(path, 0xBEEF, {}, gyro={5: (g, 0.004)})
    save_calibrations(path, 0xBEEF, {}, gyro={5: (g, 0.0003)}, gyro_from={5: "turns"})  # alone
    assert load_gyro_calibrations(path, 0xBEEF)[5][1] == pytest.approx(0.0003)
    with pytest.raises(ValueError, match="fitted from 'guess'"):
        save_calibrations(path, 0xBEEF, {}, gyro={5: (g, 0.0003)}, gyro_from={5: "guess"})
    assert load_calibrations(tmp_path / "none.json", 1) == {}
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CalibrationFileError, match="not JSON"):
        save_calibrations(bad, 1, {0: cal})
    assert bad.read_text() == "{not json"  # never overwritten
    bad.write_text(json.dumps({"format": "suitlink-calibration", "version": 1, "routers": {
        "00000001": {"sensors": {"2": {"hard_iron_ut": [1, 2]}}}}}))
    with pytest.raises(CalibrationFileError, match="sensor 2"):
        load_calibrations(bad, 1)
    bad.write_text(json.dumps({"format": "suitlink-calibration", "version": 1, "routers": {
        "00000001": {"sensors": {"4": {"gyro_matrix": [[2, 0, 0], [0, 1, 0], [0, 0, 1]],
                                       "gyro_sigma": 0.004}}}}}))
    with pytest.raises(CalibrationFileError, match="sensor 4: gyro_matrix is not a calibration"):
        load_gyro_calibrations(bad, 1)
    # an accelerometer's entry stands on its own (its routine is off the body)
    acc = AccCalibration(np.array([0.05, -0.02, 0.01]), np.eye(3) * 0.999, 0.001, 0.0016, 18)
    save_calibrations(path, 0xBEEF, {}, acc={7: acc})
    assert sorted(load_calibrations(path, 0xBEEF)) == [3]  # no magnetometer for sensor 7
    got_a = load_acc_calibrations(path, 0xBEEF)
    assert sorted(got_a) == [7] and got_a[7].poses == 18
    np.testing.assert_allclose(got_a[7].bias_m_s2, acc.bias_m_s2)
    np.testing.assert_allclose(got_a[7].matrix, acc.matrix)
    bad.write_text(json.dumps({"format": "suitlink-calibration", "version": 1, "routers": {
        "00000001": {"sensors": {"6": {"acc_bias_m_s2": [3.0, 0, 0], "acc_matrix": np.eye(3).tolist(),
                                       "acc_sigma_m_s2": 0.002, "acc_residual_m_s2": 0.001,
                                       "acc_poses": 18}}}}}))
    with pytest.raises(CalibrationFileError, match="sensor 6: acc_bias_m_s2 or acc_matrix is not"):
        load_acc_calibrations(bad, 1)


def test_a_calibration_asked_for_at_start_counts_down_and_takes_that_pose() -> None:
    router = Router(lambda r: build_script("tpose:8", r), RouterConfig(rate_hz=RATE, seed=4))
    cable, clock = SimulatedCable(router), [0.0]
    daemon = Daemon(DaemonConfig("mem://suit3", rate_hz=RATE, start_calibration="tpose"),
                    clock=lambda: clock[0], link_factory=cable.factory)
    t = run_simulated(daemon, cable, clock, 2.0)
    words = daemon.status()["calibration_state"]
    assert daemon.pipeline.s2s is None and words.startswith("tpose in ")  # counting down
    assert any("arms straight out" in e for e in daemon.errors)  # what to do, said once
    run_simulated(daemon, cable, clock, 3.0, start=t)
    q = daemon.pipeline.quality
    daemon.close()
    assert q["pose"] == "tpose" and q["kind"] == "asked"
    assert q["device_time_us"] >= 3_000_000  # after the countdown, not at the first still moment


def test_a_body_that_never_stands_still_is_calibrated_roughly_and_says_so() -> None:
    plan = CalibrationPlan(auto_calibrate_s=1.5, give_up_s=8.0)
    moving = [plan.due(t, 0.0, False, None) for t in range(0, 9_400_000, 100_000)]
    assert moving[-1] is None and plan.refused is None  # 9.4 s of motion: still waiting
    assert plan.due(9_600_000, 0.0, False, None) == "npose" and plan.kind == "auto, not still"
    assert "moving body" in plan.words(9_600_000) and plan.refresh_pending
    upright = np.zeros(17)
    assert plan.due(11_000_000, 1.5, True, lambda: upright) is None  # a refresh waits 2 s
    assert plan.due(12_000_000, 2.5, True, lambda: upright) == "npose"  # refined when still
    assert plan.kind == "refresh" and plan.words(12_000_000) == ""


def test_a_refresh_keeps_the_output_frame_and_where_the_body_stands() -> None:
    from suitlink.emulator.router import default_device_info
    from suitlink.emulator.sensors import Suit
    from suitlink.host.pipeline import Pipeline
    from suitlink.protocol import OrientationFrame

    suit = Suit(build_script("npose:2,walk:4,npose:4", 50.0), seed=6)
    pipe = Pipeline(auto_calibrate_s=1.0)
    pipe.configure(default_device_info(50))
    poses = []
    for k in range(suit.clip.frames):
        if k == 320:  # as if a magnetometer calibration had just been accepted
            pipe.plan.refresh_pending = True
        q = np.round(suit.q_sensor[k] * (1 << 30)).astype(np.int64)
        poses.append(pipe.push(OrientationFrame.from_slots(q), k, k * 20_000, None, 0.0))
    assert pipe.plan.refreshes == 1 and pipe.quality["kind"] == "refresh"
    at = int(pipe.quality["device_time_us"]) // 20_000  # type: ignore[call-overload]
    before, after = poses[at - 1], poses[at]
    assert before is not None and after is not None
    assert np.linalg.norm(before.root_m[:2]) > 3.0  # it walked away from the origin ...
    np.testing.assert_allclose(after.root_m, before.root_m, atol=0.01)  # ... and stays there
    np.testing.assert_array_equal(after.world, before.world)  # the output frame did not turn
    assert abs(float(pipe.quality["facing_deg"]) - 90.0) < 1e-9  # type: ignore[arg-type]


def test_a_router_clock_that_starts_again_restarts_the_wait() -> None:
    plan = CalibrationPlan(auto_calibrate_s=1.5)
    assert plan.due(50_000_000, 0.0, False, None) is None  # joined a router up for 50 s
    plan.ask("npose", 50_000_000, countdown_s=3.0)
    assert plan.due(100_000, 0.0, False, None) is None  # it rebooted: its clock is back at 0
    assert plan.request is None and "restarted" in (plan.refused or "")
    assert plan.due(1_700_000, 1.2, False, None) == "npose"  # 1.5 s on the new clock, still


@pytest.mark.parametrize("mend", [True, False])
def test_a_magnetometer_calibrated_after_the_pose_mends_its_mount(
        mend: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """The body calibrated in the first N-pose, the magnetometers only during the routine
    after it, and no N-pose to refresh on: each sensor's mount is taken again with the heading
    its newly calibrated field gives at the pose. Without that (``mend=False``: the mechanism
    switched off, to show the test can fail) the calibrated sensors' segments keep the heading
    errors of the uncalibrated field for the rest of the take."""
    from suitlink.emulator.router import default_device_info
    from suitlink.emulator.sensors import Suit
    from suitlink.host.pipeline import Pipeline
    from suitlink.protocol import RawFrame

    suit = Suit(build_script("npose:3,magcal:16,walk:4", 50.0), seed=3)
    pipe = Pipeline(auto_calibrate_s=1.0)
    pipe.configure(default_device_info(50))
    pipe.frame_tap = []
    if not mend:
        monkeypatch.setattr(pipe, "_rehead", lambda accepted: None)
    sensed = list(SENSOR_SEGMENTS)
    errors = []
    for k in range(suit.clip.frames):
        s = suit.sample(k)
        pose = pipe.push(RawFrame.from_slots(s.counts), k, k * 20_000, None, 0.0)
        if k >= suit.clip.frames - 100:  # the last 2 s of the walk
            assert pose is not None and pose.calibrated
            errors.append(angle_between(mul(conj(pose.world), pose.q_global)[sensed],
                                        s.q_segment[sensed]))
    assert pipe.plan.refreshes == 0 and len(pipe.calibration_log) == 1  # one pose only
    rmse = np.degrees(np.sqrt(np.mean(np.square(errors), axis=0)))
    calibrated = pipe.magcal.calibrated
    assert calibrated.sum() >= 12
    turned = {sensor for _, sensor, _ in pipe.heading_log}
    if mend:
        assert turned == set(np.flatnonzero(calibrated))
        assert np.median(rmse[calibrated]) < 2.0, np.round(rmse, 1)
    else:
        assert not turned and np.median(rmse[calibrated]) > 2.5, np.round(rmse, 1)


@pytest.mark.parametrize("aiding", [True, False])
def test_the_pelvis_acceleration_by_the_feet_comes_off_every_accelerometer(
        aiding: bool) -> None:
    """A walk with ideal sensors (what is left is the filter's own error): once the body is
    calibrated, the pipeline takes the pelvis's acceleration, from the last three roots the feet
    gave, off each sensor's accelerometer before the filter, and the sensors' tilt error falls
    well below what the same walk leaves without it (``pelvis_aiding=False``)."""
    from suitlink.emulator.router import default_device_info
    from suitlink.emulator.sensors import SensorErrors, Suit
    from suitlink.fusion.quaternion import rotate_inverse
    from suitlink.host.pipeline import Pipeline
    from suitlink.protocol import RawFrame

    suit = Suit(build_script("npose:2,walk:10", 100.0), errors=SensorErrors.ideal(), seed=5)
    pipe = Pipeline(auto_calibrate_s=1.0)
    pipe.configure(default_device_info(100))
    pipe.pelvis_aiding = aiding
    pipe.filter_tap = []
    up = np.array([0.0, 0.0, 1.0])
    tilt = []
    for k in range(suit.clip.frames):
        s = suit.sample(k)
        pipe.push(RawFrame.from_slots(s.counts), k, k * 10_000, None, 0.0)
        if k >= 500:  # the walk, from its fourth second
            est = rotate_inverse(pipe.ekf.state.q, up)
            true = rotate_inverse(s.q_sensor, up)
            tilt.append(np.arccos(np.clip(np.sum(est * true, axis=1), -1.0, 1.0)))
    rms = float(np.degrees(np.sqrt(np.mean(np.square(tilt)))))
    taken = np.array([x[4] for x in pipe.filter_tap[300:]])  # the accelerometer as filtered
    raw = np.array([RawFrame.from_slots(suit.sample(k).counts).to_slots()[0][:, 0:3]
                    for k in range(300, suit.clip.frames)], np.float64)
    moved = np.abs(taken - raw * default_device_info(100).acc_lsb_g * 9.80665).max()
    if aiding:  # 0.15° here
        assert moved > 1.0 and rms < 0.3, (moved, rms)  # m/s² taken off; degrees
    else:  # 0.57° (1.02° with the accelerometer's rate gain at 0.1 and no tilt rate noise)
        assert moved == 0.0 and rms > 0.4, (moved, rms)


def test_a_gyroscope_is_fitted_again_as_the_buffer_holds_more_of_the_routine(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Every GYRO_REFIT_S each calibrated sensor's gyroscope fit is updated with the samples
    buffered since it (a Bayesian step, the fit in use as the prior), so a sensor fitted early
    in the routine (little turned yet) ends better known than it would without: against the
    same run with the updates switched off (the interval made endless); a sensor whose first
    fit was refused gets one."""
    from suitlink.emulator.router import default_device_info
    from suitlink.emulator.sensors import Suit
    from suitlink.host import pipeline as pl
    from suitlink.protocol import RawFrame

    suit = Suit(build_script("npose:3,magcal:16,npose:4", 50.0), seed=2)
    frames = [RawFrame.from_slots(suit.sample(k).counts) for k in range(suit.clip.frames)]
    sigma = {}
    refitted: set[int] = set()
    on, off = pl.GYRO_REFIT_S, 1e9  # off: never within the take
    for every in (on, off):
        monkeypatch.setattr(pl, "GYRO_REFIT_S", every)
        pipe = pl.Pipeline(auto_calibrate_s=1.0)
        pipe.configure(default_device_info(50))
        for k, f in enumerate(frames):
            pipe.push(f, k, k * 20_000, None, 0.0)
        sigma[every] = {i: st.calibration.sigma_max for i, st in enumerate(pipe.gyrocal.state)
                        if st.calibration is not None}
        if every == on:
            refitted = set(pipe.gyro_accepted)
    # (a sensor whose first fit turned too little gets one later, too)
    assert refitted and sigma[off].keys() <= sigma[on].keys()
    both = refitted & sigma[off].keys()
    # information only grows (a direction the newer samples did not excite keeps its σ)
    assert all(sigma[on][i] <= sigma[off][i] * (1 + 1e-6) for i in both)
    assert sum(sigma[on][i] < 0.95 * sigma[off][i] for i in both) >= 3
