"""Issue 19, the trajectory core's items, in simulated time (the Sim of test_trajectory_core):
carriage spacing under jogs, recovery from inside a carriage constraint, bounded planning,
stamps from the future, absurd jog velocities and the speed_scale floor."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from hypothesis import Phase, example, given, settings
from hypothesis import strategies as st

from common.errors import MessageError, TooLargeError
from common.messages import BaseOdom, MotionCancel, MotionGoal, TeleopJog
from services.trajectory.executor import Executor
from tests.test_trajectory_core import (
    CONFIG,
    DT,
    DT_NS,
    KIN,
    MODEL,
    Q_MID,
    UPPER,
    VEL_TOL,
    Sim,
    assert_continuous,
    at_rest_before,
    fk,
    jog_sim,
    jogging,
    odometry,
)

MIN_SPACING = MODEL.min_carriage_spacing_m
#: A regular pose with the carriages 400 mm apart: room for slider1 to reach full speed
Q_WIDE = np.array([0.2, 0.6, 0.3, -0.5, 1.2, 0.1])


def spacings(sim) -> np.ndarray:
    q = np.array([sp.position for sp in sim.setpoints])
    return q[:, 1] - q[:, 0]


# ---------------------------------------------------------------------------- 1. one carriage
# brakes
@pytest.mark.parametrize("speed", [0.5, 1.0, 1.5])
def test_a_jog_of_slider1_alone_toward_slider2_stops_at_the_minimum_spacing(speed):
    """Regression (issue 19.1): only slider1 moves, so only slider1 brakes; the spacing's stop
    was planned with twice one carriage's limits and the carriages closed to -8 mm."""
    sim = jog_sim(Q_WIDE)
    sim.run(int(1.2 / DT), jogging([speed, 0, 0, 0, 0, 0], every=10))
    s = spacings(sim)
    assert s.min() < Q_WIDE[1] - Q_WIDE[0] - 0.1, "slider1 hardly moved"
    assert s.min() >= MIN_SPACING - 1e-6, f"the carriages came {s.min() * 1000:.1f} mm apart"
    assert np.all(np.abs(np.array([sp.velocity for sp in sim.setpoints[-20:]])) <= VEL_TOL)


@settings(max_examples=6, phases=[Phase.explicit, Phase.reuse, Phase.generate])  # ~0.3 s an example
# Found by CI's search (2026-12-17): a synchronized stop recomputed each cycle closed to 98.5 mm.
@example(v1=0.0, v2=-0.5116514502231173, spacing=0.27529026084248504, joint1=-1.568701179056621)
@given(
    v1=st.floats(-1.5, 1.5),
    v2=st.floats(-1.5, 1.5),
    spacing=st.floats(0.11, 0.6),
    joint1=st.floats(-3.0, 3.0),
)
def test_no_carriage_jog_closes_the_carriages_below_the_minimum(v1, v2, spacing, joint1):
    """Any two carriage velocities (with a serial joint moving too, which the synchronized
    stop waits for), from any spacing: the commanded spacing never goes below the minimum
    (up to the stop's sampling, 0.05 mm)."""
    q0 = Q_WIDE.copy()
    q0[1] = q0[0] + spacing
    sim = jog_sim(q0)
    sim.run(int(0.6 / DT), jogging([v1, v2, joint1, 0, 0, 0], every=10))
    s = spacings(sim)
    assert len(s) == 0 or s.min() >= MIN_SPACING - 5e-5, (
        f"the carriages came {s.min() * 1000:.2f} mm apart"
    )


def test_a_jog_of_both_carriages_toward_each_other_stops_at_the_minimum_spacing():
    sim = jog_sim(Q_WIDE)
    sim.run(int(1.2 / DT), jogging([1.5, -1.5, 0, 0, 0, 0], every=10))
    s = spacings(sim)
    assert MIN_SPACING - 1e-6 <= s.min() < MIN_SPACING + 0.02


# ---------------------------------------------------------------------------- 2. stranded
def squeezed() -> np.ndarray:
    """At rest 72.5 mm apart (what the quick stop of issue 19.1 left): inside the constraint."""
    q = Q_MID.copy()
    q[1] = q[0] + 0.0725
    return q


