"""The reach planner on random scenes (hypothesis): whatever it plans clears every obstacle and
itself by the margins at dense samples of every leg, keeps the joint limits and carriage
constraints, and ends at the target; whatever it refuses, it refuses with one of the reasons."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, assume, event, example, given, settings
from hypothesis import strategies as st

from hybrid_arm.collision.messages import obstacle_from_dict
from hybrid_arm.collision.reach import REASONS, NoPath, ReachPlan, ReachTarget
from hybrid_arm.kinematics.rotations import matrix_to_quat
from tests.test_reach import CHECKER, HOME, KIN, MODEL, UPRIGHT, assert_plan_is_clear, plan

coord = st.floats(-1.0, 1.0)


@st.composite
def obstacle(draw, k: int):
    x = draw(st.floats(0.2, 1.3))
    y = draw(st.floats(-0.6, 0.6))
    z = draw(st.floats(0.1, 0.9))
    if draw(st.booleans()):
        size = [draw(st.floats(0.03, 0.5)) for _ in range(3)]
        return obstacle_from_dict(
            {"id": f"box{k}", "shape": "box", "center": [x, y, z], "size": size}
        )
    axis = [draw(coord), draw(coord), draw(coord)]
    if np.linalg.norm(axis) < 0.1:
        axis = [0.0, 1.0, 0.0]
    return obstacle_from_dict(
        {
            "id": f"pipe{k}",
            "shape": "cylinder",
            "center": [x, y, z],
            "axis": axis,
            "radius": draw(st.floats(0.01, 0.08)),
            "length": draw(st.floats(0.1, 1.5)),
        }
    )


@st.composite
def scenes(draw):
    n = draw(st.integers(1, 3))
    obstacles = tuple(draw(obstacle(k)) for k in range(n))
    start = HOME if draw(st.booleans()) else UPRIGHT
    # A target some legal configuration reaches (FK of it), as a full pose or position + pitch.
    lo, hi = KIN.lower, KIN.upper
    s1 = draw(st.floats(lo[0], 0.6))
    spacing = draw(st.floats(MODEL.min_carriage_spacing_m, MODEL.max_carriage_spacing_m))
    q = np.array([s1, min(s1 + spacing, hi[1])] + [draw(st.floats(-2.5, 2.5)) for _ in range(4)])
    assume(KIN.within_limits(q)[0])
    position, rotation = KIN.fk(q)
    approach_m = draw(st.sampled_from([0.0, 0.03, 0.08]))
    if draw(st.booleans()):
        target = ReachTarget(
            position[0], orientation=matrix_to_quat(rotation[0]), approach_m=approach_m
        )
    else:
        pitch = float(np.arcsin(np.clip(rotation[0][2, 2], -1, 1)))
        target = ReachTarget(position[0], pitch_rad=pitch, approach_m=approach_m)
    return obstacles, start, target


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_a_random_scene_never_gets_a_colliding_plan(scene):
    obstacles, start, target = scene
    assume(CHECKER.free(start, obstacles)[0])  # (a start inside a margin: test_reach.py)
    result = plan(start, target, obstacles)
    event(f"plan {result.route}" if isinstance(result, ReachPlan) else result.reason)
    if isinstance(result, ReachPlan):
        assert_plan_is_clear(start, result, obstacles, target)
    else:
        assert isinstance(result, NoPath) and result.reason in REASONS and result.message
        assert "current pose is too close" not in result.message


@st.composite
def tables(draw):
    """A table across the rail at a random place and height, a fruit beyond or under it."""
    x = draw(st.floats(0.65, 0.95))
    bottom = draw(st.floats(0.40, 0.52))
    table = obstacle_from_dict(
        {
            "id": "table",
            "shape": "box",
            "center": [x, 0.0, bottom + 0.03],
            "size": [draw(st.floats(0.1, 0.4)), draw(st.floats(0.6, 1.2)), 0.06],
        }
    )
    position = np.array(
        [draw(st.floats(x - 0.1, 1.25)), draw(st.floats(0.1, 0.3)), draw(st.floats(0.25, 0.4))]
    )
    target = ReachTarget(position, pitch_rad=0.0, approach_m=draw(st.sampled_from([0.0, 0.05])))
    return (table,), target


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tables())
@example(  # CI found it: the planner's clearance 4e-9 m below the dense check's (both sampled)
    (
        (
            obstacle_from_dict(
                {
                    "id": "table",
                    "shape": "box",
                    "center": [0.7869851690570768, 0.0, 0.496796875],
                    "size": [0.1328125, 1.0, 0.06],
                }
            ),
        ),
        ReachTarget(np.array([1.109375, 0.109375, 0.2890625]), pitch_rad=0.0, approach_m=0.05),
    )
)
def test_a_random_table_is_ducked_under_without_a_collision(scene):
    obstacles, target = scene
    result = plan(UPRIGHT, target, obstacles)
    event(f"plan {result.route}" if isinstance(result, ReachPlan) else result.reason)
    if isinstance(result, ReachPlan):
        assert_plan_is_clear(UPRIGHT, result, obstacles, target)
    else:
        assert result.reason in REASONS and "mm" in result.message
