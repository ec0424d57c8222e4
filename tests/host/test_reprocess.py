"""Offline reprocessing: a raw capture smoothed over the whole take beats the causal filter on
the same samples, scored against the emulator's truth; the command writes BVH and take files
and refuses what it cannot use."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from bvh import Bvh

from suitlink.cli import main
from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.sim import SimulatedCable
from suitlink.formats.take import load_take
from suitlink.fusion.quaternion import angle_between
from suitlink.fusion.skeleton import SENSOR_SEGMENTS
from suitlink.host.daemon import Daemon, DaemonConfig
from suitlink.host.reprocess import ReprocessError, reprocess
from support.hosting import run_simulated

pytestmark = pytest.mark.xdist_group("reprocess")
RATE = 50


@pytest.fixture(scope="module")
def take(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    d = tmp_path_factory.mktemp("reprocess")
    router = Router(lambda r: build_script("npose:2.5,walk:4,arms:4,npose:1", r),
                    RouterConfig(rate_hz=RATE, seed=7, record_truth=True))
    cable, clock = SimulatedCable(router), [0.0]
    daemon = Daemon(DaemonConfig("mem://suit", rate_hz=RATE, capture=d / "take.slcap",
                                 poses=d / "live.npz"),
                    clock=lambda: clock[0], link_factory=cable.factory)
    run_simulated(daemon, cable, clock, 11.5)
    daemon.close()
    report = reprocess(d / "take.slcap", d / "smooth.npz")
    reprocess(d / "take.slcap", d / "first.npz", skeleton_pass=False)
    return {"dir": d, "truth": {k: np.asarray(v) for k, v in router.truth.items()},
            "report": report}


def _errors(take_file: Path, truth: dict[str, np.ndarray]) -> np.ndarray:
    tk = load_take(take_file)
    row = {int(s): i for i, s in enumerate(truth["seq"])}
    keep = [k for k in np.flatnonzero(tk["calibrated"]) if int(tk["seq"][k]) in row]
    q_true = truth["q_segment"][[row[int(tk["seq"][k])] for k in keep]]
    q_est = tk["q_segment"][keep].astype(np.float64)
    return np.degrees(angle_between(q_est, q_true))[:, list(SENSOR_SEGMENTS)]


def test_the_smoothed_take_beats_the_causal_filter(take: dict[str, object]) -> None:
    d, truth = take["dir"], take["truth"]
    assert isinstance(d, Path) and isinstance(truth, dict)
    live, smooth = _errors(d / "live.npz", truth), _errors(d / "smooth.npz", truth)
    assert len(smooth) >= 0.9 * len(live) > 350  # the same take, calibrated from the same sample
    rms_live, rms_smooth = (float(np.sqrt(np.mean(e ** 2))) for e in (live, smooth))
    # most of either error here is the heading the uncalibrated magnetometers gave the calibration
    # (no routine in so short a take), the same for both; what the smoother removes is the rest
    assert rms_smooth < rms_live - 0.03, (rms_smooth, rms_live)


def test_the_command_writes_bvh_and_refuses_what_it_cannot_use(
        take: dict[str, object], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = take["dir"]
    assert isinstance(d, Path)
    assert main(["reprocess", str(d / "take.slcap"), str(tmp_path / "s.bvh"),
                 "--bvh-names", "mixamo"]) == 0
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


def test_the_skeletons_linear_acceleration_makes_the_second_pass_better(
        take: dict[str, object]) -> None:
    """The second pass, each accelerometer less the linear acceleration the first pass's
    skeleton gives it, against the first pass alone (``skeleton_pass=False``)."""
    d, truth = take["dir"], take["truth"]
    assert isinstance(d, Path) and isinstance(truth, dict)
    first, second = _errors(d / "first.npz", truth), _errors(d / "smooth.npz", truth)
    assert len(first) == len(second)
    rms_first, rms_second = (float(np.sqrt(np.mean(e ** 2))) for e in (first, second))
    assert rms_second < rms_first - 0.03, (rms_second, rms_first)
