"""Online magnetometer calibration against fields whose hard and soft iron are known."""

from __future__ import annotations

import numpy as np
import pytest

from suitlink.fusion.calibration import MagCalibration
from suitlink.fusion.magcal import CELLS, OnlineMagCal, cell_of

FIELD = 48.0


def _sweep(n: int, rng: np.random.Generator, band: bool = False) -> np.ndarray:
    """Unit field directions in a sensor's frame: the whole sphere, or only a band around
    the horizontal (what a thigh sees while its wearer turns round)."""
    if band:  # within 25° of the horizontal, all the way round
        z = rng.uniform(-0.42, 0.42, n)
        a = rng.uniform(-np.pi, np.pi, n)
        return np.column_stack([np.sqrt(1 - z * z) * np.cos(a), np.sqrt(1 - z * z) * np.sin(a), z])
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _raw(dirs: np.ndarray, hard: np.ndarray, distort: np.ndarray,
         rng: np.random.Generator) -> np.ndarray:
    return (FIELD * dirs) @ distort.T + hard + rng.normal(0, 0.3, dirs.shape)


def _feed(mc: OnlineMagCal, samples: np.ndarray) -> list[int]:
    """Samples (T, n, 3) into the calibrator; every sensor accepted along the way."""
    got: list[int] = []
    for m in samples:
        mc.feed(m, np.ones(len(m), bool))
        got += mc.update()
    return got


def test_cells_are_equal_in_area_and_cover_the_sphere() -> None:
    rng = np.random.default_rng(0)
    counts = np.bincount(cell_of(_sweep(200_000, rng)), minlength=CELLS)
    assert counts.min() > 0.85 * counts.mean() and counts.max() < 1.15 * counts.mean()


def test_a_whole_sweep_finds_the_hard_and_soft_iron_of_every_sensor() -> None:
    rng = np.random.default_rng(1)
    hard = rng.normal(0, 3.0, (3, 3))
    distort = np.eye(3) + rng.normal(0, 0.03, (3, 3, 3))
    dirs = np.stack([_sweep(1500, rng) for _ in range(3)], axis=1)
    raw = np.stack([_raw(dirs[:, s], hard[s], distort[s], rng) for s in range(3)], axis=1)
    mc = OnlineMagCal(3)
    accepted = _feed(mc, raw)
    assert set(accepted) == {0, 1, 2} and mc.calibrated.all()
    for s in range(3):
        cal = mc.state[s].calibration
        assert cal is not None and mc.state[s].source == "fit"
        np.testing.assert_allclose(cal.hard_iron_ut, hard[s], atol=0.3)
        # the calibrated field is a sphere: its strength the same in every direction
        fixed = np.array([mc.apply(r)[s] for r in raw])
        assert np.std(np.linalg.norm(fixed, axis=1)) / FIELD < 0.01
    assert mc.state[0].missing == []


def test_a_band_gets_the_hard_iron_alone_and_says_what_is_missing() -> None:
    rng = np.random.default_rng(2)
    hard = np.array([[2.0, -3.0, 1.5]])
    raw = _raw(_sweep(3000, rng, band=True), hard[0], np.eye(3), rng)[:, None, :]
    mc = OnlineMagCal(1)
    assert _feed(mc, raw)
    cal = mc.state[0].calibration
    assert cal is not None
    np.testing.assert_array_equal(cal.soft_iron, np.eye(3))  # the sphere fit: hard iron only
    np.testing.assert_allclose(cal.hard_iron_ut, hard[0], atol=0.4)
    assert set(mc.state[0].missing) == {"+z", "−z"}  # never along the sensor's z axis


def test_a_field_disturbed_during_the_sweep_is_refused() -> None:
    rng = np.random.default_rng(3)
    dirs = _sweep(3000, rng)
    raw = _raw(dirs, np.zeros(3), np.eye(3), rng)
    raw[dirs[:, 0] > 0.2] += [0.0, 0.0, 12.0]  # iron near the sensor while it faced one way
    mc = OnlineMagCal(1)
    assert _feed(mc, raw[:, None, :]) == [] and not mc.calibrated[0]
    assert "off the ellipsoid" in mc.state[0].refused or "sphere" in mc.state[0].refused


