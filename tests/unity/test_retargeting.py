"""The Unity receiver's retargeting (unity/SuitlinkReceiver/Runtime/PoseRetargeter.cs), run under
Mono against a stand-in of the UnityEngine types it uses (tests/unity/UnityStandIn.cs).

A rig unlike suitlink's skeleton: every bone's bind rotation random (as FBX rigs have), no
UpperChest and no shoulders, the avatar's root turned and moved, in an N-pose or a T-pose (as
VRM models rest). The daemon's datagrams for a known motion (the emulator's, poses encoded by
the daemon's own encoder) drive it; every bone's world rotation and direction must match the
motion's global segment rotations, computed here from the ENU truth, not from the datagram."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from suitlink.emulator.motion import build_script
from suitlink.fusion.quaternion import conj, from_axis_angle, mul, normalize, rotate
from suitlink.fusion.skeleton import (
    BODY_FACING_NORTH,
    PARENTS,
    SEGMENTS,
    BodyModel,
    forward_kinematics,
    local_rotations,
    unity_position,
    unity_rotation,
)
from suitlink.host.outputs import encode_native
from suitlink.host.pipeline import Pose

ROOT = Path(__file__).resolve().parents[2]
SOURCES = [ROOT / "unity" / "SuitlinkReceiver" / "Runtime" / n
           for n in ("PoseRetargeter.cs", "NativeDatagram.cs")]
HERE = Path(__file__).parent

pytestmark = [pytest.mark.skipif(
    shutil.which("mcs") is None or shutil.which("mono") is None,
    reason="Mono's C# compiler (mcs) and runtime (mono) are not installed "
           "(Debian: apt-get install mono-mcs); .ci/run installs them when it can"),
    pytest.mark.xdist_group("unity")]

MODEL = BodyModel.from_height(1.75)
S = SEGMENTS.index
MISSING = {"UpperChest": S("T8"), "RightShoulder": S("RightShoulder"),
           "LeftShoulder": S("LeftShoulder")}
#: the rig's bones: (name, segment); L5 and the missing ones are not there, fingertips and
#: a head top are leaves without a segment, so every bound limb has a child to point at
BONES = [("Hips", "Pelvis"), ("Spine", "L3"), ("Chest", "T12"), ("Neck", "Neck"),
         ("Head", "Head"), ("HeadTop", None),
         ("RightUpperArm", "RightUpperArm"), ("RightLowerArm", "RightForeArm"),
         ("RightHand", "RightHand"), ("RightTip", None),
         ("LeftUpperArm", "LeftUpperArm"), ("LeftLowerArm", "LeftForeArm"),
         ("LeftHand", "LeftHand"), ("LeftTip", None),
         ("RightUpperLeg", "RightUpperLeg"), ("RightLowerLeg", "RightLowerLeg"),
         ("RightFoot", "RightFoot"), ("RightToes", "RightToe"),
         ("LeftUpperLeg", "LeftUpperLeg"), ("LeftLowerLeg", "LeftLowerLeg"),
         ("LeftFoot", "LeftFoot"), ("LeftToes", "LeftToe")]
PARENT = {"Hips": None, "Spine": "Hips", "Chest": "Spine", "Neck": "Chest", "Head": "Neck",
          "HeadTop": "Head", "RightUpperArm": "Chest", "RightLowerArm": "RightUpperArm",
          "RightHand": "RightLowerArm", "RightTip": "RightHand", "LeftUpperArm": "Chest",
          "LeftLowerArm": "LeftUpperArm", "LeftHand": "LeftLowerArm", "LeftTip": "LeftHand",
          "RightUpperLeg": "Hips", "RightLowerLeg": "RightUpperLeg", "RightFoot": "RightLowerLeg",
          "RightToes": "RightFoot", "LeftUpperLeg": "Hips", "LeftLowerLeg": "LeftUpperLeg",
          "LeftFoot": "LeftLowerLeg", "LeftToes": "LeftFoot"}
AVATAR_ROT = from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(35.0))  # Unity axes, w first
AVATAR_POS = np.array([2.0, 0.0, -1.0])
SCALE = 0.6  # a small avatar: its hips at 0.6 of the subject's pelvis height


def _xyzw(q: np.ndarray) -> np.ndarray:
    return np.asarray(q)[..., [1, 2, 3, 0]]


def _wxyz(q: np.ndarray) -> np.ndarray:
    return np.asarray(q)[..., [3, 0, 1, 2]]


def _rest_positions(rest: str) -> dict[str, np.ndarray]:
    """Avatar-space positions (Unity axes) of every bone: suitlink's N-pose geometry at the
    avatar's scale, the T-pose's arms raised sideways about the upper-arm joint."""
    n_pose = BodyModel.from_height(1.75)
    fk = unity_position(forward_kinematics(np.tile(BODY_FACING_NORTH, (23, 1)), n_pose)) * SCALE
    pos = {name: fk[S(seg)] for name, seg in BONES if seg is not None}
    pos["HeadTop"] = pos["Head"] + np.array([0.0, 0.12, 0.0])
    for side in ("Right", "Left"):
        hand = pos[f"{side}Hand"]
        pos[f"{side}Tip"] = hand + np.array([0.0, -0.108 * 1.75 * SCALE, 0.0])
        if rest == "tpose":
            sign = 1.0 if side == "Right" else -1.0  # the right arm out along +x
            joint = pos[f"{side}UpperArm"]
            for part in ("LowerArm", "Hand", "Tip"):
                d = pos[f"{side}{part}"] - joint  # straight down, (0, −l, 0)
                pos[f"{side}{part}"] = joint + np.array([sign * -d[1], 0.0, d[2]])
    return pos


def _rig(rest: str, seed: int) -> tuple[str, dict[str, np.ndarray]]:
    """The rig file for the harness, and each bone's bind world rotation (w first)."""
    rng = np.random.default_rng(seed)
    pos = _rest_positions(rest)
    world = {name: normalize(rng.standard_normal(4)) for name, _ in BONES}
    world_pos = {n: AVATAR_POS + rotate(AVATAR_ROT, p) for n, p in pos.items()}
    names = ["avatar"] + [n for n, _ in BONES]
    lines = [f"avatar -1 -1 {' '.join(map(repr, AVATAR_POS.tolist()))} "
             f"{' '.join(map(repr, _xyzw(AVATAR_ROT).tolist()))}"]
    for name, seg in BONES:
        parent = PARENT[name]
        p_rot = AVATAR_ROT if parent is None else world[parent]
        p_pos = AVATAR_POS if parent is None else world_pos[parent]
        local_pos = rotate(conj(p_rot), world_pos[name] - p_pos)
        local_rot = mul(conj(p_rot), world[name])
        lines.append(f"{name} {names.index(parent or 'avatar')} "
                     f"{-1 if seg is None else S(seg)} "
                     f"{' '.join(map(repr, local_pos.tolist()))} "
                     f"{' '.join(map(repr, _xyzw(local_rot).tolist()))}")
    return "\n".join(lines) + "\n", world


