"""BVH playback: parsing, errors with line numbers, and ground truth against scipy's rotations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from suitlink.emulator.bvh import BvhError, JointMap, bvh_motion, parse_bvh
from suitlink.fusion import quaternion as qt
from suitlink.fusion.skeleton import SEGMENTS
from support.data import cmu_bvh

SMALL = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.01
0 90 0 10 20 30 5 6 7
1 90 0 11 21 31 6 7 8
"""


def test_small_file_parses() -> None:
    b = parse_bvh(SMALL, "small.bvh")
    assert [j.name for j in b.joints] == ["Hips", "Spine"] and b.data.shape == (2, 9)
    assert b.rate_hz == pytest.approx(100.0)
    np.testing.assert_allclose(b.root_position()[1], [1, 90, 0])
    np.testing.assert_allclose(b.joints[1].end_site, [0, 10, 0])
    # channels compose in the order listed: Z, then X, then Y (intrinsic)
    ref = Rotation.from_euler("ZXY", [10, 20, 30], degrees=True).as_matrix()
    np.testing.assert_allclose(qt.to_matrix(b.local_rotations()[0, 0]), ref, atol=1e-12)


@pytest.mark.parametrize(("edit", "line", "message"), [
    (lambda s: s.replace("OFFSET 0 10 0\n    CHANNELS", "OFFSET 0 ten 0\n    CHANNELS"), 8,
     "not a number"),
    (lambda s: s.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation"), 9,
     "CHANNELS says 3 but lists 1"),
    (lambda s: s.replace("1 90 0 11 21 31 6 7 8\n", ""), 19, "truncated: 2 frames declared, 1"),
    (lambda s: s.replace("0 90 0 10 20 30 5 6 7", "0 90 0 10 20 30 5 6"), 19, "needs 9 numbers"),
    (lambda s: s.replace("Frames: 2", "Frames: two"), 17, "expected 'Frames: N'"),
    (lambda s: s.replace("Zrotation Xrotation Yrotation\n  JOINT",
                         "Zrotation Xrotation Wobble\n  JOINT"), 5, "unknown channel 'Wobble'"),
    (lambda s: s.split("MOTION")[0][:-3], 14, "file ends inside the HIERARCHY"),
])
def test_malformed_files_name_the_line(edit, line: int, message: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(BvhError, match=message) as e:
        parse_bvh(edit(SMALL), "bad.bvh")
    assert f"bad.bvh:{line}:" in str(e.value)


def test_joint_map_errors() -> None:
    with pytest.raises(BvhError, match="'Pelvic' is not a segment"):
        JointMap.parse("Pelvic: Hips\n", "m.map")
    with pytest.raises(BvhError, match="must give the Pelvis"):
        JointMap.parse("Head: Head\n", "m.map")
    with pytest.raises(BvhError, match=r"m\.map:2: expected 'Segment: joint'"):
        JointMap.parse("Pelvis: Hips\nnonsense\n", "m.map")
    b = parse_bvh(SMALL, "small.bvh")
    with pytest.raises(BvhError, match="names 'Chest' for T8"):
        bvh_motion(b, JointMap.parse("Pelvis: Hips\nT8: Chest\n"))


def test_cmu_file_plays_and_its_truth_is_the_files_rotations() -> None:
    path = cmu_bvh()
    bvh = parse_bvh(path.read_text(), str(path))
    assert len(bvh.joints) == 31 and bvh.data.shape == (994, 96)
    jmap = JointMap.cmu()
    clip = bvh_motion(bvh, jmap)  # at the file's own 120 Hz: frame for frame
    assert clip.q.shape == (994, 23, 4)
    # Oracle: each joint's global rotation straight from the channels with scipy, chained
    # parent to child; our segment orientation must be C · G · B · P_rest with a constant P_rest.
    glob: dict[int, Rotation] = {}
    for i, j in enumerate(bvh.joints):
        rot_names = [c for c in j.channels if c.endswith("rotation")]
        cols = [j.first_channel + j.channels.index(c) for c in rot_names]
        local = Rotation.from_euler("".join(c[0] for c in rot_names).upper(),
                                    bvh.data[:, cols], degrees=True)
        glob[i] = local if j.parent < 0 else glob[j.parent] * local
    c = Rotation.from_quat(np.roll(jmap.bvh_to_enu(), -1))
    b = Rotation.from_quat(np.roll(jmap.body_to_bvh(), -1))
    for seg, joint in jmap.segments.items():
        ours = Rotation.from_quat(np.roll(clip.q[:, SEGMENTS.index(seg)], -1, axis=-1))
        rest = (b.inv() * glob[bvh.index(joint)].inv() * c.inv() * ours)  # should be constant
        spread = (rest * rest[0].inv()).magnitude()
        assert np.degrees(spread).max() < 1e-6, seg


def test_cmu_playback_looks_like_a_person() -> None:
    path = cmu_bvh()
    clip = bvh_motion(parse_bvh(path.read_text(), str(path)), JointMap.cmu(), 100.0)
    from suitlink.fusion.skeleton import BodyModel, forward_kinematics

    fk = forward_kinematics(clip.q, BodyModel.from_height(1.75), clip.root_m)
    i = SEGMENTS.index
    head_above = fk[:, i("Head"), 2] - fk[:, i("Pelvis"), 2]
    assert np.median(head_above) > 0.5  # upright most of the time
    assert np.median(fk[:, i("Pelvis"), 2]) > 0.7  # the root is at hip height, in metres
    walked = np.linalg.norm(clip.root_m[-1, :2] - clip.root_m[0, :2])
    assert 1.0 < walked < 10.0
