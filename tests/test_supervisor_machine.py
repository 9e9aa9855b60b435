"""The supervisor's mode machine, without a network: every mode x every request against the
table, the events (faults, lost services, goals, drives), and random sequences."""

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.messages import MODES, REQUESTS
from services.supervisor.machine import (
    CANCEL_GOAL,
    ENABLE,
    QUICK_STOP,
    TRANSITIONS,
    InvalidTransition,
    ModeMachine,
)

#: What the table must say, written out independently of it: (mode, request) -> mode after.
EXPECTED = {
    ("OFF", "enable"): "READY",
    ("OFF", "disable"): "OFF",
    ("OFF", "estop"): "ESTOP",
    ("HOMING", "disable"): "OFF",
    ("HOMING", "estop"): "ESTOP",
    ("READY", "disable"): "OFF",
    ("READY", "home"): "READY",
    ("READY", "teleop"): "TELEOP",
    ("READY", "ready"): "READY",
    ("READY", "estop"): "ESTOP",
    ("MOVING", "ready"): "READY",
    ("MOVING", "disable"): "OFF",
    ("MOVING", "estop"): "ESTOP",
    ("TELEOP", "ready"): "READY",
    ("TELEOP", "disable"): "OFF",
    ("TELEOP", "estop"): "ESTOP",
    ("HOLD_POSE", "ready"): "READY",
    ("HOLD_POSE", "disable"): "OFF",
    ("HOLD_POSE", "estop"): "ESTOP",
    ("FAULT", "reset"): "OFF",
    ("FAULT", "disable"): "FAULT",
    ("FAULT", "estop"): "ESTOP",
    ("ESTOP", "release"): "FAULT",
    ("ESTOP", "estop"): "ESTOP",
}


def machine_in(mode: str) -> ModeMachine:
    m = ModeMachine(mode=mode, reason="test")
    if mode in ("MOVING", "HOLD_POSE"):
        m.goal_id = "g1"
    return m


@pytest.mark.parametrize("mode,request_", list(itertools.product(MODES, REQUESTS)))
def test_every_mode_and_request_against_the_table(mode, request_):
    m = machine_in(mode)
    if (mode, request_) not in EXPECTED:
        with pytest.raises(InvalidTransition) as err:
            m.request(request_, 1)
        allowed = sorted(r for (md, r) in EXPECTED if md == mode)
        assert sorted(err.value.allowed) == allowed
        assert all(r in str(err.value) for r in allowed) and mode in str(err.value)
        assert m.mode == mode and m.busy is None  # nothing changed
        return
    pending = m.request(request_, 1)
    if request_ == "home":
        assert m.mode == "HOMING"  # shown while the axes home
    m.finish(pending, "", 2)
    assert m.mode == EXPECTED[mode, request_]
    if EXPECTED[mode, request_] == "ESTOP":
        assert pending.actions[:1] == (QUICK_STOP,) or mode == "ESTOP"  # stop first
    if mode in ("MOVING", "HOLD_POSE") and request_ in ("ready", "disable", "estop"):
        assert CANCEL_GOAL in pending.actions


def test_the_table_covers_exactly_the_expected_pairs():
    assert {(md, r) for md, t in TRANSITIONS.items() for r in t} == set(EXPECTED)


def test_enable_and_reset_need_every_required_service():
    m = ModeMachine(missing={"trajectory"})
    with pytest.raises(InvalidTransition, match="missing: trajectory"):
        m.request("enable", 1)
    m.on_service("trajectory", True, 2)
    assert m.request("enable", 3).actions == (ENABLE,)


@pytest.mark.parametrize("mode", MODES)
def test_a_lost_service_latches_fault_and_stops_the_drives(mode):
    m = machine_in(mode)
    change = m.on_service("kinematics", False, 5)
    if mode in ("FAULT", "ESTOP"):
        assert change is None and m.mode == mode  # latched: the first cause stays
        return
    assert m.mode == "FAULT" and "service_lost: kinematics" in m.reason and m.since_ns == 5
    assert change.actions == (QUICK_STOP, CANCEL_GOAL)
    with pytest.raises(InvalidTransition, match="missing: kinematics"):
        m.request("reset", 6)  # refused while the cause persists
    m.on_service("kinematics", True, 7)
    pending = m.request("reset", 8)
    m.finish(pending, "", 9)
    assert m.mode == "OFF"


