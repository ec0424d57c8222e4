"""Quaternion helpers and the paper's Euler angles against scipy's Rotation (the oracle)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from suitlink.fusion import quaternion as qt
from suitlink.fusion.euler import GIMBAL_BAND_RAD, euler_to_quat, matrix_to_euler, quat_to_euler

RNG = np.random.default_rng(7)
ROT = Rotation.random(2000, random_state=11)
Q = ROT.as_quat()[:, [3, 0, 1, 2]]  # scipy is x-y-z-w; ours is w first

finite = st.floats(-1.0, 1.0, allow_nan=False)
quats = arrays(np.float64, 4, elements=finite).filter(lambda v: np.linalg.norm(v) > 0.1)
vecs = arrays(np.float64, 3, elements=st.floats(-10, 10, allow_nan=False))


def test_matrix_matches_scipy() -> None:
    np.testing.assert_allclose(qt.to_matrix(Q), ROT.as_matrix(), atol=1e-12)


def test_from_matrix_round_trip_up_to_sign() -> None:
    back = qt.from_matrix(ROT.as_matrix())
    dots = np.abs(np.einsum("ni,ni->n", back, Q))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)


def test_rotate_matches_scipy() -> None:
    v = RNG.standard_normal((Q.shape[0], 3))
    np.testing.assert_allclose(qt.rotate(Q, v), ROT.apply(v), atol=1e-12)
    np.testing.assert_allclose(qt.rotate_inverse(Q, v), ROT.apply(v, inverse=True), atol=1e-12)


def test_product_composes_like_scipy() -> None:
    other = Rotation.random(Q.shape[0], random_state=12)
    q2 = other.as_quat()[:, [3, 0, 1, 2]]
    expect = (ROT * other).as_matrix()
    np.testing.assert_allclose(qt.to_matrix(qt.mul(Q, q2)), expect, atol=1e-12)


def test_rotvec_matches_scipy() -> None:
    rv = ROT.as_rotvec()
    np.testing.assert_allclose(qt.to_matrix(qt.from_rotvec(rv)), ROT.as_matrix(), atol=1e-12)
    back = qt.to_rotvec(Q)
    np.testing.assert_allclose(Rotation.from_rotvec(back).as_matrix(), ROT.as_matrix(), atol=1e-10)


def test_tiny_rotvec_is_first_order_exact() -> None:
    rv = np.array([1e-12, -2e-12, 3e-12])
    q = qt.from_rotvec(rv)
    np.testing.assert_allclose(q, [1.0, *(rv / 2)], atol=1e-20)


def test_angle_between_is_rotation_magnitude() -> None:
    other = Rotation.random(Q.shape[0], random_state=13)
    q2 = other.as_quat()[:, [3, 0, 1, 2]]
    expect = (ROT.inv() * other).magnitude()
    np.testing.assert_allclose(qt.angle_between(Q, q2), expect, atol=1e-7)


@given(quats, quats, vecs)
def test_product_is_composition(a: np.ndarray, b: np.ndarray, v: np.ndarray) -> None:
    a, b = qt.normalize(a), qt.normalize(b)
    np.testing.assert_allclose(qt.rotate(qt.mul(a, b), v), qt.rotate(a, qt.rotate(b, v)), atol=1e-9)
    np.testing.assert_allclose(qt.rotate_inverse(a, qt.rotate(a, v)), v, atol=1e-9)


def test_euler_is_scipy_zyx_as_yaw_pitch_roll() -> None:
    ours = matrix_to_euler(ROT.as_matrix())
    ypr = ROT.as_euler("ZYX")
    np.testing.assert_allclose(ours, ypr[:, ::-1], atol=1e-9)
    np.testing.assert_allclose(quat_to_euler(Q), ypr[:, ::-1], atol=1e-9)


def test_euler_definition_from_the_matrix_entries() -> None:
    r = ROT.as_matrix()
    e = matrix_to_euler(r)
    np.testing.assert_allclose(e[:, 0], np.arctan2(r[:, 2, 1], r[:, 2, 2]), atol=1e-12)
    np.testing.assert_allclose(e[:, 1], np.arcsin(-r[:, 2, 0]), atol=1e-12)
    np.testing.assert_allclose(e[:, 2], np.arctan2(r[:, 1, 0], r[:, 0, 0]), atol=1e-12)


def test_euler_round_trip() -> None:
    e = np.column_stack([RNG.uniform(-np.pi, np.pi, 500), RNG.uniform(-1.5, 1.5, 500),
                         RNG.uniform(-np.pi, np.pi, 500)])
    np.testing.assert_allclose(quat_to_euler(euler_to_quat(e)), e, atol=1e-9)
    ref = Rotation.from_euler("ZYX", e[:, ::-1]).as_matrix()
    np.testing.assert_allclose(qt.to_matrix(euler_to_quat(e)), ref, atol=1e-12)


@pytest.mark.parametrize("pitch", [np.pi / 2, -np.pi / 2, np.pi / 2 - GIMBAL_BAND_RAD / 2])
def test_gimbal_band_still_rebuilds_the_rotation(pitch: float) -> None:
    e = np.array([[0.3, pitch, -0.7], [-2.0, pitch, 1.1]])
    r = qt.to_matrix(euler_to_quat(e))
    back = matrix_to_euler(r)
    np.testing.assert_allclose(back[:, 2], 0.0)  # the documented convention in the band
    err = qt.angle_between(euler_to_quat(back), euler_to_quat(e))
    assert np.all(err <= GIMBAL_BAND_RAD + 1e-9)