@pytest.fixture(scope="module")
def harness(tmp_path_factory: pytest.TempPathFactory) -> Path:
    exe = tmp_path_factory.mktemp("cs") / "retarget.exe"
    r = subprocess.run(["mcs", "-langversion:7", "-out:" + str(exe), *map(str, SOURCES),
                        str(HERE / "UnityStandIn.cs"), str(HERE / "RetargetCheck.cs")],
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stdout + r.stderr
    return exe


@pytest.fixture(scope="module")
def poses() -> list[Pose]:
    """The emulator's motion as the daemon would send it after calibration (the truth, so
    nothing here depends on the filter): N-pose, arm raises, a walk, a turn."""
    clip = build_script("npose:1,arms:3,walk:3,turn:2", 50.0, MODEL)
    picks = [10, 90, 125, 160, 230, 300, 390, 430]
    return [Pose(k, k * 20_000, None, 0.0, clip.q[k], local_rotations(clip.q[k]),
                 clip.root_m[k], True, False, np.ones(17, bool), np.zeros(17, np.uint8))
            for k in picks]


def _drive(harness: Path, tmp_path: Path, rest: str, poses: list[Pose],
           seed: int) -> tuple[list[dict[str, tuple[np.ndarray, np.ndarray]]],
                               dict[str, np.ndarray]]:
    rig, world = _rig(rest, seed)
    (tmp_path / "rig.txt").write_text(rig)
    files = []
    for k, pose in enumerate(poses):
        f = tmp_path / f"d{k}.bin"
        f.write_bytes(encode_native(pose, k, 0, MODEL))
        files.append(str(f))
    pelvis = repr(float(MODEL.offsets_m[0, 2]))
    out = subprocess.run(["mono", str(harness), str(tmp_path / "rig.txt"), rest, pelvis,
                          *files], capture_output=True, text=True, timeout=60, check=True)
    lines = out.stdout.strip().splitlines()
    n = len(BONES) + 1
    assert len(lines) == n * len(poses)
    frames = []
    for k in range(len(poses)):
        frame = {}
        for line in lines[k * n:(k + 1) * n]:
            v = line.split()
            frame[v[0]] = (_wxyz(np.array(v[1:5], float)), np.array(v[5:8], float))
        frames.append(frame)
    return frames, world


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle between two rotations, from the vector part of a⁻¹b (precise near zero, where
    an arccos of their dot product is not)."""
    r = mul(conj(normalize(a)), normalize(b))
    return float(np.degrees(2 * np.arctan2(np.linalg.norm(r[1:]), abs(r[0]))))


@pytest.mark.parametrize("rest", ["npose", "tpose"])
def test_every_bone_follows_its_segment_whatever_the_bind_pose(
        harness: Path, tmp_path: Path, poses: list[Pose], rest: str) -> None:
    frames, world = _drive(harness, tmp_path, rest, poses, seed=3 if rest == "npose" else 8)
    down = {"Right": -90.0, "Left": 90.0}  # a T-pose's arms brought down (about forward)
    worst_rot = worst_dir = 0.0
    for pose, frame in zip(poses, frames, strict=True):
        for name, seg in BONES:
            if seg is None:
                continue
            i = S(seg)
            # the segment's rotation away from the N-pose facing north, in the world (ENU),
            # then in Unity's axes, then in the avatar's frame
            d = unity_rotation(mul(pose.q_global[i], conj(BODY_FACING_NORTH)))
            rest_n = mul(conj(AVATAR_ROT), world[name])
            if rest == "tpose" and name.endswith(("UpperArm", "LowerArm", "Hand")):
                side = "Right" if name.startswith("Right") else "Left"
                rest_n = mul(from_axis_angle(np.array([0.0, 0, 1]), np.radians(down[side])),
                             rest_n)
            expect = mul(AVATAR_ROT, mul(d, rest_n))
            worst_rot = max(worst_rot, _angle_deg(frame[name][0], expect))
        # bone directions: each bound bone towards its child in the rig, against the segment's
        # own bone direction from the ENU truth (forward kinematics of the body model)
        fk = forward_kinematics(pose.q_global, MODEL)
        for name, seg in BONES:
            kids = [c for c, p in PARENT.items() if p == name]
            if seg is None or len(kids) != 1 or kids[0] in ("HeadTop",):
                continue
            child_seg = dict(BONES)[kids[0]]
            if child_seg is None or PARENTS[S(child_seg)] != S(seg):
                continue  # across a bone the rig lacks: its direction is not this segment's
            got = frame[kids[0]][1] - frame[name][1]
            want = rotate(AVATAR_ROT, unity_position(fk[S(child_seg)] - fk[S(seg)]))
            cos = np.dot(got, want) / np.linalg.norm(got) / np.linalg.norm(want)
            worst_dir = max(worst_dir, float(np.degrees(np.arccos(min(1.0, cos)))))
    assert worst_rot < 0.01, worst_rot  # float32 datagram, float32 Unity math
    assert worst_dir < 0.01, worst_dir


def test_the_root_moves_with_the_subject_at_the_avatars_scale(
        harness: Path, tmp_path: Path, poses: list[Pose]) -> None:
    frames, _ = _drive(harness, tmp_path, "npose", poses, seed=5)
    hips_rest = _rest_positions("npose")["Hips"]
    for pose, frame in zip(poses, frames, strict=True):
        r = unity_position(pose.root_m)
        local = np.array([hips_rest[0] + r[0] * SCALE, r[1] * SCALE, hips_rest[2] + r[2] * SCALE])
        np.testing.assert_allclose(frame["Hips"][1], AVATAR_POS + rotate(AVATAR_ROT, local),
                                   atol=1e-4)
    travelled = frames[-1]["Hips"][1] - frames[0]["Hips"][1]
    assert np.linalg.norm(travelled[[0, 2]]) > 1.0  # the walk went somewhere


def test_a_missing_bone_is_folded_into_its_children(
        harness: Path, tmp_path: Path, poses: list[Pose]) -> None:
    """With no shoulders in the rig, the upper arms still point where the arms point — their
    shoulder's rotation is in their world rotation — rather than where they would with the
    shoulder's rotation dropped."""
    frames, _ = _drive(harness, tmp_path, "npose", poses, seed=9)
    pose, frame = poses[2], frames[2]  # mid arm raise
    fk = forward_kinematics(pose.q_global, MODEL)
    got = frame["RightLowerArm"][1] - frame["RightUpperArm"][1]
    want = rotate(AVATAR_ROT, unity_position(fk[S("RightForeArm")] - fk[S("RightUpperArm")]))
    assert np.degrees(np.arccos(np.dot(got, want) / np.linalg.norm(got)
                                / np.linalg.norm(want))) < 0.01
    assert set(MISSING) & {n for n, _ in BONES} == set()
