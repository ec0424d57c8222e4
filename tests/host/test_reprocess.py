"""Offline reprocessing: a raw capture, its sensors calibrated again on the whole take and
smoothed over it, beats the causal filter on the same samples, scored against the emulator's
truth; the command writes BVH and take files and refuses what it cannot use."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from bvh import Bvh

from suitlink.cli import main
from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig, default_device_info
from suitlink.emulator.sim import SimulatedCable
from suitlink.formats.calfile import load_calibrations, load_gyro_calibrations, save_calibrations
from suitlink.formats.take import load_take
from suitlink.fusion.acccal import AccCalibration
from suitlink.fusion.quaternion import angle_between
from suitlink.fusion.skeleton import SENSOR_SEGMENTS
from suitlink.host.daemon import Daemon, DaemonConfig
from suitlink.host.reprocess import ReprocessError, ReprocessReport, reprocess
from support.hosting import run_simulated

pytestmark = pytest.mark.xdist_group("reprocess")
RATE = 50


def _record(d: Path, script: str, seed: int, seconds: float) -> dict[str, np.ndarray]:
    """The daemon on the emulated suit playing ``script``, its capture and live poses written
    to ``d`` (take.slcap, live.npz); returns the emulator's truth."""
    router = Router(lambda r: build_script(script, r),
                    RouterConfig(rate_hz=RATE, seed=seed, record_truth=True))
    cable, clock = SimulatedCable(router), [0.0]
    daemon = Daemon(DaemonConfig("mem://suit", rate_hz=RATE, capture=d / "take.slcap",
                                 poses=d / "live.npz"),
                    clock=lambda: clock[0], link_factory=cable.factory)
    run_simulated(daemon, cable, clock, seconds)
    daemon.close()
    return {k: np.asarray(v) for k, v in router.truth.items()}


