"""A world that changes (issue 16), in simulated time: a new arm/world/state during a motion
re-checks the rest of it (aborting with `collision` and stopping, jerk-limited, before the
obstacle); a world that puts the arm's pose inside a margin is accepted, the supervisor is
warned on arm/fault, and only goals that move out of it are taken."""

from __future__ import annotations

import functools

import numpy as np

from hybrid_arm.collision.checker import ArmChecker
from hybrid_arm.collision.messages import BoxObstacle
from tests.test_trajectory_core import KIN, LIMITS, MODEL, Q_MID, Sim, assert_within_limits
from tests.test_trajectory_world import Q_SLID, assert_collision, receive_world

CHECKER = ArmChecker(MODEL)
MARGIN = CHECKER.geometry.margin_m


def box(name: str, center, size=0.04) -> BoxObstacle:
    c = tuple(float(v) for v in center)
    return BoxObstacle(id=name, shape="box", center=c, size=(size,) * 3, frame="A")


def clearance(q: np.ndarray, *obstacles) -> np.ndarray:
    """(N,) smallest signed distance of each configuration to the obstacles."""
    return CHECKER.obstacle_distances(np.atleast_2d(q), tuple(obstacles)).min(axis=(1, 2))


def along(fraction: float) -> np.ndarray:
    return Q_MID + fraction * (Q_SLID - Q_MID)  # the joint goal's path: a joint-space line


def tool_at(q) -> np.ndarray:
    return KIN.fk(q)[0][0]


# ---------------------------------------------------------------------------- a changed world
def test_an_obstacle_put_ahead_during_a_joint_goal_aborts_it_and_stops_before_it():
    sim = Sim(Q_MID)
    receive_world(sim, version=1)
    reply = sim.submit(type="joint", joints=Q_SLID.tolist())
    assert reply.goal_id
    sim.run(40)
    ahead = box("crate", tool_at(along(0.9)))
    receive_world(sim, ahead, version=2)
    sim.ex.recheck_now(sim.now)
    since = len(sim.setpoints)
    sim.run(3000)
    final = sim.final(reply.goal_id)
    assert final.state == "aborted" and final.reason.startswith("collision: "), final
    assert "obstacle 'crate'" in final.reason and "version 2" in final.reason, final.reason
    after = sim.positions(since)
    assert clearance(after, ahead).min() > 0.0  # stopped before contact
    assert not np.allclose(after[-1], Q_SLID, atol=1e-3)  # did not get there
    np.testing.assert_allclose(sim.velocities()[-1], 0.0, atol=1e-9)
    assert_within_limits(sim.positions(), LIMITS)  # the stop is jerk-limited


def test_a_change_that_leaves_the_rest_clear_changes_nothing():
    runs = []
    for far in (False, True):
        sim = Sim(Q_MID)
        receive_world(sim, version=1)
        reply = sim.submit(type="joint", joints=Q_SLID.tolist())
        sim.run(40)
        if far:
            receive_world(sim, box("far", tool_at(Q_MID) + [0.0, 1.0, 0.0]), version=2)
            sim.ex.recheck_now(sim.now)
        sim.run(3000)
        assert sim.final(reply.goal_id).state == "succeeded"
        runs.append(sim.positions())
    np.testing.assert_array_equal(runs[0], runs[1])


def test_the_same_world_again_is_not_checked_again():
    sim = Sim(Q_MID)
    receive_world(sim, version=1)
    sim.submit(type="joint", joints=Q_SLID.tolist())
    sim.run(10)
    receive_world(sim, version=1)  # the 1 Hz repeat
    assert sim.ex.take_recheck() is None
    receive_world(sim, box("far", (5.0, 5.0, 5.0)), version=2)
    assert sim.ex.take_recheck() is not None


def test_a_recheck_of_a_replaced_motion_checks_the_new_one_and_an_older_world_is_dropped():
    sim = Sim(Q_MID)
    receive_world(sim, version=1)
    sim.submit(type="joint", joints=Q_SLID.tolist())
    sim.run(10)
    receive_world(sim, box("crate", tool_at(along(0.9))), version=2)
    ticket = sim.ex.take_recheck()
    problem = sim.ex.run_recheck(ticket)
    assert problem is not None and problem.hit.obstacle == "crate"
    back = sim.submit(type="joint", joints=Q_MID.tolist())  # checked against version 2
    assert back.goal_id
    sim.ex.apply_recheck(ticket, problem, sim.now)  # for the motion it replaced
    assert sim.final(back.goal_id).state == "active"
    again = sim.ex.take_recheck()
    assert again is not None and again.goal_id == back.goal_id
    receive_world(sim, version=3)
    sim.ex.take_recheck()
    sim.ex.apply_recheck(again, problem, sim.now)  # for version 2, now replaced: moot
    assert sim.final(back.goal_id).state == "active"
    sim.run(3000)
    assert sim.final(back.goal_id).state == "succeeded"


# ---------------------------------------------------------------------------- the pose inside
@functools.cache
def crate_at_clearance(target_m: float, name="crate") -> BoxObstacle:
    """A 4 cm box on +x from the tool, placed (bisection) so that the arm at Q_MID is
    target_m from it."""
    p, d = tool_at(Q_MID), np.array([1.0, 0.0, 0.0])
    near, far = 0.0, 0.5
    for _ in range(32):
        mid = (near + far) / 2
        if clearance(Q_MID, box(name, p + mid * d))[0] < target_m:
            near = mid
        else:
            far = mid
    return box(name, p + far * d)


def test_a_world_with_the_pose_inside_is_taken_and_the_supervisor_warned():
    sim = Sim(Q_MID)
    inside = crate_at_clearance(MARGIN / 2)
    receive_world(sim, inside, version=1)
    assert sim.ex.planner.world is not None and sim.ex.planner.world.version == 1
    faults = sim.ex.drain_faults()
    assert len(faults) == 1, faults
    fault = faults[0]
    assert (fault.code, fault.severity, fault.source) == (
        "pose_in_collision",
        "warning",
        "trajectory",
    )
    assert "obstacle 'crate'" in fault.message and "10.0 mm" in fault.message, fault.message
    receive_world(sim, inside, version=1)  # the repeat: told once
    assert sim.ex.drain_faults() == []


def test_from_inside_only_a_goal_that_moves_out_is_taken():
    away = Q_MID - np.array([0.1, 0.1, 0, 0, 0, 0])  # the whole arm 10 cm along -x
    closer = Q_MID + np.array([0.02, 0.02, 0, 0, 0, 0])
    inside = crate_at_clearance(MARGIN / 2)
    for target, taken in ((away, True), (closer, False), (Q_MID, False)):
        sim = Sim(Q_MID)
        receive_world(sim, inside, version=1)
        reply = sim.submit(type="joint", joints=target.tolist())
        if not taken:
            assert_collision(reply)
            assert "starts inside the margin" in reply.message, reply.message
            continue
        assert reply.goal_id, reply
        sim.run(3000)
        assert sim.final(reply.goal_id).state == "succeeded"
        assert clearance(sim.positions(), inside)[-1] > MARGIN


def test_from_inside_a_path_that_leaves_then_comes_back_is_refused():
    away = Q_MID - np.array([0.2, 0.2, 0, 0, 0, 0])
    inside = crate_at_clearance(MARGIN / 2)
    other = box("post", tool_at(Q_MID - np.array([0.15, 0.15, 0, 0, 0, 0])))
    sim = Sim(Q_MID)
    receive_world(sim, inside, other, version=1)
    reply = sim.submit(type="joint", joints=away.tolist())
    assert_collision(reply, "post")
    assert "starts inside the margin" in reply.message
