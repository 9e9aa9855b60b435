"""The bridge's per-cycle controller, without a bus: drives answer through the CiA 402 state
machine of `cia402` and follow their targets one cycle late (CSP) or integrate them (CSV)."""

import numpy as np
import pytest

from common.config import load_arm_model
from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.core.controller import BridgeController
from services.motor_bridge.core.setpoints import SetpointBuffer
from services.motor_bridge.core.types import BusEvent, Feedback
from services.motor_bridge.protocol import cia402, codecs

MODEL = load_arm_model()
CONFIG = load_bridge_config()
AXES = list(CONFIG.axes.values())
DT = CONFIG.cycle.period_s
START = np.array([0.30, 0.80, 0.1, -0.2, 1.0, 0.0])


class Drives:
    """Six drives reduced to their state machine and an ideal one-cycle-late actuator."""

    def __init__(self, positions):
        self.states = [cia402.SWITCH_ON_DISABLED] * 6
        self.position = np.array(positions, dtype=float)
        self.previous_cw = [0] * 6
        self.silent = [False] * 6

    def apply(self, controlwords, targets):
        for i, (axis, cw, target) in enumerate(zip(AXES, controlwords, targets)):
            state = cia402.next_state(self.states[i], cw, self.previous_cw[i])
            if state == cia402.QUICK_STOP_ACTIVE:
                state = cia402.SWITCH_ON_DISABLED  # stops at once in this model
            self.states[i], self.previous_cw[i] = state, cw
            if state == cia402.OPERATION_ENABLED:
                if axis.mode == "csp":
                    self.position[i] = codecs.counts_to_position(axis, target)
                else:
                    self.position[i] += codecs.counts_to_velocity(axis, target) * DT

    def feedback(self):
        return Feedback(
            statusword=[cia402.statusword_for(s) for s in self.states],
            position=[codecs.position_to_counts(a, p) for a, p in zip(AXES, self.position)],
            torque=[0] * 6,
            velocity=[None] * 6,
            received=[not s for s in self.silent],
        )


class Rig:
    def __init__(self, positions=START):
        self.drives = Drives(positions)
        counts = self.drives.feedback().position
        self.ctl = BridgeController(CONFIG, MODEL, counts)
        self.buffer = SetpointBuffer()
        self.now_ns = 1_000_000_000
        self.ages = [0.0] * 6
        self.events: list[BusEvent] = []
        self.faults = []

    def cycle(self, n=1):
        for _ in range(n):
            out = self.ctl.step(
                self.drives.feedback(), self.buffer.sample(self.now_ns), self.events, self.ages
            )
            self.events = []
            self.faults += out.faults
            self.drives.apply(out.controlwords, out.targets)
            self.now_ns += int(DT * 1e9)
        return out

    def stream(self, path, velocities=None, lead_cycles=2):
        """Publish one setpoint per cycle, `lead_cycles` ahead, as the trajectory service does."""
        path = np.asarray(path, dtype=float)
        if velocities is None:  # the path's own velocity, as a trajectory would send it
            velocities = np.gradient(path, DT, axis=0) if len(path) > 1 else np.zeros_like(path)
        for p, v in zip(path, velocities):
            self.seq = getattr(self, "seq", 0) + 1
            self.buffer.push(self.now_ns + lead_cycles * int(DT * 1e9), self.seq, p, v)
            self.cycle()

    def enable(self):
        self.ctl.request("enable")
        self.cycle(6)
        assert self.drives.states == [cia402.OPERATION_ENABLED] * 6


def test_enable_steps_through_the_states_and_never_jumps():
    rig = Rig()
    rig.ctl.request("enable")
    seen = []
    for _ in range(6):
        out = rig.cycle()
        seen.append(out.controlwords[0])
        np.testing.assert_allclose(
            rig.drives.position, START, atol=1e-5
        )  # one encoder count at most
    assert seen[:4] == [0x06, 0x07, 0x0F, 0x0F]  # transitions 2, 3, 4, then stay enabled
    assert rig.drives.states == [cia402.OPERATION_ENABLED] * 6


