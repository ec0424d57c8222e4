"""What VRM avatars and retargeting tools receive: VMC relative to a T-pose rest, read with
python-osc and applied to a VRM-like rig; BVH with each joint-name preset, read with the
independent ``bvh`` library (global rotations rebuilt down the file's own hierarchy) and with
``bvhio`` (world positions of every joint, composed by the library)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from bvh import Bvh
from pythonosc.osc_bundle import OscBundle
from scipy.spatial.transform import Rotation

from suitlink.cli import BVH_PRESETS
from suitlink.emulator.motion import build_script
from suitlink.fusion.quaternion import mul, normalize, rotate, to_matrix
from suitlink.fusion.skeleton import (
    SEGMENTS,
    BodyModel,
    forward_kinematics,
    local_rotations,
    unity_position,
)
from suitlink.host import vmc
from suitlink.host.bvh_recorder import PRESETS, BvhRecorder
from suitlink.host.pipeline import Pose

MODEL = BodyModel.from_height(1.75)
BODY_TO_BVH = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
ENU_TO_BVH = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
#: VMC's bone tree (HumanBodyBones parents), for applying local rotations as a receiver does
VMC_PARENT = {"Spine": "Hips", "Chest": "Spine", "UpperChest": "Chest", "Neck": "UpperChest",
              "Head": "Neck", "RightShoulder": "UpperChest", "RightUpperArm": "RightShoulder",
              "RightLowerArm": "RightUpperArm", "RightHand": "RightLowerArm",
              "LeftShoulder": "UpperChest", "LeftUpperArm": "LeftShoulder",
              "LeftLowerArm": "LeftUpperArm", "LeftHand": "LeftLowerArm",
              "RightUpperLeg": "Hips", "RightLowerLeg": "RightUpperLeg",
              "RightFoot": "RightLowerLeg", "RightToes": "RightFoot", "LeftUpperLeg": "Hips",
              "LeftLowerLeg": "LeftUpperLeg", "LeftFoot": "LeftLowerLeg", "LeftToes": "LeftFoot"}


def _poses(script: str, picks: list[int]) -> list[Pose]:
    clip = build_script(script, 50.0, MODEL)
    return [Pose(k, k * 20_000, None, 0.0, clip.q[k], local_rotations(clip.q[k]),
                 clip.root_m[k], True, False, np.ones(17, bool), np.zeros(17, np.uint8))
            for k in picks]


def _vrm_world(bundle: bytes) -> dict[str, np.ndarray]:
    """World rotations (Unity axes, w first) of a VRM rig whose bones rest at the identity,
    each bone's localRotation set to what the bundle says (as EVMC4U does)."""
    local = {m.params[0]: normalize(np.array([m.params[7], *m.params[4:7]]))
             for m in OscBundle(bundle) if m.address == "/VMC/Ext/Bone/Pos"}
    world: dict[str, np.ndarray] = {}
    for name in local:  # the bundle lists parents first
        parent = VMC_PARENT.get(name)
        while parent is not None and parent not in local:
            parent = VMC_PARENT.get(parent)
        world[name] = local[name] if parent is None else mul(world[parent], local[name])
    return world


