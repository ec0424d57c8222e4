"""Root translation from foot contacts, against geometry worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from suitlink.fusion.quaternion import from_axis_angle, mul
from suitlink.fusion.skeleton import SEGMENTS, BodyModel, global_rotations
from suitlink.fusion.translation import FootContact, contact_points, root_trajectory

MODEL = BodyModel.from_height(1.80)
S = SEGMENTS.index
Y = np.array([0.0, 1.0, 0.0])
Z = np.array([0.0, 0.0, 1.0])
THIGH = 0.245 * 1.80
SHANK = 0.246 * 1.80
ANKLE_H = (0.530 - 0.245 - 0.246) * 1.80  # the ankle above the sole, N-pose


def _pose(legs: dict[str, tuple[float, float]], heading: float = 0.0) -> np.ndarray:
    """Global rotations: per leg (thigh pitch, shank pitch) in the world, feet flat; the body
    turned by ``heading`` about up (0: facing east, the body frame's x)."""
    local = np.tile([1.0, 0.0, 0.0, 0.0], (len(SEGMENTS), 1))
    local[0] = from_axis_angle(Z, heading)
    for side, (thigh, shank) in legs.items():
        local[S(f"{side}UpperLeg")] = from_axis_angle(Y, thigh)
        local[S(f"{side}LowerLeg")] = from_axis_angle(Y, shank - thigh)
        local[S(f"{side}Foot")] = from_axis_angle(Y, -shank)  # flat on the floor
    return global_rotations(local)


def test_standing_puts_the_pelvis_at_its_height_and_the_soles_on_the_floor() -> None:
    feet = contact_points(_pose({}), MODEL)
    np.testing.assert_allclose(feet[:, 2], -0.530 * 1.80, atol=1e-12)  # all four, level
    np.testing.assert_allclose(FootContact(MODEL).step(_pose({})), [0, 0, 0.530 * 1.80])


@pytest.mark.parametrize("bend_deg", [10.0, 40.0, 70.0])
def test_a_squat_lowers_the_pelvis_by_the_leg_geometry(bend_deg: float) -> None:
    a = np.radians(bend_deg)  # thigh forward (−pitch about y lifts the knee ahead), shank back
    q = _pose({"Right": (-a, a), "Left": (-a, a)})
    root = FootContact(MODEL).step(q)
    np.testing.assert_allclose(root[2], ANKLE_H + (THIGH + SHANK) * np.cos(a), atol=1e-12)


def test_a_compass_gait_advances_two_leg_sines_per_step() -> None:
    """Straight legs swinging ±a about the hips like an inverted pendulum, the stance leg on
    the ground, the other a little shorter in the air (a bent knee), for 6 steps. Without
    hysteresis the geometry is exact; the default 5 mm, which keeps two level feet from
    trading the anchor on sensor noise, holds this swing foot (it skims the floor, lifting
    less than 5 mm for its first tenth) a few samples too long."""
    a, lift = np.radians(20.0), np.radians(25.0)
    frames = []
    for step in range(6):
        stance, swing = ("Right", "Left") if step % 2 == 0 else ("Left", "Right")
        for s in np.linspace(0.0, 1.0, 41)[:-1]:
            th = a - 2 * a * s  # stance leg from a forward to a back
            knee = lift * np.sin(np.pi * s)
            frames.append(_pose({stance: (-th, -th), swing: (th - knee, th + knee)},
                                heading=np.radians(30.0)))
    root = root_trajectory(np.array(frames), MODEL, switch_m=0.0)
    step = 2 * (THIGH + SHANK) * np.sin(a)
    travelled = root[-1, :2] - root[0, :2]
    # 5 whole steps and the sixth to its last sample, along the heading (30° from east)
    expect = 5 * step + (THIGH + SHANK) * (np.sin(a) - np.sin(a - 2 * a * 39 / 40))
    np.testing.assert_allclose(np.linalg.norm(travelled), expect, rtol=1e-9)
    held = root_trajectory(np.array(frames), MODEL)  # the default hysteresis: short, not long
    assert 0.8 * expect < np.linalg.norm(held[-1, :2] - held[0, :2]) < expect
    np.testing.assert_allclose(np.degrees(np.arctan2(travelled[1], travelled[0])), 30.0,
                               atol=1e-6)


def test_two_feet_level_within_the_hysteresis_do_not_trade_the_anchor() -> None:
    rng = np.random.default_rng(4)
    fc = FootContact(MODEL, switch_m=0.005)
    where = []
    for _ in range(200):  # sway: each foot's height wobbles by ±2 mm
        tilt = rng.uniform(-0.002, 0.002) / 0.1  # a roll: one hip ±2 mm above the other
        q = mul(from_axis_angle(np.array([1.0, 0, 0]), tilt), _pose({}))
        root = fc.step(q)
        where.append(root[:2] + contact_points(q, MODEL)[fc.anchor, :2])
    assert fc.switches == 0
    np.testing.assert_allclose(np.array(where) - where[0], 0.0, atol=1e-12)  # it stays put


def test_a_stream_and_a_take_give_the_same_trajectory() -> None:
    rng = np.random.default_rng(1)
    q = np.array([_pose({"Right": (x, x + 0.3), "Left": (-x, -x + 0.1)}, heading=h)
                  for x, h in zip(rng.uniform(-0.4, 0.4, 60), rng.uniform(-3, 3, 60), strict=True)])
    fc = FootContact(MODEL)
    np.testing.assert_array_equal(np.array([fc.step(p) for p in q]), root_trajectory(q, MODEL))


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="switch_m"):
        FootContact(MODEL, switch_m=float("nan"))


def test_the_skeleton_gives_each_sensors_linear_acceleration() -> None:
    """sensor_accelerations from the emulator's own truth (segments, root, sensors) against the
    specific force its sensor model computed less gravity: exact for sensors half way down
    their bones, and within a fifth where they sit 4 cm off the bone (the model's default,
    which the function cannot know)."""
    from dataclasses import replace

    from suitlink.emulator.motion import build_script
    from suitlink.emulator.sensors import SensorErrors, Suit
    from suitlink.fusion.quaternion import rotate_inverse
    from suitlink.fusion.translation import sensor_accelerations

    clip = build_script("walk:4,arms:2", 100.0, BodyModel.from_height(1.75))
    for offset, tol in ((0.0, 1e-6), (0.04, 0.2)):
        suit = Suit(clip, errors=replace(SensorErrors(), mount_offset_m=offset), seed=2)
        true = suit.force - rotate_inverse(suit.q_sensor, np.array([0.0, 0.0, 9.80665]))
        got = sensor_accelerations(clip.q, clip.root_m, suit.q_sensor, suit.model, 100.0)
        inner = slice(5, -5)  # the ends: one difference each way missing
        err = np.sqrt(np.mean((got[inner] - true[inner]) ** 2))
        assert err <= tol * np.sqrt(np.mean(true[inner] ** 2)), (offset, err)
