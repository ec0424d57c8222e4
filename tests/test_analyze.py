"""`suitlink analyze`: the paper's table between recordings of every kind, with a known offset
as the oracle, trend plots, and clear errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.sim import SimulatedCable
from suitlink.host.analysis import AnalyzeError, compare, load_recording
from suitlink.host.daemon import Daemon, DaemonConfig
from support.hosting import run_simulated

pytestmark = pytest.mark.xdist_group("analyze")  # shared fixtures: computed once, on one worker

SMALL = """HIERARCHY
ROOT Hips
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT LeftShoulder
  {{
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {{
      OFFSET 0 10 0
    }}
  }}
}}
MOTION
Frames: {n}
Frame Time: {dt}
{rows}
"""


def small_bvh(path: Path, fps: float, seconds: float, roll_offset: float = 0.0,
              delay_s: float = 0.0) -> Path:
    t = np.arange(int(seconds * fps)) / fps - delay_s
    rows = "\n".join(f"0 90 0 {5 * np.sin(tt):.5f} {30 * np.sin(2 * tt) + roll_offset:.5f} 0 "
                     f"0 {40 * np.sin(1.3 * tt):.5f} 0" for tt in t)
    path.write_text(SMALL.format(n=t.size, dt=1 / fps, rows=rows))
    return path


def test_a_known_offset_is_measured(tmp_path: Path) -> None:
    ref = load_recording(small_bvh(tmp_path / "a.bvh", 120, 6))
    same = compare(ref, ref)
    assert same["rmse_deg"] < 1e-6 and same["max_deg"] < 1e-6
    # 2° more about X on the root only; X is the second channel (ZXY): the Euler roll of the
    # bone moves by about that, the other bones not at all
    off = load_recording(small_bvh(tmp_path / "b.bvh", 60, 6, roll_offset=2.0))
    r = compare(ref, off, fps=24)
    assert 0.5 < r["bones"]["Hips"]["roll"]["max_deg"] < 3.0
    assert r["bones"]["LeftShoulder"]["pitch"]["max_deg"] < 1e-3
    assert set(r) >= {"rmse_deg", "max_deg", "bones", "frames", "fps"}


def test_recordings_are_aligned_in_time(tmp_path: Path) -> None:
    ref = load_recording(small_bvh(tmp_path / "a.bvh", 120, 8))
    late = load_recording(small_bvh(tmp_path / "b.bvh", 120, 8, delay_s=0.5))
    r = compare(ref, late, fps=24)
    assert abs(abs(r["lag_s"]) - 0.5) < 0.05 and r["max_deg"] < 1.0


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """One simulated take, shared: its capture, its BVH and the emulator's truth."""
    tmp_path = tmp_path_factory.mktemp("take")
    router = Router(lambda r: build_script("npose:2,walk:6", r),
                    RouterConfig(rate_hz=100, record_truth=True))
    cable = SimulatedCable(router)
    clock = [0.0]
    daemon = Daemon(DaemonConfig("mem://suit", capture=tmp_path / "take.slcap",
                                 record_bvh=tmp_path / "take.bvh", bvh_fps=24),
                    clock=lambda: clock[0], link_factory=cable.factory)
    run_simulated(daemon, cable, clock, 7.0)
    daemon.close()
    router.save_truth(tmp_path / "truth.npz")
    return tmp_path / "take.slcap", tmp_path / "take.bvh", tmp_path / "truth.npz"


def test_a_capture_and_its_bvh_agree(live: tuple[Path, Path, Path]) -> None:
    cap, bvh, truth = live
    r = compare(load_recording(bvh), load_recording(cap), fps=24)
    # the same poses; the BVH took the first pose at or after each 1/24 s (up to 10 ms late)
    assert r["rmse_deg"] < 0.5
    t = compare(load_recording(truth), load_recording(cap), fps=24,
                bones=["LeftUpperLeg", "LeftLowerLeg", "T8"])
    assert 0.0 < t["rmse_deg"] < 20.0  # fusion error against the emulator's truth


def test_the_command_writes_the_table_the_json_and_the_plots(
        tmp_path: Path, live: tuple[Path, Path, Path]) -> None:
    cap, bvh, _ = live
    r = subprocess.run([sys.executable, "-m", "suitlink", "analyze", str(bvh), str(cap), "--json",
                        str(tmp_path / "r.json"), "--plot", str(tmp_path / "plots")],
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    assert isinstance(report["rmse_deg"], float) and isinstance(report["max_deg"], float)
    assert "all bones: RMSE" in r.stdout
    for name in ("LeftShoulder_roll.png", "LeftUpperLeg_roll.png"):
        png = (tmp_path / "plots" / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_clear_errors(tmp_path: Path) -> None:
    a = load_recording(small_bvh(tmp_path / "a.bvh", 24, 3))
    with pytest.raises(AnalyzeError, match="only 24 fps"):
        compare(a, a, fps=60)
    from suitlink.host.analysis import Recording

    other = Recording("x", 24, ("Root", "Arm"), np.tile([1.0, 0, 0, 0], (50, 2, 1)))
    with pytest.raises(AnalyzeError, match="share no bone"):
        compare(a, other)
    (tmp_path / "junk.txt").write_text("hello")
    with pytest.raises(AnalyzeError, match="not a BVH, a ground truth"):
        load_recording(tmp_path / "junk.txt")
    (tmp_path / "cut.bvh").write_text((tmp_path / "a.bvh").read_text()[:-40])
    with pytest.raises(AnalyzeError, match=r"cut\.bvh:"):
        load_recording(tmp_path / "cut.bvh")