def test_setpoints_are_followed_and_disable_returns_to_switch_on_disabled():
    rig = Rig()
    rig.enable()
    target = START + [0.002, 0.002, 0.01, 0.0, 0.0, 0.0]
    rig.stream([START + (target - START) * min(k / 50, 1) for k in range(1, 101)])
    rig.cycle(500)
    np.testing.assert_allclose(rig.drives.position[2:], target[2:], atol=1e-4)
    assert abs(rig.drives.position[0] - target[0]) < 5e-4  # the carriages' PID settles
    rig.ctl.request("disable")
    rig.cycle(3)
    assert rig.drives.states == [cia402.SWITCH_ON_DISABLED] * 6
    assert not rig.faults


def test_a_command_past_a_limit_is_a_fault_not_a_clamp():
    rig = Rig()
    rig.enable()
    bad = START.copy()
    bad[2] = 3.1  # joint1 beyond 170 deg
    rig.stream(np.linspace(START, bad, 20))
    assert rig.faults and rig.faults[0].code in ("joint_limit", "step_bound")
    assert rig.drives.position[2] < 3.0
    assert cia402.OPERATION_ENABLED not in rig.drives.states
    with pytest.raises(RuntimeError, match="fault_reset"):
        rig.ctl.request("enable")


def test_carriages_too_close_is_a_fault():
    rig = Rig()
    rig.enable()
    close = START.copy()
    close[1] = close[0] + 0.099  # minimum spacing is 0.100 m
    rig.stream(np.linspace(START, close, 400))
    rig.cycle(5)
    assert [f.code for f in rig.faults][:1] == ["carriage_gap"], rig.faults


def test_stale_setpoints_mid_motion_hold_then_quick_stop():
    rig = Rig()
    rig.enable()
    v = 0.2  # joint1 at 0.2 rad/s when the stream dies
    path = np.array([START + [0, 0, v * k * DT, 0, 0, 0] for k in range(40)])
    rig.stream(path, np.tile([0, 0, v, 0, 0, 0], (40, 1)))
    rig.cycle(CONFIG.cycle.stale_hold_cycles + 50)
    assert rig.ctl.hold is not None and rig.ctl.command_velocity[2] == pytest.approx(0.0, abs=1e-9)
    assert not rig.faults
    rig.cycle(CONFIG.cycle.stale_stop_cycles)
    assert [f.code for f in rig.faults] == ["stale_setpoints"]
    assert cia402.OPERATION_ENABLED not in rig.drives.states


def test_a_stream_that_ended_at_rest_is_held_without_a_fault():
    rig = Rig()
    rig.enable()
    rig.stream([START] * 10)
    rig.cycle(CONFIG.cycle.stale_stop_cycles + 20)
    assert not rig.faults and rig.drives.states == [cia402.OPERATION_ENABLED] * 6


def test_heartbeat_loss_emcy_and_silence_are_faults_and_reset_recovers():
    for trigger, code in [
        ("heartbeat", "heartbeat_lost"),
        ("emcy", "emcy"),
        ("silent", "tpdo_timeout"),
    ]:
        rig = Rig()
        rig.enable()
        if trigger == "heartbeat":
            rig.ages[3] = 1.0
        elif trigger == "emcy":
            rig.events = [BusEvent("emcy", "joint2", 0x8611, "following error")]
        else:
            rig.drives.silent[4] = True
        rig.cycle(CONFIG.cycle.tpdo_missed_limit + 2)
        assert rig.faults[0].code == code, trigger
        assert rig.ctl.fault is not None
        rig.ages[3], rig.drives.silent[4] = 0.0, False
        rig.ctl.request("fault_reset")
        rig.cycle(3)
        rig.ctl.request("enable")
        rig.cycle(6)
        assert rig.drives.states == [cia402.OPERATION_ENABLED] * 6, trigger


def test_a_drive_fault_is_reset_with_a_rising_edge():
    rig = Rig()
    rig.enable()
    rig.drives.states[1] = cia402.FAULT
    rig.cycle(2)
    assert rig.faults[0].code == "drive_fault"
    rig.ctl.request("fault_reset")
    cws = [rig.cycle().controlwords[1] for _ in range(3)]
    assert cws[0] == 0x80 and rig.drives.states[1] == cia402.SWITCH_ON_DISABLED
    assert rig.ctl.fault_cleared


