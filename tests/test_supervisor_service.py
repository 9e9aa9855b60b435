"""The supervisor end to end on `armctl up --sim`: modes from a second terminal, ESTOP, lost
services (SIGKILL, and SIGSTOP for a silently lost link), the bridge's own watchdog, the
teleop deadman. `armctl up` restarts a killed service (as compose's on-failure does)."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from armctl.client import query
from common.errors import RemoteError, ServiceUnavailable
from common.keys import Keys
from common.messages import ENCODING, Fault, JointState, ModeState, TeleopJog
from common.session import session_config
from hybrid_arm import testing
from hybrid_arm.testing import Watcher
from tests.conftest import armctl_stack, realtime, run_armctl
from tests.test_trajectory_service import (
    KIN,
    TOOL,
    A,
    B,
)  # the paper's tracking line, tool along +y

KEYS = Keys("arm")
ENABLED = "OPERATION ENABLED"
#: End-point travel allowed from a service's death to standstill at speed_scale 0.3: the
#: supervisor notices (~25 ms), quick-stops (~10 ms more), the drives brake at their quick-stop
#: deceleration. bench/RESULTS.md ("Supervisor"): median 10 mm, max 27 mm over 5 kills.
STOP_DISTANCE_BOUND_M = 0.05


class Arm(Watcher):
    """The newest mode, joint state and faults, from a client session."""

    def __init__(self, session: zenoh.Session, log_lines: list[str] | None = None):
        self.log_lines = (
            log_lines if log_lines is not None else []
        )  # the stack's output, for failures
        self.mode: ModeState | None = None
        self.modes: list[ModeState] = []
        self.state: JointState | None = None
        self.states: list[tuple[float, JointState]] = []
        self.faults: list[Fault] = []
        self.record = False
        super().__init__(
            session,
            (KEYS.mode, ModeState.from_bytes),
            (KEYS.state_joints, JointState.from_bytes),
            (KEYS.fault, Fault.from_bytes),
        )

    def on_value(self, key, value):
        if key == KEYS.mode:
            self.mode = value
            self.modes.append(value)
        elif key == KEYS.state_joints:
            self.state = value
            if self.record:
                self.states.append((time.monotonic(), value))
        else:
            self.faults.append(value)

    def describe(self):
        warnings = [line for line in self.log_lines if " INFO " not in line][-10:]
        drives = self.state and self.state.drive_state
        return f"mode {self.mode}, drives {drives}; stack: {''.join(warnings)}"

    def wait_mode(self, mode: str, timeout_s: float = 10.0) -> ModeState:
        self.wait(lambda a: a.mode is not None and a.mode.mode == mode, timeout_s, f"mode {mode}")
        return self.mode


WATCHERS: dict[int, Arm] = {}  # session id -> its Arm, so a reply's mode is also seen there


def request(session, what: str, timeout_s: float = 15.0) -> str:
    """A mode request; returns the mode it answered with, once arm/mode has shown it too (the
    reply and the publication travel separately)."""
    arm = WATCHERS.get(id(session))
    try:
        mode = query(session, KEYS.mode_request, {"request": what}, timeout_s)["mode"]
    except ServiceUnavailable as exc:
        lines = arm.log_lines[-15:] if arm is not None else []
        raise AssertionError(f"{exc}; the stack said: {''.join(lines)}") from None
    if arm is not None and mode != "HOMING":
        arm.wait(
            lambda a: a.mode is not None and a.mode.mode == mode, 5, f"arm/mode showing {mode}"
        )
    return mode


def child_pid(up, module: str) -> int:
    """The pid of `armctl up`'s child that runs `module`."""
    children = Path(f"/proc/{up.pid}/task/{up.pid}/children").read_text().split()
    for pid in children:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        if module.encode() in cmdline:
            return int(pid)
    raise AssertionError(f"no child of armctl up runs {module}")


def alive_waiter(session, name: str):
    """An event set when `name`'s token is (re)declared after this call."""
    seen = threading.Event()
    sub = session.liveliness().declare_subscriber(
        KEYS.alive(name), lambda s: seen.set() if s.kind == zenoh.SampleKind.PUT else None
    )
    return seen, sub


