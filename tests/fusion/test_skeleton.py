"""The skeleton: order, sensor map, derived segments, rotations, kinematics, Unity frame."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from suitlink.fusion import quaternion as qt
from suitlink.fusion import skeleton as sk
from suitlink.protocol import Placement


def random_q(shape: tuple[int, ...], seed: int) -> np.ndarray:
    n = int(np.prod(shape))
    return Rotation.random(n, random_state=seed).as_quat()[:, [3, 0, 1, 2]].reshape(*shape, 4)


def test_xsens_order_and_tree() -> None:
    assert len(sk.SEGMENTS) == 23 and sk.SEGMENTS[0] == "Pelvis" and sk.SEGMENTS[-1] == "LeftToe"
    assert sk.SEGMENTS.index("T8") == 4 and sk.SEGMENTS.index("RightHand") == 10
    assert all(p < i for i, p in enumerate(sk.PARENTS))  # parents first
    assert sk.SEGMENTS[sk.PARENTS[sk.SEGMENTS.index("LeftUpperArm")]] == "LeftShoulder"


def test_sensor_map_follows_the_protocol_placements() -> None:
    names = [p.name for p in Placement if p is not Placement.UNASSIGNED]
    assert len(sk.SENSOR_NAMES) == 17 == len(names)
    for i, name in enumerate(sk.SENSOR_NAMES):
        assert Placement(i).name.replace("_", "").lower() == name.lower()
    derived = {d[0] for d in sk.DERIVED}
    assert derived | set(sk.SENSOR_SEGMENTS) == set(range(23))
    assert not derived & set(sk.SENSOR_SEGMENTS)


def test_derived_segments() -> None:
    q17 = random_q((5, 17), 1)
    q23 = sk.segments_from_sensors(q17)
    np.testing.assert_array_equal(q23[:, sk.SENSOR_SEGMENTS], q17)
    i = sk.SEGMENTS.index
    # L3 halfway between pelvis and T8: equal angles to both
    a = qt.angle_between(q23[:, i("L3")], q23[:, i("Pelvis")])
    b = qt.angle_between(q23[:, i("L3")], q23[:, i("T8")])
    np.testing.assert_allclose(a, b, atol=1e-9)
    total = qt.angle_between(q23[:, i("Pelvis")], q23[:, i("T8")])
    np.testing.assert_allclose(qt.angle_between(q23[:, i("L5")], q23[:, i("Pelvis")]), total / 4,
                               atol=1e-7)
    np.testing.assert_array_equal(q23[:, i("LeftToe")], q23[:, i("LeftFoot")])
    with pytest.raises(ValueError, match="17, 4"):
        sk.segments_from_sensors(np.zeros((16, 4)))


def test_slerp_matches_scipy() -> None:
    from scipy.spatial.transform import Slerp

    a, b = random_q((2,), 3)
    r = Rotation.from_quat(np.stack([a, b])[:, [1, 2, 3, 0]])
    ref = Slerp([0, 1], r)([0.3]).as_matrix()[0]
    np.testing.assert_allclose(qt.to_matrix(sk.slerp(a, b, 0.3)), ref, atol=1e-12)


def test_local_and_global_round_trip() -> None:
    g = random_q((4, 23), 5)
    lo = sk.local_rotations(g)
    back = sk.global_rotations(lo)
    np.testing.assert_allclose(np.abs(np.sum(back * g, -1)), 1.0, atol=1e-12)
    # the local rotation of a child is its orientation seen from the parent
    i, p = 13, sk.PARENTS[13]
    np.testing.assert_allclose(qt.to_matrix(lo[:, i]), np.swapaxes(qt.to_matrix(g[:, p]), -1, -2)
                               @ qt.to_matrix(g[:, i]), atol=1e-12)


def test_body_model_scales_with_height() -> None:
    m = sk.BodyModel.from_height(1.80)
    pos = sk.forward_kinematics(np.tile([1.0, 0, 0, 0], (23, 1)), m)
    i = sk.SEGMENTS.index
    assert abs(pos[i("RightFoot"), 2] - 0.039 * 1.80) < 1e-9  # ankle height in the N-pose
    shoulder_width = pos[i("LeftUpperArm"), 1] - pos[i("RightUpperArm"), 1]
    assert abs(shoulder_width - 0.259 * 1.80) < 0.01 * 1.80
    head = pos[i("Head"), 2]
    assert 0.85 * 1.80 < head < 0.95 * 1.80
    # symmetric
    for left in [s for s in sk.SEGMENTS if s.startswith("Left")]:
        r = pos[i(left.replace("Left", "Right"))]
        np.testing.assert_allclose(pos[i(left)] * [1, -1, 1], r, atol=1e-12)
    with pytest.raises(ValueError, match=r"between 0\.5 and 2\.5"):
        sk.BodyModel.from_height(17.5)


def test_forward_kinematics_keeps_segment_lengths_and_follows_rotation() -> None:
    m = sk.BodyModel.from_height(1.7)
    g = random_q((6, 23), 8)
    pos = sk.forward_kinematics(g, m, root_m=[1.0, 2.0, 0.9])
    for i in range(1, 23):
        d = np.linalg.norm(pos[:, i] - pos[:, sk.PARENTS[i]], axis=-1)
        np.testing.assert_allclose(d, np.linalg.norm(m.offsets_m[i]), atol=1e-12)
    np.testing.assert_allclose(pos[:, 0], np.tile([1.0, 2.0, 0.9], (6, 1)))
    # raising the right arm sideways (T-pose) puts the hand at shoulder height, to the right
    q = np.tile([1.0, 0, 0, 0], (23, 1))
    for s in ("RightUpperArm", "RightForeArm", "RightHand"):
        q[sk.SEGMENTS.index(s)] = qt.from_axis_angle([1, 0, 0], -np.pi / 2)
    pos = sk.forward_kinematics(q, m)
    i = sk.SEGMENTS.index
    assert abs(pos[i("RightHand"), 2] - pos[i("RightUpperArm"), 2]) < 1e-9
    assert pos[i("RightHand"), 1] < pos[i("RightUpperArm"), 1] - 0.3


def test_unity_conversion_is_a_consistent_reflection() -> None:
    q = random_q((50,), 9)
    v = np.random.default_rng(0).standard_normal((50, 3))
    # converting the rotated vector equals rotating the converted vector by the converted rotation
    lhs = sk.unity_position(qt.rotate(q, v))
    rhs = qt.rotate(sk.unity_rotation(q), sk.unity_position(v))
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)
    np.testing.assert_array_equal(sk.unity_position([1.0, 2.0, 3.0]), [1.0, 3.0, 2.0])  # up is y
    # a left turn (about ENU up, counter-clockwise seen from above) is a negative Unity yaw
    yaw = sk.unity_rotation(qt.from_axis_angle([0, 0, 1], 0.5))
    np.testing.assert_allclose(yaw, [np.cos(0.25), 0, -np.sin(0.25), 0], atol=1e-12)


def test_unity_local_rotation_maps_body_axes() -> None:
    # body x (forward) is Unity z, body y (left) is Unity −x, body z (up) is Unity y; the map
    # is a reflection, so rotating then mapping equals mapping then rotating by the mapped q
    m = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # body → Unity axes
    q = random_q((40,), 21)
    v = np.random.default_rng(2).standard_normal((40, 3))
    lhs = qt.rotate(q, v) @ m.T
    rhs = qt.rotate(sk.unity_local_rotation(q), v @ m.T)
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)
    # a left turn about body up is a negative Unity yaw, as for the ENU map
    left = sk.unity_local_rotation(qt.from_axis_angle([0, 0, 1], 0.5))
    np.testing.assert_allclose(left, [np.cos(0.25), 0, -np.sin(0.25), 0], atol=1e-12)
