"""The `reach` goal in the trajectory core (issue 16 item 4), in simulated time: the reach
planner's route streamed as a chain of rest-to-rest joint legs and a final straight approach,
every setpoint within the limits and clear of the scene's obstacles by the margin; the reply's
plan; `no_path` for a target no route reaches; bad reach goals named by field."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest

from common.errors import MessageError
from common.messages import MotionGoal, MotionGoalReply
from hybrid_arm.collision.checker import ArmChecker
from hybrid_arm.collision.reach_scenes import ReachScene, load_reach_scenes
from tests.test_trajectory_core import KIN, LIMITS, MODEL, Q_MID, Sim, assert_within_limits
from tests.test_trajectory_world import receive_world

SCENES = Path(__file__).parent / "data" / "scenes" / "reach_targets.toml"
CHECKER = ArmChecker(MODEL)


@functools.cache
def scene(name: str) -> ReachScene:
    return next(s for s in load_reach_scenes(SCENES) if s.name == name)


def reach_goal(s: ReachScene) -> dict:
    t = s.target
    goal: dict = {"type": "reach", "position": t.position_m.tolist(), "approach": t.approach_m}
    if t.orientation is not None:
        goal["orientation"] = t.orientation.tolist()
    else:
        goal["pitch"] = t.pitch_rad
        if t.roll_rad is not None:
            goal["roll"] = t.roll_rad
    return goal


def run_reach(s: ReachScene) -> tuple[Sim, MotionGoalReply]:
    sim = Sim(s.start)
    receive_world(sim, *s.world.obstacles, version=1)
    reply = sim.submit(**reach_goal(s))
    if reply.goal_id:
        sim.run(20000)
    return sim, reply


def pitch_of(q) -> float:
    """The approach axis's elevation (the paper's pitch): z of the tool's z axis."""
    rot = KIN.fk(np.asarray(q))[1][0]
    return math.asin(max(-1.0, min(1.0, rot[2, 2])))


def test_a_reach_beyond_the_table_ducks_under_it_and_arrives():
    s = scene("fruit_beyond_table")
    sim, reply = run_reach(s)
    assert reply.goal_id, reply
    plan = reply.plan
    assert plan is not None and plan.ducked
    assert plan.clearance is not None and plan.clearance >= CHECKER.geometry.margin_m
    assert plan.duration == pytest.approx(reply.duration)
    assert sim.final(reply.goal_id).state == "succeeded"
    q = sim.positions()
    np.testing.assert_allclose(q[-1], plan.solution, atol=1e-7)
    np.testing.assert_allclose(KIN.fk(q[-1])[0][0], s.target.position_m, atol=1e-6)
    assert abs(pitch_of(q[-1]) - s.target.pitch_rad) < 1e-6
    assert_within_limits(np.vstack([np.tile(s.start, (3, 1)), q]), LIMITS)
    # every streamed setpoint clear of every obstacle by the margin (less the sampling bound)
    guaranteed, _ = CHECKER.guaranteed_clearance(
        CHECKER.geometry.margin_m, CHECKER.geometry.self_margin_m, 0.0025, 0.002
    )
    d = CHECKER.obstacle_distances(q, s.world.obstacles).min()
    assert d >= guaranteed, d
    # the last approach_m is straight along the tool's z axis, the orientation fixed
    tail = KIN.fk(q[-60:])[0]
    axis = KIN.fk(q[-1])[1][0][:, 2]
    off = tail - s.target.position_m
    along = off @ axis
    assert np.abs(off - np.outer(along, axis)).max() < 1e-6


def test_a_reach_with_no_path_is_refused_no_path_and_moves_nothing():
    s = scene("fruit_too_high")
    sim, reply = run_reach(s)
    assert reply.goal_id == "" and reply.reason == "no_path", reply
    assert reply.message.startswith("reach: unreachable: "), reply.message
    assert sim.ex.motion is None and sim.step() is None


def test_a_reach_with_no_world_received_is_planned_against_none():
    sim = Sim(Q_MID)
    p, _ = KIN.fk(Q_MID)
    reply = sim.submit(type="reach", position=(p[0] + [0.05, 0.0, 0.0]).tolist(), pitch=0.3)
    assert reply.goal_id, reply
    assert reply.plan is not None and reply.plan.clearance is None  # no obstacle to be near
    assert not reply.plan.ducked
    sim.run(20000)
    assert sim.final(reply.goal_id).state == "succeeded"
    np.testing.assert_allclose(KIN.fk(sim.positions()[-1])[0][0], p[0] + [0.05, 0, 0], atol=1e-6)


def test_the_reply_with_its_plan_round_trips():
    s = scene("fruit_beyond_table")
    _, reply = run_reach(s)
    again = MotionGoalReply.from_bytes(reply.to_bytes())
    assert again == reply
    assert set(reply.to_dict()["plan"]) == {"solution", "ducked", "clearance", "duration"}


@pytest.mark.parametrize(
    "fields, named",
    [
        ({"position": [0.9, 0.2, 0.4]}, "orientation"),
        ({"position": [0.9, 0.2, 0.4], "pitch": 0.1, "orientation": [0, 0, 0, 1]}, "orientation"),
        ({"position": [0.9, 0.2, 0.4], "orientation": [0, 0, 0, 1], "roll": 0.1}, "roll"),
        ({"position": [0.9, 0.2, 0.4], "pitch": 2.0}, "pitch"),
        ({"position": [0.9, 0.2, 0.4], "pitch": 0.1, "roll": 4.0}, "roll"),
        ({"position": [0.9, 0.2, 0.4], "pitch": 0.1, "approach": -0.01}, "approach"),
        ({"position": [0.9, 0.2, 0.4], "pitch": 0.1, "approach": 2.0}, "approach"),
        ({"position": [0.9, 0.2, float("nan")], "pitch": 0.1}, "position[2]"),
        ({"pitch": 0.1}, "position"),
        ({"position": [0.9, 0.2, 0.4], "orientation": [0, 0, 0, 2]}, "orientation"),
    ],
)
def test_a_bad_reach_goal_names_the_field(fields, named):
    with pytest.raises(MessageError) as err:
        MotionGoal.from_dict({"type": "reach", **fields})
    assert err.value.field == named, err.value