def recover(session, arm: Arm) -> None:
    """After a fault: wait until every required service is alive again (armctl up restarts a
    killed one), then reset and enable back to READY, with no request refused."""
    refused: list[str] = []
    testing.recover(session, KEYS, notes=refused)
    assert not refused, refused
    arm.wait_mode("READY", 5)


@contextlib.contextmanager
def client_on_stack():
    """`armctl up --sim` and a client session on it: (session, endpoint, armctl up, its lines)."""
    with (
        armctl_stack() as (ep, proc, lines),
        zenoh.open(session_config(connect=[ep], mode="client")) as session,
    ):
        yield session, ep, proc, lines


@pytest.fixture(scope="module")
def stack():
    with realtime(client_on_stack, KEYS) as (session, ep, proc, lines):
        arm = Arm(session, lines.all)
        WATCHERS[id(session)] = arm
        arm.wait(lambda a: a.mode is not None and a.state is not None, 10, "mode and joint states")
        yield ep, proc, session, arm
        arm.close()


@pytest.fixture()
def ready(stack):
    """The arm in READY, whatever the previous test left."""
    ep, proc, session, arm = stack
    mode = arm.mode.mode
    if mode == "ESTOP":
        request(session, "release")
        mode = "FAULT"
    if mode == "FAULT":
        recover(session, arm)
    elif mode == "OFF":
        assert request(session, "enable") == "READY"
    elif mode != "READY":
        request(session, "ready")
    arm.wait_mode("READY")
    arm.faults.clear()
    return stack


def test_enable_and_home_from_a_second_terminal_bring_the_arm_to_ready(stack):
    ep, proc, session, arm = stack
    out = run_armctl("mode", "-e", ep)
    assert out.returncode == 0 and out.stdout.startswith("mode "), out.stderr
    if arm.mode.mode == "FAULT":  # e.g. the bridge latched a drive's EMCY while the stack came up
        assert request(session, "reset") == "OFF", arm.mode
    if arm.mode.mode != "OFF":
        request(session, "disable")
    refused = run_armctl("mode", "home", "-e", ep)
    assert refused.returncode == 1 and "invalid_transition" in refused.stderr
    assert "allowed in OFF: enable, disable, estop" in refused.stderr
    out = run_armctl("mode", "enable", "-e", ep)
    assert out.returncode == 0 and "mode READY" in out.stdout, out.stdout + out.stderr
    arm.wait(lambda a: a.state.drive_state == (ENABLED,) * 6, 5, "enabled drives")
    out = run_armctl("mode", "home", "-e", ep, timeout=240)
    assert out.returncode == 0 and "mode READY" in out.stdout and "homed" in out.stdout, (
        out.stdout + out.stderr
    )
    assert any(m.mode == "HOMING" for m in arm.modes)
    # The switch edges define the carriages' positions (bridge.toml home_position_m).
    np.testing.assert_allclose(arm.state.position[:2], [0.045, 0.55], atol=2e-3)


def test_estop_from_a_second_client_during_motion_latches_until_release_and_reset(ready):
    ep, proc, session, arm = ready
    q = np.array(arm.state.position)
    reply = query(
        session,
        KEYS.motion_goal,
        {"type": "joint", "joints": (q + [0.1, 0.1, 0.3, 0, 0, 0]).tolist(), "speed_scale": 0.3},
    )
    assert reply["goal_id"]
    arm.wait_mode("MOVING")
    out = run_armctl("mode", "estop", "-e", ep)
    assert out.returncode == 0 and "mode ESTOP" in out.stdout, out.stdout + out.stderr
    arm.wait(lambda a: ENABLED not in a.state.drive_state, 5, "the drives stopped")
    for what in ("reset", "enable"):
        with pytest.raises(RemoteError) as err:
            request(session, what)
        assert err.value.code == "invalid_transition" and "release" in err.value.message
    assert request(session, "release") == "FAULT"
    assert request(session, "reset") == "OFF"
    assert request(session, "enable") == "READY"


