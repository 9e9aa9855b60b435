"""Issue 18.1: a joint goal from rest streams its first setpoint before the sampled check along
its path (Executor.start_goal, then finish_goal); in simulated time, against `submit`, which
checks everything first. The late check refuses what submit refuses, with the same reply, and
a goal it refuses never streams a setpoint other than its start, where the arm already is."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from common.messages import MotionGoal
from services.trajectory.executor import Provisional
from tests.test_trajectory_core import DT_NS, KIN, MODEL, Q_MID, Sim

MIN_SPACING, MAX_SPACING = MODEL.min_carriage_spacing_m, MODEL.max_carriage_spacing_m


def started(sim: Sim, **goal):
    """What the service does with a goal on its owner: start, the first tick, finish."""
    result = sim.ex.start_goal(MotionGoal(**goal), sim.now)
    first = None
    if isinstance(result, Provisional):
        first = sim.step()
        reply = sim.ex.finish_goal(result)
    else:
        reply = result
        if reply.accepted:
            first = sim.step()
    sim.statuses += sim.ex.drain_statuses()
    return result, reply, first


def submitted(q0, **goal):
    sim = Sim(q0)
    return sim, sim.submit(**goal)


def same_reply(a, b) -> bool:
    return (a.accepted, a.duration, a.reason, a.message) == (
        b.accepted,
        b.duration,
        b.reason,
        b.message,
    )


def test_a_goal_whose_path_fails_the_late_check_streams_only_its_start_and_is_refused_as_before():
    """The target's carriages 30 mm closer than the minimum: ruckig's extrema (joint limits)
    pass, the sampled carriage check fails mid-path, after the first setpoint went out."""
    q0 = Q_MID.copy()
    target = q0.copy()
    target[1] = target[0] + MIN_SPACING - 0.03
    goal = dict(type="joint", joints=list(target))
    _, before = submitted(q0, **goal)
    assert not before.accepted and before.reason == "carriage_constraints"
    sim = Sim(q0)
    result, reply, first = started(sim, **goal)
    assert isinstance(result, Provisional), "the goal was checked whole before its first setpoint"
    assert same_reply(reply, before)
    np.testing.assert_array_equal(first.position, q0)  # the start, where the arm is
    assert not any(first.velocity)
    for _ in range(500):  # 1 s more: nothing else streams
        assert sim.step() is None
    assert len(sim.setpoints) == 1 and sim.statuses == [] and sim.ex.motion is None


def test_a_refusal_after_a_finished_goal_leaves_its_tail_as_it_was():
    sim = Sim(Q_MID)
    done = sim.submit(type="joint", joints=list(Q_MID + [0, 0, 0.05, 0, 0, 0]))
    while sim.ex.goal.state == "active":
        sim.step()
    tail = sim.ex.motion
    assert tail is not None and sim.final(done.goal_id).state == "succeeded"
    bad = np.array(sim.q)
    bad[1] = bad[0] + MIN_SPACING - 0.03
    result, reply, first = started(sim, type="joint", joints=list(bad))
    assert isinstance(result, Provisional) and reply.reason == "carriage_constraints"
    # the new motion's first setpoint, a period after the tail's last (the start): checked
    np.testing.assert_allclose(first.position, sim.setpoints[-2].position, atol=1e-6)
    assert MIN_SPACING <= first.position[1] - first.position[0]
    assert sim.ex.motion is tail
    sim.run(1000)
    spacing = np.diff(sim.positions()[:, :2], axis=1)[:, 0]
    assert spacing.min() >= MIN_SPACING - 1e-9 and sim.ex.motion is None


def test_a_goal_refused_by_a_cheap_check_streams_nothing():
    """A joint limit at the target (ruckig's exact extrema) is checked before the first setpoint."""
    target = KIN.upper.copy() + 0.1
    _, before = submitted(Q_MID, type="joint", joints=list(target))
    sim = Sim(Q_MID)
    result, reply, first = started(sim, type="joint", joints=list(target))
    assert not isinstance(result, Provisional) and same_reply(reply, before) and first is None
    assert reply.reason == "joint_limits" and sim.setpoints == []


joint_offsets = st.lists(st.floats(-0.4, 0.4), min_size=6, max_size=6).map(np.array)


@settings(max_examples=30, deadline=None)
@given(offsets=joint_offsets, speed_scale=st.floats(0.05, 1.0))
def test_started_goals_are_answered_and_streamed_as_submitted_ones(offsets, speed_scale):
    """From rest: the same reply (reason and message when refused) and the same setpoints."""
    target = Q_MID + offsets
    goal = dict(type="joint", joints=list(target), speed_scale=speed_scale)
    ref, before = submitted(Q_MID, **goal)
    sim = Sim(Q_MID)
    _, reply, first = started(sim, **goal)
    assert same_reply(reply, before)
    if not before.accepted:
        assert first is None or (np.array_equal(first.position, Q_MID) and len(sim.setpoints) == 1)
        return
    ref.step()
    ref.run(3000)
    sim.run(3000)
    assert [sp.stamp_ns for sp in sim.setpoints] == [sp.stamp_ns for sp in ref.setpoints]
    np.testing.assert_array_equal(sim.positions(), ref.positions())
    assert [(s.state, s.reason) for s in sim.statuses] == [
        (s.state, s.reason) for s in ref.statuses
    ]


def test_a_goal_while_another_is_active_is_checked_whole_first():
    sim = Sim(Q_MID)
    sim.submit(type="joint", joints=list(Q_MID + [0, 0, 0.5, 0, 0, 0]))
    for _ in range(20):
        sim.step()
    result = sim.ex.start_goal(MotionGoal(type="joint", joints=list(Q_MID)), sim.now + DT_NS)
    assert not isinstance(result, Provisional) and result.accepted
