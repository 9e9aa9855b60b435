"""Joint goals checked against the world off the stream's owner (issue 16), in simulated time:
once a world was received, a joint goal is planned as linear goals are (handover.py: prepare
on the owner, plan on the planner's thread, commit on the owner), because its check against
the world and the arm itself takes tens of milliseconds, more than the stream's lead. Here the
plan runs on a real thread with a check held until the test releases it, while the test ticks
the executor as the owner would: the old motion streams on, unchanged, and a colliding goal
streams no setpoint of its path."""

from __future__ import annotations

import threading

import numpy as np

from common.messages import MotionGoal
from hybrid_arm.collision.checker import ArmChecker
from services.trajectory.executor import Executor
from tests.test_trajectory_core import (
    CONFIG,
    KIN,
    MODEL,
    Q_MID,
    Sim,
    assert_continuous,
    at_rest_before,
    jog_sim,
    jogging,
)
from tests.test_trajectory_world import CRATE_AT, Q_SLID, assert_collision, crate, receive_world

HANDOVER_NS = 300_000_000
WAIT_S = 30.0  # generous: the machine is shared; a hang fails the test, it does not pass it
#: joint4 turns the tool about its own axis: the tool's capsule stays where it is.
Q_TURNED = Q_MID + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.5])
#: Q_SLID with joint4 where Q_TURNED has it: from Q_TURNED through the crate, as from Q_MID.
Q_SLID_TURNED = Q_SLID + (Q_TURNED - Q_MID)
AWAY = (CRATE_AT[0], CRATE_AT[1] + 1.0, CRATE_AT[2])


class HeldChecker(ArmChecker):
    """`check_path` tells `entered`, then waits for `release`: a check as slow as the test
    wants, on whichever thread runs it."""

    def __init__(self, model):
        super().__init__(model)
        self.entered, self.release = threading.Event(), threading.Event()
        self.release.set()

    def check_path(self, *args, **kwargs):
        self.entered.set()
        if not self.release.wait(WAIT_S):
            raise TimeoutError("the test never released the check")
        return super().check_path(*args, **kwargs)


def held_sim(q0, sim=None) -> tuple[Sim, HeldChecker]:
    sim = Sim(q0) if sim is None else sim
    checker = HeldChecker(MODEL)
    sim.ex = Executor(KIN, CONFIG, checker=checker)
    sim.feed()
    return sim, checker


def prepared(sim: Sim, goal: MotionGoal):
    return sim.ex.prepare(goal, sim.now, HANDOVER_NS, sim.ex.cancels)


def plan_held(sim: Sim, checker: HeldChecker, ticket):
    """The plan on a thread of its own, its world check held: (thread, result dict)."""
    checker.release.clear()
    checker.entered.clear()
    out: dict = {}

    def run() -> None:
        try:
            out["planned"] = sim.ex.plan_ticket(ticket)
        except BaseException as exc:  # handed to the test
            out["error"] = exc

    thread = threading.Thread(target=run, name="test-planner", daemon=True)
    thread.start()
    assert checker.entered.wait(WAIT_S), "the plan never reached its world check"
    return thread, out


def release(checker: HeldChecker, thread: threading.Thread, out: dict):
    checker.release.set()
    thread.join(WAIT_S)
    assert not thread.is_alive() and "error" not in out, out
    return out["planned"]


def commit(sim: Sim, ticket, planned):
    reply = sim.ex.commit(ticket, planned, sim.now)
    sim.statuses += sim.ex.drain_statuses()
    return reply


def reference_positions(q0, target, ticks: int, *obstacles) -> dict[int, list[float]]:
    """The setpoints (by stamp) of a joint goal to target from q0, alone."""
    ref = Sim(q0)
    receive_world(ref, *obstacles)
    assert ref.submit(type="joint", joints=list(target)).accepted
    return {sp.stamp_ns: sp.position for sp in (ref.step() for _ in range(ticks)) if sp}


def test_joint_goals_are_planned_off_the_owner_once_a_world_came():
    sim = Sim(Q_MID)
    joint = MotionGoal(type="joint", joints=Q_SLID.tolist())
    assert not sim.ex.off_owner(joint)  # no world: cheap, on the owner, as before
    assert prepared(sim, joint).start is None
    assert sim.ex.off_owner(MotionGoal(type="linear", position=[0.5, 0.0, 0.3]))
    receive_world(sim)  # an empty world: the arm's own pairs are checked
    assert sim.ex.off_owner(joint)
    assert prepared(sim, joint).start is not None
    assert not sim.ex.off_owner(MotionGoal(type="stop"))