def test_killing_the_supervisor_stops_the_drives_through_the_bridge(ready):
    ep, proc, session, arm = ready
    arm.wait(lambda a: a.state.drive_state == (ENABLED,) * 6, 5, "enabled drives")
    os.kill(child_pid(proc, "services.supervisor"), signal.SIGKILL)
    arm.wait(
        lambda a: any(f.code == "supervisor_lost" and f.source == "motor_bridge" for f in a.faults),
        10,
        "the bridge's supervisor_lost fault",
    )
    arm.wait(lambda a: ENABLED not in a.state.drive_state, 5, "the drives stopped by the bridge")
    # armctl up restarts it. The new supervisor starts in FAULT when the bridge holds its
    # supervisor_lost stop latched (JointState.fault), else in OFF (the drives at rest, disabled).
    arm.wait(
        lambda a: a.mode.reason.startswith("start-up") and not a.mode.missing,
        60,
        "the restarted supervisor",
    )
    expected = "FAULT" if arm.state.fault else "OFF"
    assert arm.mode.mode == expected, (arm.mode, arm.state.fault)
    if expected == "FAULT":
        assert arm.state.fault in arm.mode.reason
        assert request(session, "reset") == "OFF"
    assert request(session, "enable") == "READY"


def test_a_restarted_supervisor_keeps_a_drive_fault_latched(ready):
    """Issue 19 item 11: a drive faults (EMCY), then the supervisor is SIGKILLed: the new one
    finds the drive in FAULT and starts in FAULT; enable alone is refused, reset recovers."""
    ep, proc, session, arm = ready
    query(session, KEYS.sim("emcy"), {"axis": "joint2", "code": 0x2310})
    arm.wait_mode("FAULT")
    os.kill(child_pid(proc, "services.supervisor"), signal.SIGKILL)
    arm.wait(
        lambda a: a.mode.reason.startswith("start-up") and not a.mode.missing,
        60,
        "the restarted supervisor",
    )
    # Found in the drive's state (FAULT) or in the bridge's latch (JointState.fault: emcy).
    assert arm.mode.mode == "FAULT" and ("FAULT" in arm.mode.reason or "emcy" in arm.mode.reason), (
        arm.mode
    )
    with pytest.raises(RemoteError) as err:
        request(session, "enable")
    assert err.value.code == "invalid_transition"
    assert ENABLED not in arm.state.drive_state
    assert request(session, "reset") == "OFF"
    assert request(session, "enable") == "READY"


def test_a_stalled_supervisor_faults_naming_its_own_stall(ready):
    """Issue 19 item 13: SIGSTOP the supervisor for 2 s (lease 400 ms). The bridge stops the
    drives (supervisor_lost); the supervisor, resumed, sees every token go and come back with
    its own session and must name its stall, not the first service whose loss it handled."""
    ep, proc, session, arm = ready
    pid = child_pid(proc, "services.supervisor")
    os.kill(pid, signal.SIGSTOP)
    try:
        arm.wait(lambda a: ENABLED not in a.state.drive_state, 5, "the bridge's own quick stop")
        time.sleep(1.5)  # the rest of a 2 s stall: the stimulus, not a synchronization
    finally:
        os.kill(pid, signal.SIGCONT)
    mode = arm.wait_mode("FAULT", 10)
    assert "supervisor_stalled" in mode.reason and "service_lost" not in mode.reason, mode
    assert not any(f.code == "service_lost" for f in arm.faults), arm.faults
    recover(session, arm)


def test_a_silently_lost_link_is_noticed_within_the_lease(ready):
    """SIGSTOP keeps kinematics' TCP connection open but silent: only the lease (400 ms here,
    Zenoh's default 10 s) can tell. bench/ measures the time; here it must be well under 10 s."""
    ep, proc, session, arm = ready
    pid = child_pid(proc, "services.kinematics")
    os.kill(pid, signal.SIGSTOP)
    try:
        mode = arm.wait_mode("FAULT", timeout_s=3.0)
        assert "service_lost: kinematics" in mode.reason
        arm.wait(lambda a: ENABLED not in a.state.drive_state, 5, "the drives quick-stopped")
    finally:
        os.kill(pid, signal.SIGKILL)
        os.kill(pid, signal.SIGCONT)
    recover(session, arm)


