"""The client library (hybrid_arm.client) against `armctl up --sim`: the whole contract through
`Arm`, typed errors, arguments checked before sending, version check, a stack that goes away."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
import zenoh

from common.messages import ServiceInfo
from common.session import session_config
from hybrid_arm.client import (
    ArgumentError,
    Arm,
    AsyncArm,
    ClientClosed,
    Disconnected,
    GoalLost,
    GoalRefused,
    IncompatibleStack,
    InvalidTransition,
    NotReady,
    Unavailable,
)
from tests.conftest import armctl_stack, endpoint, free_port

pytestmark = pytest.mark.timeout(240)
A = [0.30, 0.20, 0.40]
B = [0.58, 0.20, 0.40]


@pytest.fixture(scope="module")
def stack():
    with armctl_stack() as (ep, proc, lines):
        yield ep, proc, lines


@pytest.fixture()
def arm(stack):
    with Arm.connect(stack[0]) as arm:
        yield arm


def test_connect_checks_the_contract_and_lists_the_services(arm):
    infos = arm.info()
    assert {"motor_bridge", "kinematics", "trajectory", "supervisor"} <= {i.service for i in infos}
    assert len({i.arm_model for i in infos}) == 1 and all(i.contract == 1 for i in infos)


def test_an_incompatible_stack_is_refused_with_what_it_speaks():
    ep = endpoint(free_port())
    with zenoh.open(session_config(listen=[ep], mode="router")) as router:
        reply = ServiceInfo(
            service="kinematics", version="9.0", contract=99, arm_model="x"
        ).to_bytes()
        router.declare_queryable("future/arm/info", lambda q: q.reply(q.key_expr, reply))
        with pytest.raises(IncompatibleStack, match="kinematics 9.0 speaks 99"):
            Arm.connect(ep, root="future/arm", timeout_s=2.0)
        with pytest.raises(Unavailable, match="no service answered"):
            Arm.connect(ep, root="nothing/arm", timeout_s=0.5)


def test_ik_and_fk_invert_each_other_with_numpy_in_and_out(arm):
    result = arm.ik(A, pitch=0.0, max_solutions=5)
    assert (
        result.solutions.shape[1] == 6 and 1 <= len(result.solutions) <= 5 and result.reason == ""
    )
    poses = arm.fk(result.solutions)
    for pose in poses:
        np.testing.assert_allclose(pose.position, A, atol=1e-9)
    single = arm.fk(result.solutions[0])
    np.testing.assert_allclose(single.position, A, atol=1e-9)
    full = arm.ik(single.position, single.orientation)
    assert any(np.allclose(q, result.solutions[0], atol=1e-6) for q in full.solutions)


def test_ik_batch_takes_arrays_and_keeps_the_order(arm):
    positions = np.array([A, B, [5.0, 5.0, 5.0]])
    results = arm.ik_batch(positions, pitch=0.0, max_solutions=3)
    assert [len(r.solutions) > 0 for r in results] == [True, True, False]
    assert results[2].reason
    for result, p in zip(results[:2], positions[:2]):
        np.testing.assert_allclose(arm.fk(result.solutions[0]).position, p, atol=1e-9)


@pytest.mark.parametrize(
    "call, field",
    [
        (lambda a: a.fk([0.0] * 5), "joints"),
        (lambda a: a.ik(A, [0.0, 0.0, 0.5, 0.5]), "orientation"),
        (lambda a: a.ik([0.3, float("nan"), 0.4], pitch=0.0), "position"),
        (lambda a: a.ik(A), "orientation"),
        (lambda a: a.move_joint([0.3, 0.5, 0, 0, 0, 0], speed_scale=2.0), "speed_scale"),
        (lambda a: a.jog([0.0] * 6, frame="world"), "frame"),
        (lambda a: a.ik_batch([A, B], [[0, 0, 0, 1]]), "orientations"),
        (lambda a: a.reach(A), "orientation"),
        (lambda a: a.reach(A, pitch=0.0, approach=-0.01), "approach"),
        (lambda a: a.reach([0.3, float("nan"), 0.4], pitch=0.0), "position"),
        (lambda a: a.reach(A, [0, 0, 0, 1], roll=0.1), "roll"),
    ],
)
def test_bad_arguments_are_refused_before_sending_with_the_field(arm, call, field):
    with pytest.raises(ArgumentError) as err:
        call(arm)
    assert err.value.field == field


def test_refusals_are_typed(arm):
    assert arm.mode.mode == "OFF"
    with pytest.raises(InvalidTransition, match="allowed"):
        arm.ready()
    with pytest.raises((GoalRefused, NotReady)):
        arm.move_joint([0.3, 0.5, 0, 0, 0, 0])


def test_enable_home_move_and_stream(arm):
    assert arm.enable() == "READY"
    assert arm.home() == "READY"
    with arm.stream_joints(maxsize=5) as slow, arm.stream_joints() as fast:
        target = arm.ik(A, pitch=0.0, seed=arm.joints().position).solutions[0]
        goal = arm.move_joint(target, speed_scale=0.5)
        assert goal.succeeded and goal.done and goal.status.progress == 1.0
        # settled, as the service judges
        np.testing.assert_allclose(arm.joints().position, target, atol=5e-3)
        for _ in range(50):
            fast.get(timeout=5.0)
        assert slow.dropped >= 40 and slow.received >= 50  # bounded, counted
    line = arm.move_linear(B, speed_scale=0.5, asynchronous=True)
    statuses = list(line.statuses(timeout=10.0))
    assert statuses[-1].state == "succeeded" and line.succeeded
    np.testing.assert_allclose(arm.tool().position, B, atol=3e-3)


def _first(stream, predicate, timeout_s: float):
    """The first sample of `stream` for which `predicate` holds, or None after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sample = stream.get(timeout=timeout_s)
        if predicate(sample):
            return sample
    return None


