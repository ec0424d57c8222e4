"""The BVH recorder's file through Blender's own importer (the `bpy` module, its bundled
io_anim_bvh add-on): every joint of a known motion where forward kinematics puts it, in
Blender's axes, for the default and a folded preset. Blender runs in a child process, in the
Python named by $SUITLINK_BLENDER_PYTHON (a venv of its own: bpy pins an older numpy), or in
this one if it has bpy; skipped, with the reason, where neither has it (.ci/run installs it;
`pip install bpy` on Python 3.11)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from suitlink.emulator.motion import build_script
from suitlink.fusion.skeleton import SEGMENTS, BodyModel, forward_kinematics, local_rotations
from suitlink.host.bvh_recorder import PRESETS, BvhRecorder
from suitlink.host.pipeline import Pose


def _blender_python() -> str | None:
    for exe in (os.environ.get("SUITLINK_BLENDER_PYTHON"), sys.executable):
        if exe and subprocess.run([exe, "-c", "import bpy"], capture_output=True,
                                  timeout=120, check=False).returncode == 0:
            return exe
    return None


BLENDER = _blender_python()
pytestmark = [pytest.mark.skipif(BLENDER is None, reason="Blender as a Python module (bpy) is "
                                 "not installed here nor in $SUITLINK_BLENDER_PYTHON (pip install "
                                 "bpy, Python 3.11); .ci/run installs it when it can"),
              pytest.mark.xdist_group("blender")]
MODEL = BodyModel.from_height(1.75)
ENU_TO_BVH = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
#: Blender's importer with its defaults (forward −Z, up Y): BVH (x, y, z) → Blender (x, −z, y)
BVH_TO_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
# run in a child process: bpy is a whole Blender, which should not share the test worker
SCRIPT = """
import sys, json, bpy, addon_utils
addon_utils.enable("io_anim_bvh", default_set=True)
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath=sys.argv[1], axis_forward="-Z", axis_up="Y", global_scale=1.0,
                        rotate_mode="NATIVE")
arm = bpy.data.objects[0]
out = []
for f in range(1, int(sys.argv[2]) + 1):
    bpy.context.scene.frame_set(f)
    out.append({pb.name: list(arm.matrix_world @ pb.head) for pb in arm.pose.bones})
print(json.dumps(out))
"""


@pytest.mark.parametrize("preset", ["xsens", "mixamo"])
def test_blender_puts_every_joint_where_the_skeleton_has_it(tmp_path: Path, preset: str) -> None:
    clip = build_script("npose:1,arms:3,walk:2", 50.0, MODEL)
    picks = [30, 120, 240]
    poses = [Pose(k, k * 20_000, None, 0.0, clip.q[k], local_rotations(clip.q[k]),
                  clip.root_m[k], True, False, np.ones(17, bool), np.zeros(17, np.uint8))
             for k in picks]
    path = tmp_path / "take.bvh"
    rec = BvhRecorder(path, MODEL, 50.0, preset)
    for p in poses:
        rec.offer(p)
    rec.close()
    (tmp_path / "read.py").write_text(SCRIPT)
    assert BLENDER is not None
    r = subprocess.run([BLENDER, str(tmp_path / "read.py"), str(path), str(len(poses))],
                       capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr[-2000:]
    import json

    frames = json.loads(r.stdout.strip().splitlines()[-1])
    joint_of = {v: k for k, v in PRESETS[preset].items()}
    for pose, got in zip(poses, frames, strict=True):
        fk = forward_kinematics(pose.q_global, MODEL, pose.root_m)
        assert set(got) == set(joint_of)
        for name, head in got.items():
            want = BVH_TO_BLENDER @ (100 * ENU_TO_BVH @ fk[SEGMENTS.index(joint_of[name])])
            np.testing.assert_allclose(head, want, atol=0.05, err_msg=f"{preset} {name}")
