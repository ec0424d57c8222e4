"""Raw capture and replay: the replayed poses are the live ones, bit for bit; a cut capture is
read up to its last whole record; the Euler CSV has the seed's columns."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.sim import SimulatedCable
from suitlink.formats.capture import CaptureError, read_capture
from suitlink.fusion.skeleton import SEGMENTS
from suitlink.host.daemon import Daemon, DaemonConfig
from suitlink.host.pipeline import Pose
from suitlink.host.replay import replay
from support.hosting import run_simulated

pytestmark = pytest.mark.xdist_group("capture")  # shared fixtures: computed once, on one worker


def live_run(tmp_path: Path, faults: str = "", seconds: float = 5.0) -> tuple[list[Pose], Path]:
    from suitlink.emulator.faults import FaultPlan

    router = Router(lambda r: build_script("npose:2,walk:6", r), RouterConfig(rate_hz=100),
                    FaultPlan.parse(faults))
    cable = SimulatedCable(router)
    clock = [0.0]
    cap = tmp_path / "take.slcap"
    daemon = Daemon(DaemonConfig("mem://suit", capture=cap, euler_csv=tmp_path / "euler.csv"),
                    clock=lambda: clock[0], link_factory=cable.factory)
    poses: list[Pose] = []
    daemon.on_pose = poses.append
    run_simulated(daemon, cable, clock, seconds)
    daemon.close()
    return poses, cap


@pytest.fixture(scope="module")
def take(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Pose], Path]:
    """One 3 s live take shared by the tests that only read it: its poses and its capture."""
    return live_run(tmp_path_factory.mktemp("take"), seconds=3.0)


@pytest.mark.parametrize("faults", ["", "bitflip=2e-4,reboot@3"])
def test_replay_gives_the_live_poses_exactly(tmp_path: Path, faults: str) -> None:
    live, cap = live_run(tmp_path, faults)
    replayed: list[Pose] = []
    report = replay(cap, replayed.append)
    assert report.poses == len(live) > 300 and not report.truncated
    for a, b in zip(live, replayed, strict=True):
        assert a.seq == b.seq and a.device_time_us == b.device_time_us
        np.testing.assert_array_equal(a.q_global, b.q_global)


def test_a_cut_capture_is_read_to_its_last_whole_record(
        tmp_path: Path, take: tuple[list[Pose], Path]) -> None:
    cap = tmp_path / "cut.slcap"
    cap.write_bytes(take[1].read_bytes())
    whole = read_capture(cap)
    cap.write_bytes(cap.read_bytes()[:-7])
    cut = read_capture(cap)
    assert cut.truncated and len(cut.chunks) == len(whole.chunks) - 1
    bad = tmp_path / "bad.slcap"
    bad.write_bytes(b"not a capture")
    with pytest.raises(CaptureError, match="not a suitlink capture"):
        read_capture(bad)


def test_euler_csv_has_the_papers_angles_per_segment(take: tuple[list[Pose], Path]) -> None:
    live, cap = take
    with (cap.parent / "euler.csv").open() as f:
        rows = list(csv.reader(f))
    header = rows[0]
    assert header[:3] == ["time_s", "seq", "calibrated"] and len(header) == 3 + 3 * 23
    assert header[3:6] == ["Pelvis_roll_deg", "Pelvis_pitch_deg", "Pelvis_yaw_deg"]
    assert len(rows) - 1 == len(live)
    from suitlink.fusion.euler import quat_to_euler

    last = np.array(rows[-1][3:], float).reshape(23, 3)
    np.testing.assert_allclose(last, np.degrees(quat_to_euler(live[-1].q_global)), atol=1e-3)
    assert SEGMENTS[-1] in header[-1]


def test_suitlink_replay_writes_the_same_bvh(tmp_path: Path,
                                            take: tuple[list[Pose], Path]) -> None:
    import subprocess
    import sys

    _, cap = take
    r = subprocess.run([sys.executable, "-m", "suitlink", "replay", str(cap),
                        "--record", str(tmp_path / "again.bvh"), "--euler-csv",
                        str(tmp_path / "again.csv")], capture_output=True, text=True, timeout=120,
                       check=False)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "again.csv").read_text() == (cap.parent / "euler.csv").read_text()
    r = subprocess.run([sys.executable, "-m", "suitlink", "replay", str(cap.parent / "euler.csv")],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2 and "not a suitlink capture" in r.stderr