def test_a_joint_goal_that_widens_a_violated_gap_is_accepted_and_one_that_narrows_it_is_refused():
    q0 = squeezed()
    sim = Sim(q0)
    narrower = q0.copy()
    narrower[1] -= 0.01
    refused = sim.submit(type="joint", joints=list(narrower))
    assert not refused.goal_id and refused.reason == "carriage_constraints", refused
    wider = q0.copy()
    wider[0] -= 0.05  # 122.5 mm: out of the violation
    reply = sim.submit(type="joint", joints=list(wider), speed_scale=0.5)
    assert reply.goal_id, reply
    sim.run(int(3.0 / DT))
    assert sim.final(reply.goal_id).state == "succeeded"
    s = spacings(sim)
    assert s.min() >= q0[1] - q0[0] - 1e-9, "the recovery squeezed the carriages further first"
    assert s[-1] == pytest.approx(0.1225, abs=1e-9)


def test_a_partial_recovery_that_only_widens_is_accepted():
    q0 = squeezed()
    sim = Sim(q0)
    wider = q0.copy()
    wider[1] += 0.01  # still inside the constraint, but wider
    assert sim.submit(type="joint", joints=list(wider)).goal_id


def test_a_jog_out_of_a_violated_gap_moves_and_a_jog_further_in_does_not():
    q0 = squeezed()
    sim = jog_sim(q0)
    sim.run(100, jogging([0, 0.1, 0, 0, 0, 0], every=5))  # slider2 away from slider1
    assert all(sim.jog_accepted) and sim.setpoints, "the recovering jog was not taken"
    assert spacings(sim)[-1] > q0[1] - q0[0] + 0.005, "the recovering jog did not widen the gap"
    sim = jog_sim(q0)
    sim.run(100, jogging([0.1, 0, 0, 0, 0, 0], every=5))  # slider1 toward slider2
    s = spacings(sim)
    assert len(s) == 0 or s.min() >= q0[1] - q0[0] - 1e-9, "a jog squeezed a violated gap further"


def test_a_jog_back_from_beyond_a_joint_limit_is_taken():
    """A quick stop can coast past a joint limit: jogging back inside moves, further out does
    not."""
    q0 = Q_MID.copy()
    q0[2] = UPPER[2] + 0.01
    sim = jog_sim(q0)
    sim.run(100, jogging([0, 0, -0.5, 0, 0, 0], every=5))
    assert sim.setpoints and sim.setpoints[-1].position[2] < q0[2] - 0.01
    sim = jog_sim(q0)
    sim.run(100, jogging([0, 0, 0.5, 0, 0, 0], every=5))
    assert all(sp.position[2] <= q0[2] + 1e-9 for sp in sim.setpoints)


# ---------------------------------------------------------------------------- 3. bounded planning
def test_a_slow_long_goal_is_too_large_before_any_sampling():
    """Regression (issue 19.3): a 5 cm linear goal at speed_scale 0.001 sampled every 2 ms of
    its ~320 s (3 s of IK, 1e-4 ran out of memory): refused with too_large, at once."""
    sim = Sim(Q_MID)
    p = KIN.fk(Q_MID)[0][0]
    t = time.perf_counter()
    with pytest.raises(TooLargeError) as err:
        sim.submit(type="linear", position=(p + [0.05, 0, 0]).tolist(), speed_scale=0.001)
    assert time.perf_counter() - t < 0.5
    assert err.value.code == "too_large" and err.value.field == "speed_scale", err.value
    far = Q_MID.copy()
    far[2] += 1.0
    with pytest.raises(TooLargeError):
        sim.submit(type="joint", joints=list(far), speed_scale=0.001)
    with pytest.raises(TooLargeError):
        sim.submit(type="duck", under_height=0.3, travel=0.1, speed_scale=0.001)
    assert sim.ex.motion is None and not sim.setpoints


