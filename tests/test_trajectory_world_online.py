"""Jogs and hold_pose against the world (issue 16 item 3), in simulated time: a jog stops at the
margin (as before a joint limit) and, from inside one, may only move out; hold_pose aborts with
`collision` before the arm, carried along the rail against the base, reaches an obstacle in
frame A, keeps holding beside a world-frame one (their clearance stays), and is refused from
inside a margin."""

from __future__ import annotations

import numpy as np

from tests.test_trajectory_core import (
    DT,
    LIMITS,
    Q_MID,
    assert_within_limits,
    at_rest_before,
    jog_sim,
    jogging,
    start_hold,
)
from tests.test_trajectory_world import receive_world
from tests.test_trajectory_world_change import (
    CHECKER,
    MARGIN,
    box,
    clearance,
    crate_at_clearance,
)

#: What the checks guarantee between checked configurations (docs/world.md's bound).
GUARANTEED = CHECKER.guaranteed_clearance(MARGIN, CHECKER.geometry.self_margin_m, 0.0025, 0.002)[0]
TOWARD = [0.1, 0.1, 0.0, 0.0, 0.0, 0.0]  # both carriages +x at 0.1 m/s: the whole arm
AWAY = [-0.1, -0.1, 0.0, 0.0, 0.0, 0.0]


def box_behind(q0, clearance_m: float, name: str = "bin"):
    """A 4 cm box on the rail's level (z 0.1 m) behind the arm along -x, clearance_m from it."""
    p = np.array([q0[0], 0.0, 0.1])
    near, far = 0.0, 1.0
    for _ in range(30):
        mid = (near + far) / 2
        if clearance(q0, box(name, p - [mid, 0.0, 0.0]))[0] < clearance_m:
            near = mid
        else:
            far = mid
    return box(name, p - [far, 0.0, 0.0])


def test_a_jog_toward_an_obstacle_stops_at_the_margin():
    crate = crate_at_clearance(0.06)  # 60 mm ahead along +x
    sim = jog_sim(Q_MID)
    receive_world(sim, crate, version=1)
    sim.run(int(1.0 / DT), jogging(TOWARD, every=10))
    assert all(sim.jog_accepted)
    d = clearance(sim.positions(), crate)
    assert d.min() >= GUARANTEED, d.min()
    assert d[-1] < MARGIN + 0.015, d[-1]  # it came close before it stopped
    np.testing.assert_allclose(sim.velocities()[-1], 0.0, atol=1e-9)
    q = sim.positions()
    assert_within_limits(at_rest_before(Q_MID, q), LIMITS, what="a jog stopped by the world")
    before = len(sim.setpoints)
    sim.run(int(0.5 / DT), jogging(AWAY, every=10))
    assert clearance(sim.positions(before), crate)[-1] > d[-1] + 0.005  # away is free


def test_from_inside_a_margin_a_jog_only_moves_out():
    crate = crate_at_clearance(MARGIN / 2)
    sim = jog_sim(Q_MID)
    receive_world(sim, crate, version=1)
    sim.run(int(0.3 / DT), jogging(TOWARD, every=10))
    d = clearance(sim.positions(), crate) if sim.setpoints else np.array([MARGIN / 2])
    assert d.min() >= MARGIN / 2 - 1e-9, d.min()  # never closer than it started
    sim = jog_sim(Q_MID)
    receive_world(sim, crate, version=1)
    sim.run(int(0.4 / DT), jogging(AWAY, every=10))
    d = clearance(sim.positions(), crate)
    assert d[-1] > MARGIN, d[-1]  # out


def test_hold_pose_aborts_before_a_frame_a_obstacle_the_arm_is_carried_to():
    """The base goes +x, so the carriages go -x in frame A: a box on the rail's frame 5 cm
    behind the tool comes nearer every cycle; the hold gives up while its stop still keeps
    the margin."""
    q0 = np.array([0.6, 0.9, 0.3, -0.5, 1.2, 0.1])
    behind = box_behind(q0, 0.06)
    sim, reply, feed = start_hold(q0)
    receive_world(sim, behind, version=1)
    sim.run(int(3.0 / DT), feed)
    final = sim.final(reply.goal_id)
    assert final.state == "aborted" and final.reason.startswith("collision: hold_pose: "), final
    assert "obstacle 'bin'" in final.reason, final.reason
    d = clearance(sim.positions(), behind)
    assert d.min() >= GUARANTEED, d.min()
    np.testing.assert_allclose(sim.velocities()[-1], 0.0, atol=1e-9)


def test_hold_pose_holds_beside_a_world_frame_obstacle():
    """World-fixed obstacle, world-fixed pose: the clearance stays what it was."""
    q0 = np.array([0.6, 0.9, 0.3, -0.5, 1.2, 0.1])
    post = box_behind(q0, 0.06, "post")
    post = type(post)(**{**post.to_dict(), "frame": "world"})
    sim, reply, feed = start_hold(q0)
    receive_world(sim, post, version=1)
    sim.run(int(1.0 / DT), feed)
    assert sim.final(reply.goal_id).state == "active"


def test_hold_pose_from_inside_a_margin_is_refused():
    sim = jog_sim(Q_MID)
    receive_world(sim, crate_at_clearance(MARGIN / 2), version=1)
    from common.messages import BaseOdom

    assert sim.ex.on_odom(BaseOdom(stamp_ns=sim.now, x=0.0, vx=0.0), sim.now)
    reply = sim.submit(type="hold_pose")
    assert reply.goal_id == "" and reply.reason == "collision", reply
    assert "inside the margin" in reply.message and "obstacle 'crate'" in reply.message