@pytest.fixture(scope="module")
def take(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """A short take with no magnetometer routine, reprocessed on the live calibrations."""
    d = tmp_path_factory.mktemp("reprocess")
    truth = _record(d, "npose:2.5,walk:4,arms:4,npose:1", 7, 11.5)
    reprocess(d / "take.slcap", d / "first.npz", recalibrate=False)
    reprocess(d / "take.slcap", d / "skeleton.npz", recalibrate=False, skeleton_pass=True)
    return {"dir": d, "truth": truth}


@pytest.fixture(scope="module")
def routine(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """A take after a (short) magnetometer routine: the live run calibrates the field from the
    routine's cells; reprocess fits it again on the whole take."""
    d = tmp_path_factory.mktemp("routine")
    truth = _record(d, "npose:2,magcal:14,npose:2,walk:4,arms:3", 3, 25.5)
    kept = reprocess(d / "take.slcap", d / "kept.npz", recalibrate=False)
    refit = reprocess(d / "take.slcap", d / "refit.npz", save_calibration=d / "cal.json")
    return {"dir": d, "truth": truth, "kept": kept, "refit": refit}


def _errors(take_file: Path, truth: dict[str, np.ndarray], after_us: int = -1) -> np.ndarray:
    """Each calibrated pose's error (degrees) on the sensed segments against the truth of the
    same sample, for poses after device time ``after_us``."""
    tk = load_take(take_file)
    row = {int(s): i for i, s in enumerate(truth["seq"])}
    keep = [k for k in np.flatnonzero(tk["calibrated"])
            if int(tk["seq"][k]) in row and int(tk["time_us"][k]) > after_us]
    q_true = truth["q_segment"][[row[int(tk["seq"][k])] for k in keep]]
    q_est = tk["q_segment"][keep].astype(np.float64)
    return np.degrees(angle_between(q_est, q_true))[:, list(SENSOR_SEGMENTS)]


def test_the_smoothed_take_beats_the_causal_filter(routine: dict[str, object]) -> None:
    """After the routine: the live poses against reprocess's (its default: the sensors
    calibrated again on the whole take, then smoothed)."""
    d, truth = routine["dir"], routine["truth"]
    assert isinstance(d, Path) and isinstance(truth, dict)
    rms_live, rms_smooth = (_late_rms(d / name, truth) for name in ("live.npz", "refit.npz"))
    assert rms_smooth < rms_live - 0.1, (rms_smooth, rms_live)


def test_the_command_writes_bvh_and_refuses_what_it_cannot_use(
        take: dict[str, object], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = take["dir"]
    assert isinstance(d, Path)
    # the live calibrations kept: the whole take's are the routine fixture's to test
    assert main(["reprocess", str(d / "take.slcap"), str(tmp_path / "s.bvh"),
                 "--bvh-names", "mixamo", "--keep-calibration"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    mocap = Bvh((tmp_path / "s.bvh").read_text())
    assert mocap.nframes == out["poses"] > 350 and out["calibrations"] >= 1
    assert mocap.get_joints_names()[0] == "mixamorig:Hips"
    assert abs(mocap.frame_time - 1 / RATE) < 1e-9
    with pytest.raises(ReprocessError, match=r"write \.bvh or \.npz"):
        reprocess(d / "take.slcap", tmp_path / "s.csv")
    (tmp_path / "junk.slcap").write_bytes(b"not a capture at all")
    assert main(["reprocess", str(tmp_path / "junk.slcap"), str(tmp_path / "x.bvh")]) == 2
    assert "suitlink reprocess:" in capsys.readouterr().err


def test_the_live_runs_accelerometer_calibrations_serve_every_pass(
        take: dict[str, object], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = take["dir"]
    assert isinstance(d, Path)
    calfile = tmp_path / "calibration.json"
    # the pelvis's accelerometer read 0.15 m/s² too much along its x, by the file
    skewed = AccCalibration(np.array([0.15, 0.0, 0.0]), np.eye(3), 0.001, 0.0016, 18)
    save_calibrations(calfile, RouterConfig().serial, {}, acc={0: skewed})
    assert main(["reprocess", str(d / "take.slcap"), str(tmp_path / "acc.npz"),
                 "--calibration", str(calfile)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["recalibrated"]["accelerometers_from_file"] == 1
    # the live calibrations kept, the file's accelerometer in: only the pelvis moves (a little:
    # the body calibration takes up the constant tilt, the rest shows as the pelvis turns)
    reprocess(d / "take.slcap", tmp_path / "kept.npz", recalibrate=False, calibration_file=calfile)
    a, b = load_take(tmp_path / "kept.npz"), load_take(d / "first.npz")
    turned = np.degrees(angle_between(a["q_segment"], b["q_segment"])).max(axis=0)
    arm = SENSOR_SEGMENTS[4]
    assert turned[0] > 0.03 and turned[arm] < 0.1 * turned[0], (turned[0], turned[arm])
    with pytest.raises(ReprocessError, match="no such calibration file"):
        reprocess(d / "take.slcap", tmp_path / "x.npz", calibration_file=tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("[]")
    with pytest.raises(ReprocessError, match="not a suitlink calibration file"):
        reprocess(d / "take.slcap", tmp_path / "x.npz", calibration_file=tmp_path / "bad.json")


def test_the_skeletons_linear_acceleration_makes_the_second_pass_better(
        take: dict[str, object]) -> None:
    """The second pass, each accelerometer less the linear acceleration the first pass's
    skeleton gives it, against the first pass alone (both with the live calibrations)."""
    d, truth = take["dir"], take["truth"]
    assert isinstance(d, Path) and isinstance(truth, dict)
    first, second = _errors(d / "first.npz", truth), _errors(d / "skeleton.npz", truth)
    assert len(first) == len(second)
    rms_first, rms_second = (float(np.sqrt(np.mean(e ** 2))) for e in (first, second))
    assert rms_second < rms_first - 0.03, (rms_second, rms_first)


def test_the_whole_takes_sensor_calibrations_beat_the_routines(
        routine: dict[str, object]) -> None:
    """Refitting every magnetometer and gyroscope on the whole take, with the smoothed tilt,
    then replaying with them from the first sample, against the same smoother on the
    calibrations the live run learnt from the routine: scored after the routine."""
    d, truth, kept, refit = (routine[k] for k in ("dir", "truth", "kept", "refit"))
    assert isinstance(d, Path) and isinstance(truth, dict)
    assert isinstance(kept, ReprocessReport) and isinstance(refit, ReprocessReport)
    assert kept.sensors is None
    sensors = refit.sensors
    assert sensors is not None and sum(c is not None for c in sensors.mag) >= 12, sensors.kept
    assert sensors.gyro.shape == (17, 3, 3) and not np.allclose(sensors.gyro, np.eye(3))
    rms_kept, rms_refit = (_late_rms(d / name, truth) for name in ("kept.npz", "refit.npz"))
    assert rms_refit < rms_kept - 0.05, (rms_refit, rms_kept)


def _late_rms(take_file: Path, truth: dict[str, np.ndarray]) -> float:
    """RMS error over the sensed segments of a take file's poses after the routine and the
    N-pose that follows it (19.5 s into the ``routine`` take)."""
    e = _errors(take_file, truth, int(truth["time_us"][0]) + 19_500_000)
    assert len(e) > 250, len(e)
    return float(np.sqrt(np.mean(e ** 2)))


def test_the_whole_takes_calibrations_are_saved_for_the_next_run(
        routine: dict[str, object], tmp_path: Path) -> None:
    """--save-calibration writes them to the calibration file under the capture's router, as
    the daemon reads it; a daemon started with that file begins the next take with them."""
    d, refit = routine["dir"], routine["refit"]
    assert isinstance(d, Path) and isinstance(refit, ReprocessReport)
    sensors = refit.sensors
    assert sensors is not None
    serial = default_device_info(RATE).serial
    mags, gyros = load_calibrations(d / "cal.json", serial), \
        load_gyro_calibrations(d / "cal.json", serial)
    want = {i for i, c in enumerate(sensors.mag) if c is not None}
    assert set(mags) == want and set(gyros) <= want and len(gyros) >= 12
    for i in want:
        np.testing.assert_allclose(mags[i].soft_iron, sensors.mag[i].soft_iron, atol=1e-6)
    for i, (g, sigma) in gyros.items():
        np.testing.assert_allclose(g, sensors.gyro[i], atol=1e-6)
        assert sigma == pytest.approx(sensors.gyro_sigma[i], abs=1e-6)
    # the next run: loaded before the first sample
    router = Router(lambda r: build_script("npose:2", r), RouterConfig(rate_hz=RATE, seed=3))
    cable, clock = SimulatedCable(router), [0.0]
    daemon = Daemon(DaemonConfig("mem://suit", rate_hz=RATE, calibration_file=d / "cal.json"),
                    clock=lambda: clock[0], link_factory=cable.factory)
    run_simulated(daemon, cable, clock, 1.0)
    daemon.close()
    states = daemon.pipeline.magcal.state
    assert {i for i, st in enumerate(states) if st.source == "file"} == want
    np.testing.assert_allclose(daemon.pipeline.gyrocal.matrix[sorted(gyros)],
                               sensors.gyro[sorted(gyros)], atol=1e-6)
    with pytest.raises(ReprocessError, match="keep-calibration"):
        reprocess(d / "take.slcap", tmp_path / "x.npz", recalibrate=False,
                  save_calibration=tmp_path / "c.json")
