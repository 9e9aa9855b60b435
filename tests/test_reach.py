"""The reach planner (hybrid_arm.collision.reach, issue 16 items 4-5): greenhouse scenes with
fruit targets are solved or refused with the right reason, and every accepted plan is checked
independently: each leg sampled densely (uniformly in its own parameter, far finer than the
planner's certification) against every obstacle and the arm itself with the exact distances,
the joint limits and carriage constraints at every sample, and FK of the solution at the
target to 1e-9 m."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.config import load_arm_model
from common.errors import MessageError
from hybrid_arm.collision.checker import ArmChecker, as_arrays
from hybrid_arm.collision.messages import obstacle_from_dict
from hybrid_arm.collision.reach import (
    JointLeg,
    LinearLeg,
    NoPath,
    ReachPlan,
    ReachTarget,
    plan_reach,
)
from hybrid_arm.collision.reach_scenes import load_reach_scenes
from hybrid_arm.collision.world import World
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.rotations import quat_to_matrix

SCENES = Path(__file__).resolve().parent / "data" / "scenes"
MODEL = load_arm_model()
KIN = ArmKinematics(MODEL)
CHECKER = ArmChecker(MODEL)
MARGIN, SELF_MARGIN = CHECKER.geometry.margin_m, CHECKER.geometry.self_margin_m
HOME = np.array([0.045, 0.55, 0.0, 0.0, 0.0, 0.0])
UPRIGHT = np.array([0.05, 0.15, 0.0, 0.0, np.pi / 2, 0.0])
ALL = load_reach_scenes(SCENES / "reach_targets.toml")
DENSE_STEP_M = 1e-3  # the test's samples: one per mm of end-point or slider motion, or finer


def plan(start, target, world, **kw):
    return plan_reach(start, target, world, kinematics=KIN, checker=CHECKER, **kw)


def dense_path(start: np.ndarray, result: ReachPlan) -> np.ndarray:
    """Every leg sampled densely: joint legs uniformly in joint space (at least one sample per
    0.5 mrad / 0.5 mm of the largest joint step), linear legs by IK every 0.5 mm."""
    out, q = [start[None]], start
    for leg in result.legs:
        if isinstance(leg, JointLeg):
            n = int(np.ceil(np.abs(leg.joints - q).max() / 5e-4)) + 1
            out.append(q + np.linspace(0, 1, n)[:, None] * (leg.joints - q))
        else:
            p0, _ = KIN.fk(q)
            n = int(np.ceil(np.linalg.norm(leg.position_m - p0[0]) / 5e-4)) + 1
            pos = p0[0] + np.linspace(0, 1, n)[:, None] * (leg.position_m - p0[0])
            rot = np.broadcast_to(quat_to_matrix(leg.orientation), (n, 3, 3))
            joints, valid = KIN.ik_branches(pos, rot)
            branch = int(np.argmin(np.linalg.norm(joints[-1] - leg.joints, axis=1)))
            assert valid[:, branch].all()
            assert np.linalg.norm(joints[0, branch] - q) < 1e-6  # the leg starts where we are
            out.append(joints[:, branch])
        q = leg.joints
    return np.vstack(out)


def assert_plan_is_clear(start, result: ReachPlan, world, target: ReachTarget):
    q = dense_path(start, result)
    assert KIN.within_limits(q).all()
    obs = as_arrays(world)
    clear = np.inf
    for k in range(0, len(q), 2000):
        part = q[k : k + 2000]
        if obs.ids:
            d = CHECKER.obstacle_distances(part, obs).min(axis=(1, 2))
            clear = min(clear, float(d.min()))
            assert d.min() >= MARGIN - 1e-9, f"{d.min()} at sample {k + int(np.argmin(d))}"
        assert CHECKER.self_distances(part).min() >= SELF_MARGIN - 1e-9
    assert np.allclose(q[-1], result.solution)
    # Both are minima over samples (the planner's and these dense ones, not the same points), so
    # the planner's may sit below the dense one by what a dense step misses near a minimum: a
    # hypothesis case found 4e-9 m; 1 um is far below anything that matters and still exact.
    assert result.clearance_m >= MARGIN and result.clearance_m >= clear - 1e-6
    position, rotation = KIN.fk(result.solution)
    assert np.abs(position[0] - target.position_m).max() < 1e-9
    approach = rotation[0][:, 2]
    if target.orientation is not None:
        assert np.abs(rotation[0] - quat_to_matrix(target.orientation)).max() < 1e-9
    else:
        assert abs(np.arcsin(np.clip(approach[2], -1, 1)) - target.pitch_rad) < 1e-9


@pytest.mark.parametrize("scene", ALL, ids=[s.name for s in ALL])
def test_scene(scene):
    result = plan(scene.start, scene.target, scene.world)
    if scene.expect in ("straight", "ducked", "solved"):
        assert isinstance(result, ReachPlan), result
        assert_plan_is_clear(scene.start, result, scene.world, scene.target)
        if scene.expect == "straight":
            assert result.route == "straight" and not result.ducked
        if scene.expect == "ducked":
            assert result.ducked and any(getattr(x, "purpose", "") == "lower" for x in result.legs)
    else:
        assert isinstance(result, NoPath) and result.reason == scene.expect, result
        assert "mm" in result.message  # names where


def test_an_empty_world_is_a_straight_move_and_a_linear_approach():
    target = ReachTarget(np.array([0.6, 0.2, 0.35]), pitch_rad=0.0, approach_m=0.08)
    result = plan(HOME, target, World())
    assert isinstance(result, ReachPlan) and result.route == "straight" and not result.ducked
    assert [type(x) for x in result.legs] == [JointLeg, LinearLeg]
    pre, _ = KIN.fk(result.legs[0].joints)
    _, rot = KIN.fk(result.solution)
    assert np.allclose(pre[0], target.position_m - 0.08 * rot[0][:, 2], atol=1e-9)
    assert_plan_is_clear(HOME, result, World(), target)


def test_no_approach_means_no_linear_leg_and_a_full_pose_is_kept():
    q = np.array([0.3, 0.8, 0.4, -0.3, 1.2, 0.5])
    pos, rot = KIN.fk(q)
    from hybrid_arm.kinematics.rotations import matrix_to_quat

    target = ReachTarget(pos[0], orientation=matrix_to_quat(rot[0]))
    result = plan(HOME, target, World())
    assert isinstance(result, ReachPlan) and len(result.legs) == 1
    assert_plan_is_clear(HOME, result, World(), target)


def test_the_roll_when_given_is_kept_and_when_free_joint4_stays():
    target = ReachTarget(np.array([0.6, 0.2, 0.35]), pitch_rad=0.2, roll_rad=0.7)
    free = ReachTarget(np.array([0.6, 0.2, 0.35]), pitch_rad=0.2)
    start = HOME.copy()
    start[5] = -1.0
    kept = plan(start, target, World())
    stays = plan(start, free, World())
    assert isinstance(kept, ReachPlan) and isinstance(stays, ReachPlan)
    assert stays.solution[5] == pytest.approx(-1.0)
    ref = KIN.ik_pitch(target.position_m, 0.2, 0.7).joints
    assert np.any(np.abs(ref - kept.solution).max(axis=1) < 1e-9)


def test_the_current_pose_in_collision_is_refused_as_blocked():
    box = obstacle_from_dict(
        {"id": "crate", "shape": "box", "center": [0.3, 0.0, 0.3], "size": [0.2, 0.2, 0.2]}
    )
    target = ReachTarget(np.array([0.6, 0.2, 0.35]), pitch_rad=0.0)
    result = plan(HOME, target, (box,))
    assert isinstance(result, NoPath) and result.reason == "blocked"
    assert "crate" in result.message


def test_a_world_frame_obstacle_moves_with_the_base():
    table = obstacle_from_dict(
        {
            "id": "table",
            "shape": "box",
            "frame": "world",
            "center": [2.90, 0.0, 0.50],
            "size": [0.30, 0.80, 0.06],
        }
    )
    world = World((table,), 1)
    target = ReachTarget(np.array([1.15, 0.2, 0.38]), pitch_rad=0.0, approach_m=0.05)
    far = plan(UPRIGHT, target, world)  # the table 2.9 m away: straight
    near = plan(UPRIGHT, target, world, base_x_m=2.0)  # now 0.9 m away: duck
    assert isinstance(far, ReachPlan) and far.route == "straight"
    assert isinstance(near, ReachPlan) and near.ducked
    assert_plan_is_clear(UPRIGHT, near, World(world.in_frame_a(2.0), 1), target)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"position_m": [0.1, 0.2], "pitch_rad": 0.0}, "position_m"),
        ({"position_m": [0.1, 0.2, float("nan")], "pitch_rad": 0.0}, "position_m"),
        ({"position_m": [0.5, 0.2, 0.3]}, "orientation"),
        ({"position_m": [0.5, 0.2, 0.3], "orientation": [0, 0, 0, 2]}, "orientation"),
        ({"position_m": [0.5, 0.2, 0.3], "pitch_rad": 2.0}, "pitch_rad"),
        ({"position_m": [0.5, 0.2, 0.3], "pitch_rad": 0.0, "roll_rad": 9.0}, "roll_rad"),
        ({"position_m": [0.5, 0.2, 0.3], "pitch_rad": 0.0, "approach_m": -0.1}, "approach_m"),
        ({"position_m": [0.5, 0.2, 0.3], "pitch_rad": 0.0, "approach_m": True}, "approach_m"),
    ],
)
def test_a_bad_target_names_the_field(kwargs, field):
    with pytest.raises(MessageError) as err:
        ReachTarget(**kwargs)
    assert err.value.field == field