def test_a_failed_reset_stays_in_fault_and_says_why():
    m = machine_in("FAULT")
    pending = m.request("reset", 1)
    m.finish(pending, "fault_reset: heartbeat still lost", 2)
    assert m.mode == "FAULT" and "reset failed" in m.reason


def test_estop_latches_until_release_then_reset():
    m = machine_in("MOVING")
    m.finish(m.request("estop", 1), "", 2)
    assert m.mode == "ESTOP"
    for request in ("reset", "enable", "ready", "disable"):
        with pytest.raises(InvalidTransition, match="release"):
            m.request(request, 3)
    assert m.on_fault("motor_bridge", "tpdo_timeout", "x", "error", 4) is None and m.mode == "ESTOP"
    m.finish(m.request("release", 5), "", 6)
    assert m.mode == "FAULT"
    m.finish(m.request("reset", 7), "", 8)
    assert m.mode == "OFF"


def test_goals_show_as_moving_or_hold_pose_and_end_in_ready():
    m = machine_in("READY")
    assert m.on_goal("a", "linear", "active", 1).mode == "MOVING"
    assert m.on_goal("a", "linear", "active", 2) is None  # repeated status: no change
    assert m.on_goal("b", "hold_pose", "active", 3).mode == "HOLD_POSE"  # preempted
    assert m.on_goal("a", "linear", "cancelled", 4) is None and m.mode == "HOLD_POSE"
    assert m.on_goal("b", "hold_pose", "aborted", 5).mode == "READY"
    m.finish(m.request("teleop", 6), "", 7)
    assert m.on_goal("c", "joint", "active", 8) is None and m.mode == "TELEOP"


def test_ready_during_a_goal_cancels_it_and_its_last_statuses_do_not_bring_moving_back():
    m = machine_in("READY")
    m.on_goal("a", "joint", "active", 1)
    pending = m.request("ready", 2)
    assert CANCEL_GOAL in pending.actions
    m.finish(pending, "", 3)
    assert m.on_goal("a", "joint", "active", 4) is None and m.mode == "READY"


def test_drives_dropping_out_while_enabled_is_a_fault_but_not_while_a_request_runs():
    m = machine_in("READY")
    pending = m.request("disable", 1)
    assert m.on_drives(False, "SWITCH ON DISABLED", 2) is None  # the disable itself
    m.finish(pending, "", 3)
    assert m.mode == "OFF"
    m = machine_in("MOVING")
    change = m.on_drives(False, "FAULT", 4)
    assert change.mode == "FAULT" and QUICK_STOP in change.actions and "drives_disabled" in m.reason


def test_a_fault_during_a_request_wins_over_its_completion():
    m = machine_in("OFF")
    pending = m.request("enable", 1)
    m.on_fault("motor_bridge", "heartbeat_lost", "joint2", "error", 2)
    assert m.finish(pending, "", 3).actions == (QUICK_STOP,) and m.mode == "FAULT"
    m = machine_in("READY")
    homing = m.request("home", 4)
    stop = m.request("estop", 5)  # estop interrupts homing
    m.finish(stop, "", 6)
    assert m.finish(homing, "home: homing interrupted", 7) is None and m.mode == "ESTOP"
    m = machine_in("READY")
    homing = m.request("home", 8)
    with pytest.raises(InvalidTransition, match="not allowed in HOMING"):
        m.request("ready", 9)
    disable = m.request("disable", 10)
    m.finish(disable, "", 11)
    assert m.finish(homing, "home: interrupted", 12) is None and m.mode == "OFF"
    enabling = m.request("enable", 13)
    with pytest.raises(InvalidTransition, match="still carrying out 'enable'"):
        m.request("disable", 14)
    m.finish(enabling, "", 15)
    assert m.mode == "READY"


def test_warnings_do_not_fault_and_a_failed_enable_does():
    m = machine_in("READY")
    assert m.on_fault("motor_bridge", "emcy", "x", "warning", 1) is None and m.mode == "READY"
    m = machine_in("OFF")
    m.finish(m.request("enable", 2), "enable: not completed", 3)
    assert m.mode == "FAULT" and "enable failed" in m.reason


