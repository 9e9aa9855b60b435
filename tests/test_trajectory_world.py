"""Goals checked against the world (issue 16 item 3), in simulated time: once arm/world/state
has been received, a goal whose sampled path comes closer than the margin to an obstacle is
refused with `collision`, naming the body and the obstacle, and streams nothing (or only its
start, for a joint goal from rest checked late); the same goal without the obstacle is taken.
With no world received the executor behaves as before."""

from __future__ import annotations

import numpy as np

from common.messages import ERROR_CODES, BaseOdom, MotionGoal
from hybrid_arm.collision.geometry import BODIES
from hybrid_arm.collision.messages import BoxObstacle, WorldState
from services.trajectory.executor import Provisional
from tests.test_trajectory_core import KIN, Q_MID, Sim

#: Both carriages 0.2 m along the rail: the whole arm slides along x.
Q_SLID = Q_MID + np.array([0.2, 0.2, 0.0, 0.0, 0.0, 0.0])
#: Where the end point is half way: a 4 cm crate there is in the tool's way.
CRATE_AT = tuple(float(v) for v in KIN.fk((Q_MID + Q_SLID) / 2)[0][0])


def crate(center=CRATE_AT, frame: str = "A") -> BoxObstacle:
    return BoxObstacle(id="crate", shape="box", center=center, size=(0.04, 0.04, 0.04), frame=frame)


def receive_world(sim: Sim, *obstacles, version: int = 1) -> None:
    """As the service takes arm/world/state: the bytes decoded, then handed to the executor."""
    payload = WorldState(stamp_ns=sim.now, version=version, obstacles=obstacles).to_bytes()
    sim.ex.on_world(WorldState.from_bytes(payload), sim.now)


def assert_collision(reply, obstacle_id: str = "crate") -> None:
    assert reply.goal_id == "" and reply.reason == "collision", reply
    assert f"obstacle {obstacle_id!r}" in reply.message, reply.message
    assert any(body in reply.message for body in BODIES), reply.message


def test_collision_is_a_contract_error_code():
    assert "collision" in ERROR_CODES


def test_a_joint_goal_through_a_box_is_refused_and_moves_nothing():
    sim = Sim(Q_MID)
    receive_world(sim, crate())
    reply = sim.submit(type="joint", joints=Q_SLID.tolist())
    assert_collision(reply)
    assert reply.message.startswith("joint goal: ")
    assert sim.ex.motion is None and sim.step() is None


def test_the_same_joint_goal_without_the_box_is_taken_and_succeeds():
    for obstacles in ((), (crate(center=(CRATE_AT[0], CRATE_AT[1] + 1.0, CRATE_AT[2])),)):
        sim = Sim(Q_MID)
        receive_world(sim, *obstacles)
        reply = sim.submit(type="joint", joints=Q_SLID.tolist())
        assert reply.goal_id, reply
        sim.run(5000)
        assert sim.final(reply.goal_id).state == "succeeded"
        np.testing.assert_allclose(sim.positions()[-1], Q_SLID, atol=1e-9)


def test_with_no_world_received_nothing_is_checked_against_one():
    sim = Sim(Q_MID)
    assert sim.ex.planner.world is None
    reply = sim.submit(type="joint", joints=Q_SLID.tolist())
    assert reply.goal_id, reply


def test_a_newer_world_replaces_the_old_one():
    sim = Sim(Q_MID)
    receive_world(sim, crate(), version=1)
    assert_collision(sim.submit(type="joint", joints=Q_SLID.tolist()))
    receive_world(sim, version=2)  # the crate removed
    assert sim.submit(type="joint", joints=Q_SLID.tolist()).goal_id


def test_a_linear_goal_through_a_box_is_refused():
    sim = Sim(Q_MID)
    start = KIN.fk(Q_MID)[0][0]
    target = start + np.array([0.2, 0.0, 0.0])  # the end point straight along x, through it
    middle = tuple(float(v) for v in (start + target) / 2)
    receive_world(sim, crate(center=middle))
    reply = sim.submit(type="linear", position=target.tolist())
    assert_collision(reply)
    assert reply.message.startswith("linear path: ")
    assert sim.ex.motion is None
    receive_world(sim, version=2)
    assert sim.submit(type="linear", position=target.tolist()).goal_id


def test_a_world_frame_obstacle_is_where_the_base_odometry_puts_it():
    """Frame A sits at world x = odom.x: a world-frame crate 0.5 m further along x is in the
    way once the base has moved 0.5 m, and not before."""
    moved = (CRATE_AT[0] + 0.5, CRATE_AT[1], CRATE_AT[2])
    sim = Sim(Q_MID)
    receive_world(sim, crate(center=moved, frame="world"))
    assert sim.submit(type="joint", joints=Q_SLID.tolist()).goal_id  # base at 0: 0.5 m away
    sim = Sim(Q_MID)
    receive_world(sim, crate(center=moved, frame="world"))
    assert sim.ex.on_odom(BaseOdom(stamp_ns=sim.now, x=0.5, vx=0.0), sim.now)
    assert_collision(sim.submit(type="joint", joints=Q_SLID.tolist()))


def test_a_joint_goal_from_rest_checked_late_streams_only_its_start_then_is_refused():
    sim = Sim(Q_MID)
    receive_world(sim, crate())
    started = sim.ex.start_goal(MotionGoal(type="joint", joints=Q_SLID.tolist()), sim.now)
    assert isinstance(started, Provisional)
    first = sim.step()
    assert first is not None
    np.testing.assert_array_equal(first.position, Q_MID)  # the start, where the arm is
    reply = sim.ex.finish_goal(started)
    assert_collision(reply)
    for _ in range(200):  # nothing else streams
        assert sim.step() is None
    np.testing.assert_array_equal(sim.q, Q_MID)