def test_the_sample_cap_is_the_configured_one():
    config = dataclasses.replace(CONFIG, planning_sample_cap=100)  # 0.2 s of motion
    sim = Sim(Q_MID, config)
    with pytest.raises(TooLargeError):
        sim.submit(type="joint", joints=list(Q_MID + [0, 0, 1.0, 0, 0, 0]))
    assert sim.submit(type="joint", joints=list(Q_MID + [0, 0, 0.001, 0, 0, 0])).goal_id


# ---------------------------------------------------------------------------- 15. speed_scale floor
@pytest.mark.parametrize("scale", [1e-5, 1e-8, 1e-12, 0.0009])
def test_a_speed_scale_below_the_floor_is_a_bad_request_naming_it(scale):
    with pytest.raises(MessageError) as err:
        MotionGoal.from_dict({"type": "joint", "joints": list(Q_MID), "speed_scale": scale})
    assert err.value.code == "bad_request" and err.value.field == "speed_scale"


def test_the_speed_scale_floor_plans_a_short_goal():
    sim = Sim(Q_MID)
    near = Q_MID + [0, 0, 1e-4, 0, 0, 0]
    assert sim.submit(type="joint", joints=list(near), speed_scale=1e-3).goal_id


# ---------------------------------------------------------------------------- 6. odometry from the
# future
def test_odometry_from_the_future_is_dropped_and_the_hold_stops_when_odometry_ends():
    """Regression (issue 19.6): one odom stamped 60 s ahead, then silence, drove the hold blind
    (145 mm of carriage travel in 3 s): the sample is dropped and counted, the hold aborts
    with odometry_lost once the last good odometry is older than odom_timeout_s."""
    sim = Sim(Q_MID)
    feed = odometry(until_tick=50)
    for i in range(50):
        feed(sim, i)
        sim.step()
    reply = sim.submit(type="hold_pose")
    assert reply.goal_id
    future = BaseOdom(stamp_ns=sim.now + 60_000_000_000, x=0.0, vx=0.2)
    assert sim.ex.on_odom(future, sim.now) is False
    assert sim.ex.drops.snapshot().get("arm/base/odom") == 1
    q_at = sim.q.copy()
    sim.run(int(3.0 / DT))
    final = sim.final(reply.goal_id)
    assert final.state == "aborted" and final.reason == "odometry_lost"
    last_good_ns = sim.now - sim.ticks * DT_NS + 49 * DT_NS  # tick 49 fed the last one
    assert (
        final.stamp_ns <= last_good_ns + (CONFIG.odom_timeout_s + CONFIG.lead_s) * 1e9 + 2 * DT_NS
    )
    # what the base did while odometry was fresh (0.2 m/s for odom_timeout_s + lead), then a stop
    travel = np.abs(np.array(sim.setpoints[-1].position[:2]) - q_at[:2]).max()
    assert travel < 0.2 * (CONFIG.odom_timeout_s + CONFIG.lead_s) + 0.02, (
        f"the hold drove {travel * 1000:.0f} mm"
    )


def test_an_odom_stamped_after_the_setpoint_it_extrapolates_to_is_stale():
    ex = Executor(KIN, CONFIG)
    now = 1_700_000_000_000_000_000
    # slipped in: stamped a second after it arrived
    ex.inputs.odom, ex.inputs.odom_ns = BaseOdom(stamp_ns=now + 10**9, x=0.0, vx=0.1), now
    assert ex.inputs.odom_at(now) is None


def test_odometry_too_old_on_arrival_is_dropped():
    ex = Executor(KIN, CONFIG)
    now = 1_700_000_000_000_000_000
    assert ex.on_odom(BaseOdom(stamp_ns=now - 10**10, x=0.0, vx=0.0), now) is False
    assert ex.on_odom(BaseOdom(stamp_ns=now, x=0.0, vx=0.0), now) is True
    assert ex.drops.snapshot() == {"arm/base/odom": 1}


# ---------------------------------------------------------------------------- 12. jogs
def test_a_jog_stamped_in_the_future_is_dropped_and_counted():
    """Regression (issue 19.12): a jog stamped ahead of the receiver's clock was taken."""
    sim = jog_sim(Q_MID)
    for ahead_s in (1.0, 3600.0):
        jog = TeleopJog(
            stamp_ns=sim.now + int(ahead_s * 1e9), frame="joint", velocity=[0, 0, 0, 0, 0, 0.5]
        )
        assert sim.ex.on_jog(jog, sim.now) is False
    assert sim.step() is None and sim.ex.motion is None
    assert sim.ex.drops.snapshot() == {"arm/teleop/jog": 2}