events = st.one_of(
    st.tuples(st.just("request"), st.sampled_from(REQUESTS)),
    st.tuples(st.just("finish"), st.integers(0, 3), st.sampled_from(["", "failed"])),
    st.tuples(st.just("service"), st.sampled_from(["motor_bridge", "trajectory"]), st.booleans()),
    st.tuples(st.just("fault"), st.sampled_from(["error", "warning"])),
    st.tuples(
        st.just("goal"),
        st.sampled_from(["a", "b"]),
        st.sampled_from(["joint", "hold_pose"]),
        st.sampled_from(["active", "succeeded", "aborted"]),
    ),
    st.tuples(st.just("drives"), st.booleans()),
)


@settings(max_examples=500, deadline=None)
@given(st.lists(events, max_size=50))
def test_random_sequences_keep_the_latches(sequence):
    """Requests finish later, in any order, some with errors, interleaved with events: FAULT is
    left only by a reset and ESTOP only by a release; every new FAULT from an event
    quick-stops first; an estop is ESTOP at once; the mode is always one of the contract's."""
    m, t, running = ModeMachine(), 0, []
    for event in sequence:
        t += 1
        before = m.mode
        change, left_by = None, None
        if event[0] == "request":
            try:
                pending = m.request(event[1], t)
            except InvalidTransition:
                assert m.mode == before
                continue
            running.append(pending)
            left_by = event[1]
            if event[1] == "estop":
                assert m.mode == "ESTOP"
        elif event[0] == "finish":
            if not running:
                continue
            pending = running.pop(event[1] % len(running))
            change = m.finish(pending, event[2], t)
            left_by = pending.request if m.busy is None or m.busy is pending else None
        elif event[0] == "service":
            change = m.on_service(event[1], event[2], t)
        elif event[0] == "fault":
            change = m.on_fault("motor_bridge", "x", "y", event[1], t)
        elif event[0] == "goal":
            change = m.on_goal(event[1], event[2], event[3], t)
        else:
            change = m.on_drives(event[1], "", t)
        assert m.mode in MODES
        if before == "ESTOP" and m.mode != "ESTOP":
            assert left_by == "release" and m.mode == "FAULT"
        if before == "FAULT" and m.mode not in ("FAULT", "ESTOP"):
            assert left_by == "reset" and m.mode == "OFF"
        if change is not None and change.mode == "FAULT" and before not in ("FAULT", "ESTOP"):
            assert change.actions[0] == QUICK_STOP
    for pending in running:
        m.finish(pending, "", t + 1)
    assert m.mode in MODES and m.busy is None


def test_estop_is_estop_at_once_and_a_fault_while_it_stops_does_not_replace_it():
    m = machine_in("MOVING")
    stop = m.request("estop", 1)
    assert m.mode == "ESTOP"  # before the quick stop's reply
    assert m.on_service("motor_bridge", False, 2) is None and m.mode == "ESTOP"
    m.finish(stop, "quick_stop: nothing answered", 3)
    assert m.mode == "ESTOP" and "quick_stop" in m.reason
    with pytest.raises(InvalidTransition):
        m.request("reset", 4)  # release first, even after a fault


def test_an_enable_overtaken_by_a_fault_is_followed_by_another_quick_stop():
    m = machine_in("OFF")
    enabling = m.request("enable", 1)
    m.on_fault("motor_bridge", "emcy", "joint2", "error", 2)
    change = m.finish(enabling, "", 3)  # the enable reached the bridge after the stop
    assert m.mode == "FAULT" and change.actions == (QUICK_STOP,)
    m = machine_in("OFF")
    enabling = m.request("enable", 4)
    m.on_fault("motor_bridge", "emcy", "joint2", "error", 5)
    assert m.finish(enabling, "enable: refused", 6) is None  # it failed: nothing to stop


def test_a_failed_disable_in_fault_keeps_the_first_cause():
    m = machine_in("READY")
    m.on_service("trajectory", False, 1)
    reason = m.reason
    m.finish(m.request("disable", 2), "disable: nothing answered", 3)
    assert m.mode == "FAULT" and m.reason == reason