def test_a_bus_error_is_a_fault_with_its_reason_and_reset_recovers():
    rig = Rig()
    rig.enable()
    rig.events = [BusEvent("bus_error", None, 0, "sending failed: Transmit buffer full")]
    rig.cycle(3)
    assert rig.faults[0].code == "bus_error" and "Transmit buffer full" in rig.faults[0].message
    assert cia402.OPERATION_ENABLED not in rig.drives.states
    rig.ctl.request("fault_reset")
    rig.cycle(3)
    rig.ctl.request("enable")
    rig.cycle(6)
    assert rig.drives.states == [cia402.OPERATION_ENABLED] * 6


def test_a_carriage_that_does_not_follow_its_command_trips_following_error():
    """The bridge closes the CSV loop, so it must notice when the carriage does not follow
    (a slipping belt, a runaway loop): a fault within FOLLOWING_ERROR_TIME_S of the window."""
    from services.motor_bridge.core.follower import FOLLOWING_ERROR_TIME_S

    rig = Rig()
    rig.enable()
    apply = rig.drives.apply

    def stuck_slider1(controlwords, targets):
        held = rig.drives.position[0]
        apply(controlwords, targets)
        rig.drives.position[0] = held  # the belt slips: slider1 never moves

    rig.drives.apply = stuck_slider1
    goal = START + [0.1, 0.1, 0, 0, 0, 0]
    rig.stream(np.linspace(START, goal, 200))
    codes = [f.code for f in rig.faults]
    assert codes[:1] == ["following_error"] and rig.faults[0].axis == "slider1", rig.faults
    assert "window 25 mm" in rig.faults[0].message
    assert cia402.OPERATION_ENABLED not in rig.drives.states
    # It tripped as the error passed the window, not later: slider2 had moved about as far.
    assert rig.drives.position[1] - START[1] < 0.025 + 0.5 * FOLLOWING_ERROR_TIME_S + 0.005


# ---------------------------------------------------------------- issue 12: standard drives
QSA, SOD, OE = cia402.QUICK_STOP_ACTIVE, cia402.SWITCH_ON_DISABLED, cia402.OPERATION_ENABLED


def _statuswords(rig, extra):
    """Feedback whose statuswords carry `extra(i, state)` bits on top of the state's."""
    feedback = rig.drives.feedback

    def with_bits():
        fb = feedback()
        fb.statusword = [
            cia402.statusword_for(s, extra(i, s)) for i, s in enumerate(rig.drives.states)
        ]
        return fb

    rig.drives.feedback = with_bits


def test_disable_from_quick_stop_active_for_options_that_stay_there():
    """0x605A 5-8: the drive stops and stays in QUICK STOP ACTIVE; disable must then send
    disable voltage (transition 12) once the stop is complete (bit 10)."""
    rig = Rig()
    rig.enable()

    def stays_in_quick_stop(controlwords, targets):
        for i, cw in enumerate(controlwords):
            state = cia402.next_state(rig.drives.states[i], cw, rig.drives.previous_cw[i])
            rig.drives.states[i], rig.drives.previous_cw[i] = state, cw

    rig.drives.apply = stays_in_quick_stop
    _statuswords(rig, lambda i, s: cia402.SW_TARGET_REACHED if s == QSA else 0)
    rig.ctl.request("quick_stop")
    rig.cycle(3)
    assert rig.drives.states == [QSA] * 6
    rig.ctl.request("disable")
    rig.cycle(3)
    assert rig.drives.states == [SOD] * 6


def test_an_emcy_warning_does_not_stop_the_arm_and_an_error_does():
    rig = Rig()
    rig.enable()
    rig.events = [BusEvent("emcy", "joint2", 0x8120, "CAN in error passive mode")]
    rig.cycle(3)
    assert [f.severity for f in rig.faults] == ["warning"] and "0x8120" in rig.faults[0].message
    assert rig.ctl.fault is None and rig.drives.states == [OE] * 6
    rig.events = [BusEvent("emcy", "joint2", 0x2310, "continuous over-current")]
    rig.cycle(3)
    assert rig.ctl.fault is not None and rig.ctl.fault.code == "emcy"
    assert OE not in rig.drives.states