def test_a_jog_within_the_clock_window_is_taken():
    sim = jog_sim(Q_MID)
    ahead = int(CONFIG.clock_lead_s * 0.5e9)
    assert sim.ex.on_jog(
        TeleopJog(stamp_ns=sim.now + ahead, frame="joint", velocity=[0, 0, 0.5, 0, 0, 0]), sim.now
    )


@pytest.mark.parametrize(
    "frame, velocity",
    [
        ("joint", [0, 0, 0, 0, 0, 1e308]),
        ("joint", [0, 0, 3.5, 0, 0, 0]),
        ("joint", [-1.6, 0, 0, 0, 0, 0]),
        ("tool", [1e308, 0, 0, 0, 0, 0]),
        ("tool", [0, 0, 0, 0, 0, 50.0]),
    ],
)
def test_a_jog_beyond_the_limits_is_refused_not_scaled_to_full_speed(frame, velocity):
    """Regression (issue 19.12): velocities of 1e308 were scaled down to full speed."""
    sim = jog_sim(Q_MID)
    assert (
        sim.ex.on_jog(TeleopJog(stamp_ns=sim.now, frame=frame, velocity=velocity), sim.now) is False
    )
    assert sim.step() is None and sim.ex.motion is None
    assert sim.ex.drops.snapshot() == {"arm/teleop/jog": 1}


def test_the_deadman_runs_on_the_receivers_clock():
    """A jog stamped at the edge of the window lives deadman_timeout_s from its arrival, not
    from its stamp (a stamp slightly ahead does not stretch the deadman)."""
    sim = jog_sim(Q_MID)
    ahead = int(CONFIG.clock_lead_s * 0.9e9)
    assert sim.ex.on_jog(
        TeleopJog(stamp_ns=sim.now + ahead, frame="joint", velocity=[0, 0, 0.5, 0, 0, 0]), sim.now
    )
    arrived = sim.now
    sim.run(int(2.0 / DT))
    sent = np.array([sp.stamp_ns for sp in sim.setpoints]) - sim.ex.lead_ns
    v = np.array([sp.velocity[2] for sp in sim.setpoints])
    braking = sent[np.flatnonzero(v < 0.5 - VEL_TOL)]
    assert (
        len(braking)
        and braking[braking > arrived + DT_NS * 100][0]
        <= arrived + CONFIG.deadman_timeout_s * 1e9 + 2 * DT_NS
    )


# ---------------------------------------------------------------------------- 3. planned off the
# lock
HANDOVER_NS = 300_000_000


def prepared(sim, **goal):
    return sim.ex.prepare(MotionGoal(**goal), sim.now, HANDOVER_NS, sim.ex.cancels)


def commit(sim, ticket, planned):
    reply = sim.ex.commit(ticket, planned, sim.now)
    sim.statuses += sim.ex.drain_statuses()
    return reply