def test_a_t_pose_arrives_as_the_identity_on_a_vrm_rest_and_an_n_pose_hangs_the_arms() -> None:
    t_pose, n_pose = _poses("tpose:4,npose:1", [100, 210])  # mid T-pose; standing after
    world = _vrm_world(vmc.encode_bundle(t_pose, 0, 0, MODEL, rest="tpose"))
    angle = {n: np.degrees(2 * np.arccos(min(1.0, abs(q[0])))) for n, q in world.items()}
    assert max(angle.values()) < 1.0, angle  # the VRM model stays in its rest, arms out
    world = _vrm_world(vmc.encode_bundle(n_pose, 0, 0, MODEL, rest="tpose"))
    # a VRM arm rests along ±x (Unity right is +x): the N-pose turns both straight down
    for side, rest_dir in (("Right", [1.0, 0, 0]), ("Left", [-1.0, 0, 0])):
        for bone in ("UpperArm", "LowerArm", "Hand"):
            d = rotate(world[f"{side}{bone}"], np.array(rest_dir))
            np.testing.assert_allclose(d, [0.0, -1.0, 0.0], atol=0.02)
    legs = rotate(world["RightUpperLeg"], np.array([0.0, -1.0, 0.0]))
    np.testing.assert_allclose(legs, [0.0, -1.0, 0.0], atol=0.02)  # legs untouched
    # and the T-pose rest's bone positions put the forearm out along the arm
    pos = {m.params[0]: np.array(m.params[1:4]) for m in
           OscBundle(vmc.encode_bundle(n_pose, 0, 0, MODEL, rest="tpose"))
           if m.address == "/VMC/Ext/Bone/Pos"}
    assert pos["RightLowerArm"][0] > 0.25 and abs(pos["RightLowerArm"][1]) < 1e-6


def test_the_ok_message_says_loaded_and_calibrated() -> None:
    (pose,) = _poses("npose:1", [10])
    ok = [m.params for m in OscBundle(vmc.encode_bundle(pose, 0, 0, MODEL))
          if m.address == "/VMC/Ext/OK"]
    assert ok == [[1, 3, 0]]
    with pytest.raises(ValueError, match="rest pose"):
        vmc.encode_bundle(pose, 0, 0, MODEL, rest="apose")


def _bvh_globals(mocap: Bvh, frame: int) -> dict[str, np.ndarray]:
    """Global rotation matrices of every joint, composed down the file's hierarchy."""
    out: dict[str, np.ndarray] = {}
    for name in mocap.get_joints_names():
        zxy = mocap.frame_joint_channels(frame, name, ["Zrotation", "Xrotation", "Yrotation"])
        r = Rotation.from_euler("ZXY", zxy, degrees=True).as_matrix()
        parent = mocap.joint_parent(name)
        out[name] = r if parent is None else out[parent.name] @ r
    return out


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_carries_the_same_global_rotations(tmp_path: Path, preset: str) -> None:
    poses = _poses("npose:1,arms:3,walk:2", [30, 100, 160, 230])
    path = tmp_path / f"{preset}.bvh"
    rec = BvhRecorder(path, MODEL, 50.0, preset)
    for p in poses:
        assert rec.offer(p)
    rec.close()
    mocap = Bvh(path.read_text())
    names = PRESETS[preset]
    assert mocap.get_joints_names() == [names[s] for s in SEGMENTS if s in names]
    for k, pose in enumerate(poses):
        got = _bvh_globals(mocap, k)
        for seg, joint in names.items():
            want = ENU_TO_BVH @ to_matrix(pose.q_global[SEGMENTS.index(seg)]) @ BODY_TO_BVH.T
            np.testing.assert_allclose(got[joint], want, atol=1e-4, err_msg=f"{preset} {joint}")
    # the root's position channels are the pose's root, cm, in BVH's axes
    pos = [float(v) for v in mocap.frame_joint_channels(len(poses) - 1, names["Pelvis"],
                                                        ["Xposition", "Yposition", "Zposition"])]
    np.testing.assert_allclose(pos, 100 * ENU_TO_BVH @ poses[-1].root_m, atol=1e-3)
    assert np.ptp(unity_position(np.array([p.root_m for p in poses]))[:, 2]) > 0.2  # walked


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_bvhio_places_every_joint_where_the_skeleton_has_it(tmp_path: Path, preset: str) -> None:
    """A second independent reader, which composes offsets and rotations into world positions
    itself (as a 3D application's importer does): every joint where forward kinematics of the
    streamed pose puts its segment, root translation included."""
    bvhio = pytest.importorskip("bvhio", reason="bvhio is not installed (pip install bvhio)")
    poses = _poses("npose:1,arms:3,walk:2", [30, 120, 240])
    path = tmp_path / f"{preset}.bvh"
    rec = BvhRecorder(path, MODEL, 50.0, preset)
    for p in poses:
        rec.offer(p)
    rec.close()
    root = bvhio.readAsHierarchy(str(path))
    joint_of = {v: k for k, v in PRESETS[preset].items()}
    for k, pose in enumerate(poses):
        root.loadPose(k)
        fk = forward_kinematics(pose.q_global, MODEL, pose.root_m)
        for joint, _, _ in root.layout():
            want = 100 * ENU_TO_BVH @ fk[SEGMENTS.index(joint_of[joint.Name])]
            np.testing.assert_allclose(np.array(joint.PositionWorld), want, atol=0.02,
                                       err_msg=f"{preset} {joint.Name} frame {k}")