def test_homing_is_not_trusted_while_the_drive_still_shows_its_cyclic_mode():
    """A drive that switches to homing late still reports CSP's bits 12 (following) and 10
    (target reached): read as "attained" that was a false success."""
    from services.motor_bridge.core.drive_checks import HOMING_START_TIMEOUT_S

    rig = Rig()
    rig.enable()
    _statuswords(rig, lambda i, s: cia402.SW_MODE_12 | cia402.SW_TARGET_REACHED if s == OE else 0)
    rig.ctl.request("home:2")
    rig.cycle(5)
    assert rig.ctl.homed(2) is None
    rig.cycle(int(HOMING_START_TIMEOUT_S / DT) + 2)
    assert rig.ctl.homed(2) is False
    report = rig.ctl.homing_report(2)
    assert (
        "joint2" not in report
        and report.startswith("joint1")
        and "0/1/1" in report
        and "never seen" in report
    )


def test_homing_is_trusted_after_in_progress_or_when_the_home_offset_is_set():
    rig = Rig()
    rig.enable()
    phase = {"bits": cia402.SW_TARGET_REACHED}  # not started
    _statuswords(rig, lambda i, s: phase["bits"] if i == 0 else 0)
    rig.ctl.request("home:0")  # slider1, method 17: it runs for a while
    rig.cycle(3)
    phase["bits"] = 0  # in progress
    rig.cycle(3)
    assert rig.ctl.homed(0) is None
    phase["bits"] = cia402.SW_MODE_12 | cia402.SW_TARGET_REACHED
    rig.cycle()
    assert rig.ctl.homed(0) is True
    # Method 37 finishes within a cycle: trusted when the position reads the home offset.
    rig.ctl.request("home_done")
    rig.ctl.request("home:2")
    _statuswords(rig, lambda i, s: cia402.SW_MODE_12 | cia402.SW_TARGET_REACHED if i == 2 else 0)
    rig.cycle(4)
    assert rig.ctl.homed(2) is None  # joint1 at 0.1 rad, home 0
    rig.drives.position[2] = AXES[2].home_position
    rig.cycle(2)
    assert rig.ctl.homed(2) is True


def test_an_enable_without_dc_link_voltage_names_statusword_bit_4():
    from services.motor_bridge.core.drive_checks import ENABLE_STALL_S

    rig = Rig()
    apply = rig.drives.apply

    def no_dc_link(controlwords, targets):
        apply(controlwords, targets)
        rig.drives.states[3] = min(
            rig.drives.states[3],
            cia402.READY_TO_SWITCH_ON,
            key=[SOD, cia402.READY_TO_SWITCH_ON, cia402.SWITCHED_ON, OE].index,
        )

    rig.drives.apply = no_dc_link
    _statuswords(rig, lambda i, s: 0)
    fb = rig.drives.feedback

    def bit4_clear():
        out = fb()
        out.statusword[3] &= ~cia402.SW_VOLTAGE_ENABLED
        return out

    rig.drives.feedback = bit4_clear
    rig.ctl.request("enable")
    rig.cycle(int(ENABLE_STALL_S / DT) + 5)
    assert rig.drives.states[3] == cia402.READY_TO_SWITCH_ON
    assert "joint2" in rig.ctl.enable_blocker() and "bit 4" in rig.ctl.enable_blocker()
    warnings = [f for f in rig.faults if f.code == "dc_link_off"]
    assert len(warnings) == 1 and warnings[0].axis == "joint2" and "bit 4" in warnings[0].message


def test_a_rebooted_drive_latches_a_fault_until_it_is_re_configured():
    rig = Rig()
    rig.enable()
    rig.events = [BusEvent("rebooted", "joint3", 0, "joint3 (node 5) rebooted")]
    rig.cycle(3)
    assert rig.ctl.fault.code == "drive_rebooted" and OE not in rig.drives.states
    rig.ctl.request("fault_reset")
    rig.cycle(5)
    assert not rig.ctl.fault_cleared  # still re-configuring
    rig.events = [BusEvent("reconfigured", "joint3", 0, "joint3 (node 5) re-configured")]
    rig.cycle(3)
    assert rig.ctl.fault_cleared
    rig.ctl.request("enable")
    rig.cycle(6)
    assert rig.drives.states == [OE] * 6