def test_a_goal_planned_while_the_arm_moves_takes_over_at_the_handover_continuously():
    """The stream goes on while a linear goal is planned (here: 100 ms of ticks between the
    prepare and the commit); the first goal runs until the handover, then the new one."""
    target_a = Q_MID + np.array([0.1, 0.1, 0.3, 0.2, -0.2, 0.5])
    sim = Sim(Q_MID)
    first = sim.submit(type="joint", joints=list(target_a))
    for _ in range(int(first.duration / DT / 3)):
        sim.step()
    point = fk(Q_MID)[0][0] + [0.0, 0.0, -0.05]
    ticket = prepared(sim, type="linear", position=list(point))
    handover = ticket.handover_ns
    assert handover == sim.setpoints[-1].stamp_ns + HANDOVER_NS
    planned = sim.ex.plan_ticket(ticket)
    n = len(sim.setpoints)
    for _ in range(50):
        sim.step()
    second = commit(sim, ticket, planned)
    assert second.accepted, second
    assert sim.final(first.goal_id).state == "cancelled"
    sim.run(20_000)
    assert_continuous(at_rest_before(Q_MID, sim.positions()), sim.velocities(), "handover")
    assert sim.final(second.goal_id).state == "succeeded"
    assert np.linalg.norm(fk(sim.positions()[-1])[0][0] - point) <= 1e-6
    # until the handover the setpoints are the first goal's (its S-curve toward target_a)
    before = [sp for sp in sim.setpoints[n:] if sp.stamp_ns <= handover]
    reference = Sim(Q_MID)
    reference.submit(type="joint", joints=list(target_a))
    ref = {
        sp.stamp_ns: sp.position
        for sp in (reference.step() for _ in range(int(first.duration / DT) + 5))
        if sp
    }
    assert before and all(np.allclose(sp.position, ref[sp.stamp_ns], atol=1e-12) for sp in before)


def test_a_plan_committed_after_its_handover_is_stale():
    sim = Sim(Q_MID)
    sim.submit(type="joint", joints=list(Q_MID + [0, 0, 0.8, 0, 0, 0]))
    for _ in range(50):
        sim.step()
    ticket = sim.ex.prepare(
        MotionGoal(type="linear", position=list(fk(Q_MID)[0][0] + [0, 0, -0.03])),
        sim.now,
        20_000_000,
        sim.ex.cancels,
    )
    planned = sim.ex.plan_ticket(ticket)
    for _ in range(20):  # 40 ms: past the 20 ms handover
        sim.step()
    assert sim.ex.commit(ticket, planned, sim.now) is None


def test_a_cancel_while_a_goal_is_planned_voids_it():
    sim = Sim(Q_MID)
    cancels = sim.ex.cancels  # when the goal arrived
    ticket = sim.ex.prepare(
        MotionGoal(type="linear", position=list(fk(Q_MID)[0][0] + [0, 0, -0.03])),
        sim.now,
        HANDOVER_NS,
        cancels,
    )
    planned = sim.ex.plan_ticket(ticket)
    sim.ex.cancel(MotionCancel(), sim.now)
    reply = sim.ex.commit(ticket, planned, sim.now)
    assert not reply.accepted and reply.reason == "cancelled"
    assert sim.step() is None


def test_a_goal_planned_from_rest_starts_a_lead_after_its_commit():
    sim = Sim(Q_MID)
    ticket = prepared(sim, type="linear", position=list(fk(Q_MID)[0][0] + [0, 0, -0.03]))
    planned = sim.ex.plan_ticket(ticket)
    for _ in range(30):
        sim.step()
    assert commit(sim, ticket, planned).accepted
    sp = sim.step()
    assert sp.stamp_ns == sim.now - DT_NS + sim.ex.lead_ns
    sim.run(20_000)
    assert_continuous(at_rest_before(Q_MID, sim.positions()), sim.velocities(), "from rest")


def test_a_goal_planned_while_jogging_is_brought_to_its_start_continuously():
    sim = jog_sim(Q_MID)
    send = jogging([0, 0, 0.5, 0, 0, 0], every=5)
    for i in range(100):
        send(sim, i)
        sim.step()
    ticket = prepared(sim, type="linear", position=list(fk(Q_MID)[0][0] + [0, 0, -0.03]))
    assert ticket.online
    planned = sim.ex.plan_ticket(ticket)
    for i in range(25):
        send(sim, i)
        sim.step()
    reply = commit(sim, ticket, planned)
    assert reply.accepted, reply
    sim.run(20_000)
    assert_continuous(at_rest_before(Q_MID, sim.positions()), sim.velocities(), "jog, then a goal")
    assert sim.final(reply.goal_id).state == "succeeded"


def test_a_cheap_goal_is_planned_at_its_commit():
    sim = Sim(Q_MID)
    ticket = prepared(sim, type="joint", joints=list(Q_MID + [0, 0, 0.1, 0, 0, 0]))
    assert ticket.start is None
    assert commit(sim, ticket, sim.ex.plan_ticket(ticket)).accepted
