"""Procedural motion: continuous, grounded, and the moves it says."""

from __future__ import annotations

import numpy as np
import pytest

from suitlink.emulator.motion import MOVES, MotionError, build_script, move
from suitlink.fusion import quaternion as qt
from suitlink.fusion.skeleton import SEGMENTS, BodyModel, forward_kinematics
from suitlink.fusion.translation import contact_points

MODEL = BodyModel.from_height(1.75)
IDX = SEGMENTS.index


def rates(q: np.ndarray, rate: float) -> np.ndarray:
    """Largest segment angular rate per frame step, rad/s."""
    return qt.angle_between(q[1:], q[:-1]).max(axis=-1) * rate


@pytest.mark.parametrize("name", sorted(set(MOVES) - {"acccal"}))  # (the case on a table: below)
def test_every_move_is_smooth_and_grounded(name: str) -> None:
    c = move(name, 6.0, 100.0, MODEL)
    assert c.q.shape == (600, 23, 4) and np.allclose(np.linalg.norm(c.q, axis=-1), 1)
    assert rates(c.q, 100.0).max() < 12.0  # no jumps (a fast turn peaks near 8 rad/s)
    # the truth stands on its feet: heels and balls in the world, the lowest on the floor, and
    # from one frame to the next some point near the floor (the anchor hands over at 5 mm)
    # does not slide
    feet = contact_points(c.q, MODEL) + c.root_m[:, None, :]
    np.testing.assert_allclose(feet[..., 2].min(axis=1), 0.0, atol=1e-9)
    grounded = (feet[1:, :, 2] < 0.02) & (feet[:-1, :, 2] < 0.02)
    slide = np.linalg.norm(feet[1:, :, :2] - feet[:-1, :, :2], axis=-1)
    assert np.where(grounded, slide, np.inf).min(axis=1).max() < 1e-9
    assert feet[..., 2].min() > -1e-9  # and nothing goes through it


def test_moves_start_and_end_in_the_n_pose_except_the_turn_heading() -> None:
    for name in ("walk", "squat", "arms", "idle"):
        c = move(name, 4.0, 100.0, MODEL)
        for k in (0, -1):
            rel = qt.mul(qt.conj(c.q[k, 0]), c.q[k])  # every segment relative to the pelvis
            assert np.degrees(qt.angle_between(rel, np.array([1.0, 0, 0, 0]))).max() < 1.0


def test_tpose_raises_the_arms_sideways() -> None:
    c = move("tpose", 6.0, 100.0, MODEL)
    fk = forward_kinematics(c.q, MODEL, c.root_m)
    mid = 300
    hand, shoulder = fk[mid, IDX("RightHand")], fk[mid, IDX("RightUpperArm")]
    assert abs(hand[2] - shoulder[2]) < 0.02
    # facing north (default), the right hand points east
    assert hand[0] - shoulder[0] > 0.25


def test_walk_moves_forward_at_walking_speed() -> None:
    c = move("walk", 10.0, 100.0, MODEL)
    d = c.root_m[-1] - c.root_m[0]
    assert 10.0 < d[1] < 15.0 and abs(d[0]) < 0.2  # north, 1.0–1.5 m/s on average
    # a gait, not a shuffle: each foot's heel lands, then its ball, then the other foot's heel
    feet = contact_points(c.q, MODEL)[..., 2]
    low = np.argmin(feet[200:800], axis=1)
    order = low[np.flatnonzero(np.diff(low)) + 1]
    assert len(order) >= 16 and set(np.diff(order) % 4) == {1}


def test_script_is_continuous_across_moves() -> None:
    c = build_script("npose:1,walk:4,turn:4,squat:3", 100.0, MODEL)
    assert c.frames == 1200
    assert rates(c.q, 100.0).max() < 12.0
    assert np.abs(np.diff(c.root_m, axis=0)).max() < 0.05  # no teleport between moves


def test_an_endless_clip_continues_where_it_ended() -> None:
    c = move("walk", 4.0, 100.0, MODEL)
    q_end, r_end = c.frame(c.frames - 1)
    q_next, r_next = c.frame(c.frames)
    assert np.degrees(qt.angle_between(q_next, q_end)).max() < 2.0
    assert np.linalg.norm(r_next - r_end) < 0.05
    assert c.frame(3 * c.frames + 5)[1][1] > 3 * 3.5  # still walking north after three loops


def test_resample_keeps_the_motion() -> None:
    c = move("arms", 3.0, 100.0, MODEL)
    d = c.resample(250.0)
    assert d.frames == 750
    np.testing.assert_allclose(d.q[::5][:150], c.q[::2][:150], atol=0.02)


@pytest.mark.parametrize(("script", "message"), [("dance:3", "unknown motion 'dance'"),
                                                 ("walk:abc", "not a number of seconds"),
                                                 ("walk:-2", "must be positive"),
                                                 ("", "empty motion script")])
def test_bad_scripts(script: str, message: str) -> None:
    with pytest.raises(MotionError, match=message):
        build_script(script, 100.0)


def test_the_accelerometer_routine_holds_the_case_still_on_every_side_and_edge() -> None:
    c = move("acccal", 41.8 + 1e-9, 100.0, MODEL)  # 19 positions of 2.2 s: 1.2 s still, 1 s turn
    assert c.q.shape == (4180, 23, 4) and rates(c.q, 100.0).max() < 4.0
    # one rigid piece: every segment turned alike, the root where it started
    assert np.degrees(qt.angle_between(c.q, c.q[:, :1])).max() < 1e-4
    assert np.abs(c.root_m - c.root_m[0]).max() == 0.0
    # the body's up at the middle of each hold: the six sides, then the twelve edges
    up = qt.rotate_inverse(c.q[60::220, 0], [0.0, 0.0, 1.0])
    assert up.shape == (19, 3)
    assert np.allclose(np.sort(np.abs(up[:6]), axis=1)[:, 2], 1.0)
    assert np.allclose(np.sort(np.abs(up[6:18]), axis=1)[:, 1:], np.sqrt(0.5))
    assert len({tuple(np.round(u, 3)) for u in up[:18]}) == 18  # all different
    assert np.allclose(up[18], [0.0, 0.0, 1.0])  # back upright: a script goes on from it
    held = qt.angle_between(c.q[1:], c.q[:-1]).max(axis=-1) == 0.0
    assert held[:120].all() and not held[120:220].any() and held[220:340].all()
    with pytest.raises(MotionError, match="acccal needs at least 42 s"):
        move("acccal", 20.0, 100.0, MODEL)