def test_reorient_duck_stop_cancel_and_the_jogger(arm):
    """After the moves above: the rest of the motion calls, and teleop with the deadman refresh."""
    # the supervisor follows a goal's end a moment later
    arm.wait_mode(lambda m: m.mode == "READY", 5.0)
    start = arm.tool()
    tilted = arm.fk(arm.joints().position + np.array([0, 0, 0, 0, 0.15, 0])).orientation
    turn = arm.reorient(tilted, speed_scale=0.5)
    assert turn.succeeded
    # the end point stays
    np.testing.assert_allclose(arm.tool().position, start.position, atol=3e-3)
    family = arm.ik(A, pitch=0.0).solutions
    # rail to spare
    arm.move_joint(family[np.argsort(family[:, 0])[len(family) // 2]], speed_scale=0.5)
    duck = arm.duck(0.30, -0.02, speed_scale=0.5, asynchronous=True)
    seen = []
    duck.on_status(seen.append)
    assert duck.cancel().state == "cancelled" and duck.wait(10.0).state == "cancelled"
    assert seen and seen[-1].state == "cancelled"  # the callback saw the end
    assert arm.stop().done
    arm.wait_mode(lambda m: m.mode == "READY", 5.0)
    assert arm.teleop() == "TELEOP"
    before = arm.joints().position[5]
    with arm.stream_joints(maxsize=10) as states:
        with arm.jogging("joint") as jog:
            # joint4 at 0.3 rad/s, refreshed every 50 ms
            jog.velocity = np.array([0, 0, 0, 0, 0, 0.3])
            moved = _first(states, lambda q: q.position[5] - before > 0.1, 5.0)
        assert moved, "the jog did not last past the 0.25 s deadman"  # 0.1 rad takes 0.33 s
        assert _first(states, lambda q: abs(q.velocity[5]) < 0.01, 3.0), (
            "the jog did not stop on exit"
        )
    assert arm.ready() == "READY"


def test_the_async_arm_runs_the_same_calls(stack):
    async def pick():
        async with await AsyncArm.connect(stack[0]) as arm:
            assert (await arm.ik(A, pitch=0.0)).solutions.size
            goal = await arm.move_linear(A, speed_scale=0.5)
            return goal.status.state, (await arm.joints()).position

    state, _ = asyncio.run(pick())
    assert state == "succeeded"


def test_a_closed_client_says_so(stack):
    arm = Arm.connect(stack[0])
    arm.close()
    with pytest.raises(ClientClosed):
        arm.ik(A, pitch=0.0)


def test_a_goal_whose_service_dies_raises_goal_lost_at_once(arm, stack):
    """Last in the module: the supervisor faults when the trajectory service dies."""
    ep = stack[0]
    goal = arm.move_joint([0.30, 0.50, 1.0, -1.0, 0.5, 1.0], speed_scale=0.05, asynchronous=True)
    assert goal.duration > 5.0
    pid = int(
        subprocess.run(
            ["pgrep", "-f", f"services.trajectory --connect {ep}"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()[0]
    )
    os.kill(pid, signal.SIGKILL)
    with pytest.raises(GoalLost, match="trajectory service went away"):
        goal.wait(timeout=goal.duration)


def _until(predicate, timeout_s: float) -> bool:
    """Wait for a condition the client exposes (no event for it), checking every 20 ms."""
    tick = threading.Event()
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        tick.wait(0.02)
    return True


def test_a_router_that_goes_away_is_noticed_within_the_lease_and_the_client_reconnects():
    ep = endpoint(free_port())
    info = ServiceInfo(service="kinematics", version="t", contract=1, arm_model="x").to_bytes()
    router = zenoh.open(session_config(listen=[ep], mode="router"))
    service = zenoh.open(session_config(connect=[ep], mode="client"))
    service.declare_queryable("lost/arm/info", lambda q: q.reply(q.key_expr, info))
    arm = Arm.connect(ep, root="lost/arm", timeout_s=1.0)
    try:
        assert arm.connected
        router.close()
        t0 = time.monotonic()
        assert _until(lambda: not arm.connected, 3.0), "the router's loss was not noticed"
        noticed_s = time.monotonic() - t0
        with pytest.raises(Disconnected, match="no router"):
            arm.ik(A, pitch=0.0)
        assert noticed_s < 2.0, noticed_s  # lease 400 ms (common/session.py), with slack for load
        router = zenoh.open(session_config(listen=[ep], mode="router"))
        assert _until(lambda: arm.connected and arm.info(), 15.0), "the client did not reconnect"
        assert arm.info()[0].service == "kinematics"
    finally:
        arm.close()
        service.close()
        router.close()