def test_a_calibration_from_another_room_gives_way_to_this_rooms() -> None:
    rng = np.random.default_rng(4)
    old = MagCalibration(np.array([10.0, 0.0, 0.0]), np.eye(3), FIELD, 0.5, 0.9)
    mc = OnlineMagCal(1)
    mc.load(0, old)
    assert mc.calibrated[0] and mc.state[0].source == "file"
    hard = np.array([-1.0, 2.0, 0.5])
    assert 0 in _feed(mc, _raw(_sweep(2000, rng), hard, np.eye(3), rng)[:, None, :])
    cal = mc.state[0].calibration
    assert cal is not None and mc.state[0].source == "fit"
    np.testing.assert_allclose(cal.hard_iron_ut, hard, atol=0.3)
    # and the one in use is kept while new fits are no better
    before = mc.state[0].fits
    _feed(mc, _raw(_sweep(3000, rng), hard, np.eye(3), rng)[:, None, :])
    assert mc.state[0].fits - before <= 3 and "no better" in mc.state[0].refused


def test_restart_empties_the_cells_and_keeps_the_calibration() -> None:
    rng = np.random.default_rng(5)
    mc = OnlineMagCal(2)
    _feed(mc, np.stack([_raw(_sweep(2000, rng), np.zeros(3), np.eye(3), rng)] * 2, axis=1))
    mc.restart(np.array([True, False]))
    assert not mc.filled[0].any() and mc.filled[1].any() and mc.calibrated.all()
    with pytest.raises(ValueError, match="expected"):
        mc.feed(np.zeros((3, 3)), np.ones(3, bool))


def _orientations(n: int, rng: np.random.Generator, ring: bool) -> np.ndarray:
    """Sensor → earth rotation matrices: any, or turning round the vertical with at most 5°
    of tilt (the pelvis of a wearer turning on the spot)."""
    from scipy.spatial.transform import Rotation

    if not ring:
        return Rotation.random(n, random_state=rng.integers(1 << 31)).as_matrix()
    yaw = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi, (n, 1)))
    tilt = Rotation.from_rotvec(np.column_stack([rng.uniform(-0.09, 0.09, (n, 2)),
                                                 np.zeros(n)]))
    return (yaw * tilt).as_matrix()


def test_a_sensor_turned_only_round_the_vertical_gets_its_hard_iron_from_the_others() -> None:
    """Three sensors swept through every direction, a fourth only turned round the vertical:
    no sphere fit can place its hard iron along the ring's axis, but the field the other three
    agree on (its strength and its component along up) does, with the up direction the
    filter's inclination gives."""
    rng = np.random.default_rng(7)
    earth = FIELD * np.array([0.0, np.cos(np.radians(65.0)), -np.sin(np.radians(65.0))])
    hard = np.array([[1.0, 0.5, -2.0], [-1.5, 2.0, 0.5], [0.5, -1.0, 1.0], [2.0, -3.0, 1.5]])
    t = 3000
    rot = np.stack([_orientations(t, rng, ring=s == 3) for s in range(4)], axis=1)
    field = np.einsum("tsji,j->tsi", rot, earth)  # Rᵀ f: the field in each sensor's axes
    up = rot[..., 2, :]  # Rᵀ ẑ
    raw = field + hard + rng.normal(0, 0.3, field.shape)
    for aided in (False, True):
        mc = OnlineMagCal(4)
        for k in range(t):
            mc.feed(raw[k], np.ones(4, bool), up[k] if aided else None)
            mc.update()
        assert mc.calibrated[:3].all() and [st.source for st in mc.state[:3]] == ["fit"] * 3
        cal = mc.state[3].calibration
        if not aided:  # without the up directions the ring stays uncalibrated
            assert cal is None and not mc.calibrated[3]
            continue
        assert cal is not None and mc.state[3].source == "aided", mc.state[3].refused
        np.testing.assert_allclose(cal.hard_iron_ut, hard[3], atol=0.4)
        np.testing.assert_array_equal(cal.soft_iron, np.eye(3))