#: Written out independently of machine.START_FAULT_STATES: the drive states that, found by a
#: supervisor at start-up, mean it starts in FAULT (CiA 402 state names).
STARTS_IN_FAULT = {"QUICK STOP ACTIVE", "FAULT", "FAULT REACTION ACTIVE", "OPERATION ENABLED"}
CIA402_STATES = (
    "NOT READY TO SWITCH ON",
    "SWITCH ON DISABLED",
    "READY TO SWITCH ON",
    "SWITCHED ON",
    "OPERATION ENABLED",
    "QUICK STOP ACTIVE",
    "FAULT REACTION ACTIVE",
    "FAULT",
)


@pytest.mark.parametrize("state", CIA402_STATES)
@pytest.mark.parametrize("bridge_fault", [None, "supervisor_lost"])
def test_the_first_joint_state_decides_between_off_and_fault(state, bridge_fault):
    m = ModeMachine(since_ns=0)
    states = ("SWITCH ON DISABLED",) * 5 + (state,)
    change = m.on_start(states, bridge_fault, 5)
    if state in STARTS_IN_FAULT or bridge_fault:
        assert m.mode == "FAULT" and m.reason.startswith("start-up: ") and m.since_ns == 5
        assert (bridge_fault or state) in m.reason
        assert change.actions[0] == QUICK_STOP  # every new FAULT stops first
        with pytest.raises(InvalidTransition):
            m.request("enable", 6)  # a restart does not unlatch
        m.finish(m.request("reset", 7), "", 8)
        assert m.mode == "OFF"
    else:
        assert change is None and m.mode == "OFF" and m.reason == "start-up"


def test_the_start_check_never_overrides_a_mode_already_taken():
    for mode in MODES:
        m = machine_in(mode)
        m.on_start(("FAULT",) * 6, "x", 1)
        assert m.mode == (mode if mode != "OFF" else "FAULT")
    m = ModeMachine()
    enabling = m.request("enable", 1)
    assert (
        m.on_start(("OPERATION ENABLED",) * 6, None, 2) is None and m.mode == "OFF"
    )  # its own enable
    m.finish(enabling, "", 3)
    assert m.mode == "READY"


@pytest.mark.parametrize("mode", MODES)
def test_a_loss_of_its_own_session_faults_without_blaming_the_service(mode):
    m = machine_in(mode)
    change = m.on_own_loss("kinematics", "supervisor_stalled: did not run for 2 s", 5)
    assert "kinematics" in m.missing  # still refused until the token is back
    if mode in ("FAULT", "ESTOP"):
        assert change is None and m.mode == mode
        return
    assert m.mode == "FAULT" and "kinematics" not in m.reason and "supervisor_stalled" in m.reason
    assert change.actions == (QUICK_STOP, CANCEL_GOAL)


def test_a_service_lost_that_was_its_own_link_is_renamed_and_stops_nothing_more():
    m = machine_in("READY")
    lost = m.on_service("trajectory", False, 5)
    assert m.reason == "service_lost: trajectory" and lost.actions
    since = m.since_ns
    change = m.on_own_link_closed("link_lost: its own link closed", 6)
    assert change is not None and change.actions == ()  # the stop went with the first
    assert (
        m.mode == "FAULT" and m.reason == "link_lost: its own link closed" and m.since_ns == since
    )
    assert "trajectory" in m.missing  # until its token is back
    assert m.on_own_link_closed("link_lost: again", 7) is None  # renamed once


@pytest.mark.parametrize("mode", MODES)
def test_only_a_service_lost_fault_is_renamed_for_a_closed_link(mode):
    m = machine_in(mode)
    before = (m.mode, m.reason)
    assert m.on_own_link_closed("link_lost: x", 5) is None and (m.mode, m.reason) == before
    m = machine_in("READY")
    m.on_fault("trajectory", "tracking", "lost the path", "error", 5)
    assert m.on_own_link_closed("link_lost: x", 6) is None and "tracking" in m.reason


def test_a_huge_fault_message_is_quoted_short_in_the_reason():
    m = machine_in("READY")
    m.on_fault("x" * 10**6, "c", "m" * 10**6, "error", 1)
    assert m.mode == "FAULT" and len(m.reason) < 400
