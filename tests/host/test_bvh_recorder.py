"""The BVH recorder: read back by an independent BVH library (PyPI ``bvh``), its rotations
compared with what was streamed, and the file valid when the writer dies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from bvh import Bvh
from scipy.spatial.transform import Rotation

from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.sim import SimulatedCable
from suitlink.fusion import quaternion as qt
from suitlink.fusion.skeleton import PARENTS, SEGMENTS
from suitlink.host.bvh_recorder import BvhRecorder
from suitlink.host.daemon import Daemon, DaemonConfig

BODY_TO_BVH = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def record(path: Path, seconds: float = 6.0, fps: float | None = 24.0,  # type: ignore[no-untyped-def]
           rate: int = 100):
    router = Router(lambda r: build_script("npose:2,walk:6,arms:4", r), RouterConfig(rate_hz=rate))
    cable = SimulatedCable(router)
    clock = [0.0]
    daemon = Daemon(DaemonConfig("mem://suit", rate_hz=rate, record_bvh=path, bvh_fps=fps),
                    clock=lambda: clock[0], link_factory=cable.factory)
    poses = []
    t = 0.0
    while t < seconds:
        t += 0.005
        clock[0] = t
        cable.advance(t)
        n = daemon.recorder.frames if daemon.recorder else 0
        daemon.step(t)
        if daemon.recorder and daemon.recorder.frames > n:
            poses.append(daemon.last_pose)
    frames = daemon.recorder.frames if daemon.recorder else 0
    daemon.close()
    return poses, frames


def test_an_independent_library_reads_what_was_streamed(tmp_path: Path) -> None:
    path = tmp_path / "take.bvh"
    poses, frames = record(path)
    with path.open() as f:
        mocap = Bvh(f.read())
    assert mocap.nframes == frames == len(poses) > 80  # 24 fps over ~4 calibrated seconds
    assert mocap.frame_time == pytest.approx(1 / 24, abs=1e-6)
    assert mocap.get_joints_names() == list(SEGMENTS)
    for i, name in enumerate(SEGMENTS[1:], start=1):
        assert mocap.joint_parent(name).name == SEGMENTS[PARENTS[i]]
    # rotations: the file's ZXY angles rebuild each streamed local rotation (in BVH axes)
    for k in (0, len(poses) // 2, len(poses) - 1):
        for name in ("LeftLowerLeg", "RightForeArm", "T8", "Head"):
            zxy = mocap.frame_joint_channels(k, name, ["Zrotation", "Xrotation", "Yrotation"])
            got = Rotation.from_euler("ZXY", zxy, degrees=True).as_matrix()
            want = BODY_TO_BVH @ qt.to_matrix(poses[k].q_local[SEGMENTS.index(name)]) @ BODY_TO_BVH.T
            np.testing.assert_allclose(got, want, atol=1e-3)


def test_a_killed_writer_leaves_a_readable_file(tmp_path: Path) -> None:
    path = tmp_path / "cut.bvh"
    rec = BvhRecorder(path)
    from suitlink.host.pipeline import Pose

    q = np.tile([1.0, 0, 0, 0], (23, 1))
    for k in range(10):
        rec.offer(Pose(k, k * 50_000, None, 0.0, q, q, np.zeros(3), True, False,
                       np.ones(17, bool), np.zeros(17, np.uint8)))
    # no close(): the process died; the header already counts the flushed frames
    with path.open() as f:
        assert Bvh(f.read()).nframes == 10
    with path.open("a") as f:
        f.write("1.0 2.0 3.0")  # and half a line of the next one
    assert BvhRecorder.repair(path) == 10
    with path.open() as f:
        assert Bvh(f.read()).nframes == 10


def test_bad_recorder_settings(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="frame rate"):
        BvhRecorder(tmp_path / "x.bvh", fps=0)
    with pytest.raises(ValueError, match="cannot record there"):
        BvhRecorder(tmp_path / "no" / "such" / "dir.bvh")


def test_by_default_the_take_is_recorded_at_the_sensors_rate(tmp_path: Path) -> None:
    path = tmp_path / "take.bvh"
    _, frames = record(path, seconds=4.0, fps=None, rate=120)
    with path.open() as f:
        mocap = Bvh(f.read())
    assert abs(mocap.frame_time - 1 / 120) < 1e-8
    # every calibrated pose is a frame: from calibration at 1.5 s to 4 s at 120 Hz
    assert mocap.nframes == frames and 280 <= frames <= 300