def test_a_colliding_joint_goal_preempting_a_motion_streams_none_of_its_path():
    """The owner ticks on (every tick a setpoint of the motion running) while the new goal's
    check is held on another thread; the goal is then refused `collision` and the first motion
    runs to its end exactly as it would have alone."""
    sim, checker = held_sim(Q_MID)
    receive_world(sim, crate())
    first = sim.submit(type="joint", joints=Q_TURNED.tolist())
    assert first.accepted, first
    for _ in range(40):
        sim.step()
    ticket = prepared(sim, MotionGoal(type="joint", joints=Q_SLID_TURNED.tolist()))
    assert ticket.handover_ns is not None and np.any(ticket.start.velocity)
    thread, out = plan_held(sim, checker, ticket)
    for _ in range(100):  # 0.2 s with the check held: the stream never waits for it
        assert sim.step() is not None
    assert thread.is_alive() and not checker.release.is_set()
    reply = commit(sim, ticket, release(checker, thread, out))
    assert_collision(reply)
    assert reply.message.startswith("joint goal: ")
    sim.run(5000)
    assert sim.final(first.goal_id).state == "succeeded"
    ref = reference_positions(Q_MID, Q_TURNED, 5000, crate())
    assert all(np.allclose(sp.position, ref[sp.stamp_ns], atol=1e-12) for sp in sim.setpoints)


def test_a_colliding_joint_goal_from_rest_streams_nothing_and_is_refused_as_submit_refuses_it():
    sim, checker = held_sim(Q_MID)
    receive_world(sim, crate())
    ticket = prepared(sim, MotionGoal(type="joint", joints=Q_SLID.tolist()))
    thread, out = plan_held(sim, checker, ticket)
    for _ in range(50):
        assert sim.step() is None  # idle while it is checked: not even its start
    reply = commit(sim, ticket, release(checker, thread, out))
    reference = Sim(Q_MID)
    receive_world(reference, crate())
    expected = reference.submit(type="joint", joints=Q_SLID.tolist())
    assert_collision(reply)
    assert (reply.reason, reply.message) == (expected.reason, expected.message)
    for _ in range(200):
        assert sim.step() is None
    np.testing.assert_array_equal(sim.q, Q_MID)


def test_a_clear_joint_goal_preempting_a_motion_takes_over_at_the_handover_continuously():
    sim, checker = held_sim(Q_MID)
    receive_world(sim, crate(center=AWAY))
    first = sim.submit(type="joint", joints=Q_TURNED.tolist())
    for _ in range(40):
        sim.step()
    ticket = prepared(sim, MotionGoal(type="joint", joints=Q_SLID.tolist()))
    thread, out = plan_held(sim, checker, ticket)
    for _ in range(50):
        sim.step()
    second = commit(sim, ticket, release(checker, thread, out))
    assert second.accepted, second
    assert sim.final(first.goal_id).state == "cancelled"
    sim.run(10_000)
    assert sim.final(second.goal_id).state == "succeeded"
    assert_continuous(at_rest_before(Q_MID, sim.positions()), sim.velocities(), "handover")
    np.testing.assert_allclose(sim.positions()[-1], Q_SLID, atol=1e-9)
    ref = reference_positions(Q_MID, Q_TURNED, 5000, crate(center=AWAY))
    before = [sp for sp in sim.setpoints if sp.stamp_ns <= ticket.handover_ns]
    assert before and all(np.allclose(sp.position, ref[sp.stamp_ns], atol=1e-12) for sp in before)


def test_a_joint_goal_planned_while_jogging_is_brought_to_its_start_continuously():
    sim, _ = held_sim(Q_MID, jog_sim(Q_MID))
    receive_world(sim, crate(center=AWAY))
    send = jogging([0, 0, 0.5, 0, 0, 0], every=5)
    for i in range(100):
        send(sim, i)
        sim.step()
    ticket = prepared(sim, MotionGoal(type="joint", joints=Q_SLID.tolist()))
    assert ticket.online
    planned = sim.ex.plan_ticket(ticket)
    for i in range(25):
        send(sim, i)
        sim.step()
    reply = commit(sim, ticket, planned)
    assert reply.accepted, reply
    sim.run(20_000)
    assert_continuous(at_rest_before(Q_MID, sim.positions()), sim.velocities(), "jog, then joint")
    assert sim.final(reply.goal_id).state == "succeeded"
    np.testing.assert_allclose(sim.positions()[-1], Q_SLID, atol=1e-9)


def test_a_joint_goal_planned_against_a_world_replaced_before_its_commit_is_stale():
    sim = Sim(Q_MID)
    receive_world(sim, crate(center=AWAY), version=1)
    ticket = prepared(sim, MotionGoal(type="joint", joints=Q_SLID.tolist()))
    planned = sim.ex.plan_ticket(ticket)
    receive_world(sim, crate(), version=2)  # the crate now in its way
    assert commit(sim, ticket, planned) is None  # planned again (service.py), against this one
    again = prepared(sim, MotionGoal(type="joint", joints=Q_SLID.tolist()))
    assert_collision(commit(sim, again, sim.ex.plan_ticket(again)))
    assert sim.step() is None