def end_point(q) -> np.ndarray:
    return KIN.fk(np.asarray(q))[0][0]


@pytest.mark.parametrize("service", ["trajectory", "kinematics"])
def test_killing_a_service_mid_linear_move_faults_quick_stops_and_reset_recovers(ready, service):
    ep, proc, session, arm = ready
    qa = min(
        KIN.ik_pose(A, TOOL).joints, key=lambda q: np.linalg.norm(q - np.array(arm.state.position))
    )
    to_a = query(
        session, KEYS.motion_goal, {"type": "joint", "joints": qa.tolist(), "speed_scale": 0.5}
    )
    assert to_a["goal_id"], to_a
    arm.wait(
        lambda a: a.mode.mode == "READY" and np.allclose(a.state.position, qa, atol=2e-3),
        20,
        "the arm at A",
    )
    reply = query(
        session, KEYS.motion_goal, {"type": "linear", "position": B.tolist(), "speed_scale": 0.3}
    )
    assert reply["goal_id"], reply
    arm.wait(
        lambda a: end_point(a.state.position)[0] > A[0] + 0.08,
        15,
        "the end point a third of the way to B",
    )
    with arm.cond:
        arm.record, arm.states = True, []
    os.kill(child_pid(proc, f"services.{service}"), signal.SIGKILL)
    mode = arm.wait_mode("FAULT", 5)
    assert f"service_lost: {service}" in mode.reason
    arm.wait(lambda a: ENABLED not in a.state.drive_state, 5, "the drives quick-stopped")
    arm.wait(
        lambda a: len(a.states) > 50 and max(map(abs, a.states[-1][1].velocity)) < 1e-3,
        10,
        "standstill",
    )
    with arm.cond:
        arm.record = False
        states = [s for _, s in arm.states]
    at_kill, at_rest = end_point(states[0].position), end_point(states[-1].position)
    travel = float(np.linalg.norm(at_rest - at_kill))
    assert travel < STOP_DISTANCE_BOUND_M, (
        f"the end point travelled {travel * 1000:.1f} mm after the kill"
    )
    assert any(f.source == "supervisor" and f.code == "service_lost" for f in arm.faults)
    recover(session, arm)


def test_teleop_deadman_silence_stops_the_jog(ready):
    ep, proc, session, arm = ready
    assert request(session, "teleop") == "TELEOP"
    jog = session.declare_publisher(KEYS.teleop_jog, encoding=ENCODING)
    start = arm.state.position[2]
    try:
        sent = [0.0]

        def moved(a):  # jog at 50 Hz, paced by the joint states
            if time.monotonic() - sent[0] >= 0.02:
                sent[0] = time.monotonic()
                jog.put(
                    TeleopJog(
                        stamp_ns=time.time_ns(), frame="joint", velocity=[0, 0, 0.3, 0, 0, 0]
                    ).to_bytes(),
                    encoding=ENCODING,
                )
            return a.state.position[2] - start > 0.05

        arm.wait(moved, 10, "joint1 jogging")  # a jog on every joint state until it moves
        last_jog = sent[0]
        with arm.cond:
            arm.record, arm.states = True, []
        arm.wait(
            lambda a: len(a.states) > 20 and abs(a.states[-1][1].velocity[2]) < 1e-3,
            5,
            "the jog stopped",
        )
        with arm.cond:
            arm.record = False
            states = list(arm.states)
        # Decelerating from 0.3 rad/s begins within the deadman plus the stream's lead (and
        # 0.1 s for delivery and this process's own scheduling).
        from services.trajectory.config import load_trajectory_config

        config = load_trajectory_config()
        peak_at = max(states, key=lambda s: abs(s[1].velocity[2]))[0]
        assert peak_at - last_jog < config.deadman_timeout_s + config.lead_s + 0.1
        assert arm.mode.mode == "TELEOP"  # silence stops motion; the mode stays
    finally:
        jog.undeclare()
    assert request(session, "ready") == "READY"