def test_every_output_carries_the_same_global_rotations(tmp_path: Path) -> None:
    """One moving body through the native datagram (struct), VMC (python-osc), MXTP (struct)
    and BVH (the bvh library), each read back on its own terms and brought to one form: each
    segment's rotation away from the N-pose facing north, in Unity's axes."""
    import struct

    from suitlink.fusion.quaternion import conj, from_matrix
    from suitlink.fusion.skeleton import BODY_FACING_NORTH, PARENTS, unity_rotation
    from suitlink.host import mxtp
    from suitlink.host.outputs import encode_native

    poses = _poses("npose:1,arms:3,walk:2,turn:2", [120, 230, 300, 380])
    rec = BvhRecorder(tmp_path / "t.bvh", MODEL, 50.0)
    for p in poses:
        rec.offer(p)
    rec.close()
    mocap = Bvh((tmp_path / "t.bvh").read_text())
    vmc_of = {seg: bone for seg, bone in vmc.BONES.items()}
    for k, pose in enumerate(poses):
        want = unity_rotation(mul(pose.q_global, conj(BODY_FACING_NORTH)))  # (23, 4)
        # native: 23 local rotations (x, y, z, w) at byte 40, multiplied down the tree
        dg = encode_native(pose, k, 0, MODEL)
        local = np.array(struct.unpack_from("<92f", dg, 40)).reshape(23, 4)[:, [3, 0, 1, 2]]
        native = np.empty((23, 4))
        for i in range(23):
            native[i] = local[i] if PARENTS[i] < 0 else mul(native[PARENTS[i]], local[i])
        # MXTP: global quaternions (w, x, y, z), ENU, per 32-byte segment after the header
        m = mxtp.encode(pose, k, 0, MODEL)
        g = np.array([struct.unpack_from(">4f", m, 24 + 32 * i + 16) for i in range(23)])
        from_mxtp = unity_rotation(mul(g, conj(BODY_FACING_NORTH)))
        # VMC: local rotations applied down HumanBodyBones as a receiver does
        from_vmc = _vrm_world(vmc.encode_bundle(pose, k, 0, MODEL))
        # BVH: matrices composed down the file's hierarchy, back to ENU segment rotations
        bvh_g = _bvh_globals(mocap, k)
        for i, seg in enumerate(SEGMENTS):
            checks = [native[i], from_mxtp[i]]
            if seg in vmc_of:
                checks.append(from_vmc[vmc_of[seg]])
            r = ENU_TO_BVH.T @ bvh_g[seg] @ BODY_TO_BVH
            checks.append(unity_rotation(mul(from_matrix(r), conj(BODY_FACING_NORTH))))
            for got in checks:  # the angle from the vector part of got⁻¹ · want: precise near 0
                d = mul(conj(normalize(got)), want[i])
                angle = np.degrees(2 * np.arctan2(np.linalg.norm(d[1:]), abs(d[0])))
                assert angle < 0.01, (seg, k, angle)


def test_the_command_line_offers_exactly_the_presets() -> None:
    assert tuple(PRESETS) == BVH_PRESETS
    with pytest.raises(ValueError, match="unknown BVH joint names 'maya'"):
        BvhRecorder(Path("/tmp/never.bvh"), MODEL, 50.0, "maya")
