"""The trajectory service end to end: `armctl up --sim`, goals from a second terminal
(`armctl move ...`) and from a client session, on the simulated arm."""

from __future__ import annotations

import contextlib
import math
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from armctl.client import query
from common.config import load_arm_model
from common.errors import RemoteError
from common.keys import Keys
from common.messages import (
    ENCODING,
    BaseOdom,
    Fault,
    JointCommand,
    JointState,
    ModeState,
    MotionStatus,
)
from common.session import session_config
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.rotations import matrix_to_quat, quat_to_matrix, rot_z
from hybrid_arm.testing import Watcher
from services.trajectory.config import load_trajectory_config
from tests.conftest import armctl_stack, realtime, run_armctl

KEYS = Keys("arm")
# Slow moves on the simulated arm: its drives share the bridge's Python process, and on a
# loaded 2-core machine a stalled cycle at full speed can exceed the drives' following-error
# window (bench/ runs the full-speed moves).
SPEED = "0.3"
KIN = ArmKinematics(load_arm_model())
# The paper's tracking points, with the tool pointing out along +y, its x axis up.
TOOL = np.column_stack([[0, 0, 1], [1, 0, 0], [0, 1, 0]]).astype(float)
A, B = np.array([0.30, 0.20, 0.40]), np.array([0.58, 0.20, 0.40])
ENABLED = "OPERATION ENABLED"
HOLD_CATCH_UP_S = 0.4  # hold_pose from rest: the carriages reach the base's speed
# hold_pose's world error, RMS. Commanded: the service's extrapolation of 50 Hz odometry.
# Measured: adds the simulated drives' tracking, which lags when this shared 2-core machine
# stalls the bridge (a CI run saw 6.6 mm; bench/ measures 1.2 mm on a quiet machine). Without
# compensation the error would grow by 0.2 m/s, i.e. hundreds of mm over the hold.
HOLD_COMMANDED_RMS_M = 1e-3
HOLD_MEASURED_RMS_M = 10e-3


def pose_joints(position, rotation=TOOL) -> np.ndarray:
    return KIN.ik_pose(position, rotation).joints[0]


def human(q) -> list[str]:
    return [f"{q[0] * 1000:.4f}", f"{q[1] * 1000:.4f}"] + [f"{math.degrees(v):.5f}" for v in q[2:]]


class Watch(Watcher):
    """The newest joint state and every status and setpoint, from a client session."""

    def __init__(
        self, session: zenoh.Session, keys: Keys = KEYS, log_lines: list[str] | None = None
    ):
        self.keys = keys
        self.log_lines = log_lines if log_lines is not None else []  # the stack's output
        self.state: JointState | None = None
        self.statuses: list[MotionStatus] = []
        self.setpoints: list[JointCommand] = []
        self.odoms = 0
        self.history: list[JointState] | None = None  # every joint state while not None
        self.faults: list[str] = []
        super().__init__(
            session,
            (keys.fault, Fault.from_bytes),
            (keys.base_odom, lambda b: None),
            (keys.state_joints, JointState.from_bytes),
            (keys.motion_status, MotionStatus.from_bytes),
            (keys.cmd_joints, JointCommand.from_bytes),
        )

    def on_value(self, key, value):
        if key == self.keys.state_joints:
            self.state = value
            if self.history is not None:
                self.history.append(value)
        elif key == self.keys.motion_status:
            self.statuses.append(value)
        elif key == self.keys.cmd_joints:
            self.setpoints.append(value)
        elif key == self.keys.fault:
            self.faults.append(value.message)
        else:
            self.odoms += 1

    def describe(self):
        return f"drives {self.state and self.state.drive_state}, faults {self.faults[-3:]}"

    def final(self, goal_id: str, timeout_s: float = 15.0) -> MotionStatus:
        ends = ("succeeded", "aborted", "cancelled")
        self.wait(
            lambda w: any(s.goal_id == goal_id and s.state in ends for s in w.statuses),
            timeout_s,
            f"the end of goal {goal_id}",
        )
        final = next(s for s in self.statuses if s.goal_id == goal_id and s.state in ends)
        if final.state == "aborted":  # shown with a failure: why, and what the stack said
            warnings = [line for line in self.log_lines if " INFO " not in line][-8:]
            print(
                f"goal {goal_id} aborted: {final.reason}; faults {self.faults[-5:]}; stack: "
                f"{''.join(warnings)}",
                file=sys.stderr,
            )
        return final


@contextlib.contextmanager
def client_on_stack():
    """`armctl up --sim` and a client session on it: (session, endpoint, the stack's lines)."""
    with (
        armctl_stack() as (ep, _, lines),
        zenoh.open(session_config(connect=[ep], mode="client")) as session,
    ):
        yield session, ep, lines


@pytest.fixture(scope="module")
def stack():
    with realtime(client_on_stack, KEYS) as (session, ep, lines):
        watch = Watch(session, log_lines=lines.all)
        assert query(session, KEYS.mode_request, {"request": "enable"}, 15.0)["mode"] == "READY"
        watch.wait(
            lambda w: w.state is not None and list(w.state.drive_state) == [ENABLED] * 6,
            10,
            "enabled drives",
        )
        yield ep, session, watch
        watch.close()


@pytest.fixture(autouse=True)
def ready_again(request):
    """A test that left the arm in FAULT (a fault is a test's failure, reported there) does not
    take the next ones with it: reset and enable before each test that uses the stack."""
    if "stack" not in request.fixturenames:
        return
    _, session, watch = request.getfixturevalue("stack")
    if watch.state is not None and list(watch.state.drive_state) == [ENABLED] * 6:
        return
    for what in ("release", "reset", "enable"):
        try:
            query(session, KEYS.mode_request, {"request": what}, 15.0)
        except RemoteError:
            pass  # not allowed in this mode: the next one is
    watch.wait(lambda w: list(w.state.drive_state) == [ENABLED] * 6, 10, "enabled drives again")


def goal(session, request: dict) -> dict:
    return query(session, KEYS.motion_goal, request, 10.0)


def test_refusals_carry_their_reasons_and_move_nothing(stack):
    _, session, watch = stack
    n = len(watch.setpoints)
    far = goal(session, {"type": "linear", "position": [0.3, 1.5, 0.4]})
    assert (
        far["goal_id"] == "" and far["reason"] in ("unreachable", "singularity") and far["message"]
    )
    low = goal(session, {"type": "duck", "under_height": 0.05, "travel": 0.1})
    assert (
        low["goal_id"] == ""
        and low["reason"] == "unreachable"
        and "highest point" in low["message"]
    )
    off_rail = goal(session, {"type": "duck", "under_height": 1.0, "travel": 2.0})
    assert off_rail["reason"] == "joint_limits" and "slider" in off_rail["message"]
    no_odom = goal(session, {"type": "hold_pose"})
    assert no_odom["reason"] == "no_odometry"
    with pytest.raises(RemoteError) as err:
        goal(session, {"type": "joint"})
    assert err.value.code == "bad_request" and "joints" in err.value.message
    with pytest.raises(RemoteError) as err:
        goal(session, {"type": "linear", "position": [0.3, 0.2, 0.4], "speed_scale": 0})
    assert err.value.code == "bad_request" and "speed_scale" in err.value.message
    assert len(watch.setpoints) == n, "a refused goal streamed setpoints"


def test_every_goal_type_runs_on_the_simulated_arm_from_a_second_terminal(stack):
    ep, _, watch = stack
    qa = pose_joints(A)
    out = run_armctl("move", "joint", *human(qa), "--speed-scale", SPEED, "-e", ep)
    assert out.returncode == 0 and "succeeded" in out.stdout, (
        out.stdout + out.stderr + str(watch.faults)
    )
    out = run_armctl("move", "linear", "580", "200", "400", "--speed-scale", SPEED, "-e", ep)
    assert out.returncode == 0 and "succeeded" in out.stdout, (
        out.stdout + out.stderr + str(watch.faults)
    )
    p, _ = KIN.fk(np.array(watch.state.position))
    assert np.linalg.norm(p[0] - B) < 3e-3
    quat = matrix_to_quat(TOOL @ rot_z(0.4))  # roll the tool 23 deg about its approach axis
    out = run_armctl(
        "move", "reorient", "--quat", *map(str, quat), "--speed-scale", "0.5", "-e", ep
    )
    assert out.returncode == 0 and "succeeded" in out.stdout, (
        out.stdout + out.stderr + str(watch.faults)
    )
    p, r = KIN.fk(np.array(watch.state.position))
    assert np.linalg.norm(p[0] - B) < 3e-3
    np.testing.assert_allclose(r[0], quat_to_matrix(quat), atol=0.02)
    spacing0 = watch.state.position[1] - watch.state.position[0]
    out = run_armctl("move", "duck", "380", "-100", "--speed-scale", SPEED, "-e", ep)
    assert out.returncode == 0 and "succeeded" in out.stdout, (
        out.stdout + out.stderr + str(watch.faults)
    )
    assert abs((watch.state.position[1] - watch.state.position[0]) - spacing0) < 3e-3
    out = run_armctl("move", "stop", "-e", ep)
    assert out.returncode == 0 and "succeeded" in out.stdout


def test_a_duck_passes_under_the_height(stack):
    _, session, watch = stack
    from services.trajectory.config import load_trajectory_config
    from services.trajectory.planner import Planner

    planner = Planner(KIN, load_trajectory_config())
    qb = pose_joints(B)
    assert (
        watch.final(
            goal(session, {"type": "joint", "joints": qb.tolist(), "speed_scale": 0.3})["goal_id"]
        ).state
        == "succeeded"
    )
    top = planner.highest_point(np.array(watch.state.position))
    under = top - 0.08
    reply = goal(
        session, {"type": "duck", "under_height": under, "travel": 0.1, "speed_scale": 0.3}
    )
    assert reply["goal_id"], reply
    tops = []
    start = len(watch.setpoints)
    assert watch.final(reply["goal_id"], 20).state == "succeeded"
    for sp in watch.setpoints[start:]:
        tops.append(planner.highest_point(np.array(sp.position)))
    assert (
        min(tops) < under and max(tops) <= top + 2e-3
    )  # starts from the commanded point, not the measured one


def test_cancel_is_a_jerk_limited_stop_and_preemption_is_continuous(stack):
    _, session, watch = stack
    q = np.array(watch.state.position)
    far = q.copy()
    far[2] += 1.0
    start = len(watch.setpoints)
    first = goal(session, {"type": "joint", "joints": far.tolist(), "speed_scale": 0.3})
    watch.wait(lambda w: len(w.setpoints) > start + 100, 5, "setpoints of the first goal")
    second = goal(
        session,
        {"type": "joint", "joints": (q + [0, 0, -0.5, 0, 0, 0]).tolist(), "speed_scale": 0.3},
    )
    assert watch.final(first["goal_id"]).state == "cancelled", [
        s for s in watch.statuses if s.goal_id in (first["goal_id"], second["goal_id"])
    ]
    assert "preempted" in watch.final(first["goal_id"]).reason
    watch.wait(lambda w: len(w.setpoints) > start + 300, 5, "setpoints of the second goal")
    reply = query(session, KEYS.motion_cancel, {}, 5.0)
    assert (
        reply["goal_id"] == second["goal_id"]
        and reply["state"] == "cancelled"
        and reply["stop_duration"] > 0
    )
    watch.wait(
        lambda w: w.setpoints and not any(w.setpoints[-1].velocity),
        5,
        "the stop's last setpoint at rest",
    )
    sps = watch.setpoints[start:]
    t = np.array([s.stamp_ns for s in sps]) / 1e9
    pos = np.array([s.position for s in sps])
    vel = np.array([s.velocity for s in sps])
    dt = np.diff(t)
    assert np.all(dt > 0)
    limits = load_arm_model().joints["joint1"]
    # position: no step beyond what the velocity explains; velocity: none beyond the acceleration
    # limit
    assert np.all(np.abs(np.diff(pos[:, 2])) <= limits.max_velocity * 0.3 * dt + 1e-9)
    assert np.all(np.abs(np.diff(vel[:, 2])) <= limits.max_acceleration * dt * 1.01 + 1e-9)


def test_hold_pose_keeps_the_end_point_while_the_base_moves(stack):
    _, session, watch = stack
    # The base moves +x, so the carriages run towards the rail's home end: the B pose with the
    # most rail behind it (IK's first solution may leave under half a second).
    qb = max(KIN.ik_pose(B, TOOL).joints, key=lambda q: q[0])
    assert goal(session, {"type": "joint", "joints": qb.tolist(), "speed_scale": 0.3})["goal_id"]
    watch.wait(lambda w: np.allclose(w.state.position, qb, atol=2e-3), 10, "the B pose")
    odom_pub = session.declare_publisher(KEYS.base_odom, encoding=ENCODING)
    stop = threading.Event()
    t0 = time.time()

    def base():  # a simulated mobile base at 0.2 m/s, odometry at 50 Hz
        while not stop.wait(0.02):
            now = time.time()
            odom_pub.put(BaseOdom(stamp_ns=time.time_ns(), x=0.2 * (now - t0), vx=0.2).to_bytes())

    thread = threading.Thread(target=base, daemon=True)
    thread.start()
    try:
        watch.wait(lambda w: w.odoms >= 3, 5, "odometry flowing")
        out = run_armctl(
            "move", "hold", "--duration", "0.5", "-e", stack[0]
        )  # from a second terminal
        assert out.returncode == 0 and "cancelled" in out.stdout, (
            out.stdout + out.stderr + str(watch.faults)
        )
        reply = goal(session, {"type": "hold_pose"})
        assert reply["goal_id"] and reply["duration"] is None
        lefts = []
        with watch.cond:
            watch.history = []

        def track(w):
            lefts.extend(
                s.hold_time_left_s
                for s in w.statuses
                if s.goal_id == reply["goal_id"] and s.hold_time_left_s
            )
            return any(s.goal_id == reply["goal_id"] and s.state != "active" for s in w.statuses)

        watch.wait(track, 10, "the hold to end at the rail")
        final = watch.final(reply["goal_id"])
        assert final.state == "aborted" and final.reason == "rail_limit"
        assert lefts and max(lefts) > 0.5
        lower = KIN.lower[0]
        assert min(s.position[0] for s in watch.setpoints[-2000:]) >= lower
        # After the carriages have caught up with the base (they start a lead late, at rest) and
        # before the stop at the rail: the end point held to a few mm in the world.
        with watch.cond:
            states, watch.history = watch.history, None
        stamps = np.array([js.stamp_ns / 1e9 for js in states])
        p = KIN.fk(np.array([js.position for js in states]))[0]
        world = p + np.outer(0.2 * (stamps - t0), [1, 0, 0])
        # The pose held: the arm at rest where it was taken, with the base where it is when the
        # hold's first setpoint applies, a lead after the goal was taken (its first status).
        lead = load_trajectory_config().lead_s
        taken = min(s.stamp_ns for s in watch.statuses if s.goal_id == reply["goal_id"]) / 1e9
        held = p[0] + [0.2 * (taken + lead - t0), 0, 0]
        err = np.linalg.norm(world - held, axis=1)
        steady = err[(stamps > stamps[0] + HOLD_CATCH_UP_S) & (stamps < stamps[-1] - 0.3)]
        assert len(steady) > 20 and np.sqrt(np.mean(steady**2)) < HOLD_MEASURED_RMS_M, steady
        # The service's own share, exact up to odometry extrapolation: each setpoint's end point
        # plus the base where it is at the setpoint's stamp (the time the arm should be there)
        # stays where the hold began (up to a tick later than its status, hence its own median).
        with watch.cond:
            commanded = [
                c
                for c in watch.setpoints
                if taken + lead + HOLD_CATCH_UP_S < c.stamp_ns / 1e9 < stamps[-1] - 0.3
            ]
        c_stamps = np.array([c.stamp_ns / 1e9 for c in commanded])
        c_world = KIN.fk(np.array([c.position for c in commanded]))[0] + np.outer(
            0.2 * (c_stamps - t0), [1, 0, 0]
        )
        c_err = np.linalg.norm(c_world - np.median(c_world, axis=0), axis=1)
        assert len(c_err) > 5 and np.sqrt(np.mean(c_err**2)) < HOLD_COMMANDED_RMS_M, c_err
    finally:
        stop.set()
        thread.join()
        odom_pub.undeclare()


def test_goals_wait_for_the_supervisor_when_it_is_required(stack, tmp_path):
    """A trajectory service with supervisor.required = true under its own root, fed by a
    scripted joint-state publisher: no mode -> not_ready; READY -> taken; FAULT -> aborted."""
    ep, session, _ = stack
    from tests.conftest import start_module, stop_process, wait_alive

    cfg = tmp_path / "trajectory.toml"
    cfg.write_text("[supervisor]\nrequired = true\n")
    keys = Keys("gated/arm")
    proc = start_module(
        "services.trajectory",
        ep,
        "--root",
        keys.root,
        "--trajectory-config",
        str(cfg),
        log_path=tmp_path / "trajectory.log",
    )
    state_pub = session.declare_publisher(keys.state_joints, encoding=ENCODING)
    mode_pub = session.declare_publisher(keys.mode, encoding=ENCODING)
    stop = threading.Event()
    q = pose_joints(A)
    mode = {"now": None}

    def bridge_and_supervisor():  # scripted: joint states, and the mode once there is one
        while not stop.wait(0.02):
            now = time.time_ns()
            state_pub.put(
                JointState(
                    stamp_ns=now,
                    cycle=0,
                    position=q.tolist(),
                    velocity=[0.0] * 6,
                    effort=[0.0] * 6,
                    drive_state=[ENABLED] * 6,
                ).to_bytes()
            )
            if mode["now"]:
                mode_pub.put(ModeState(stamp_ns=now, mode=mode["now"], since_ns=now).to_bytes())

    def answer_once(request, seen):
        """The service's answer once `seen(answer)`: the mode reaches it on another path than
        the query, so query until it shows (each query waits for its reply), at most 5 s."""
        deadline = time.monotonic() + 5.0
        while True:
            try:
                answer = query(session, keys.motion_goal, request, 5.0)
            except RemoteError as exc:
                answer = exc
            if seen(answer) or time.monotonic() > deadline:
                return answer

    thread = threading.Thread(target=bridge_and_supervisor, daemon=True)
    thread.start()
    watch = Watch(session, keys)
    try:
        wait_alive(session, keys.alive("trajectory"), proc=proc)
        watch.wait(lambda w: w.state is not None, 5, "the scripted joint state")
        request = {"type": "joint", "joints": (q + [0.05, 0.05, 0, 0, 0, 0]).tolist()}
        with pytest.raises(RemoteError) as err:
            query(session, keys.motion_goal, request, 5.0)
        assert err.value.code == "not_ready" and "mode" in err.value.message
        mode["now"] = "TELEOP"
        refused = answer_once(
            request, lambda a: isinstance(a, RemoteError) and "TELEOP" in a.message
        )
        assert (
            isinstance(refused, RemoteError)
            and refused.code == "not_ready"
            and "TELEOP" in refused.message
        )
        mode["now"] = "READY"
        reply = answer_once(request, lambda a: isinstance(a, dict))
        assert isinstance(reply, dict) and reply["goal_id"], reply
        mode["now"] = "FAULT"
        final = watch.final(reply["goal_id"], 5.0)
        assert final.state == "aborted" and final.reason == "mode_FAULT"
    finally:
        stop.set()
        thread.join()
        watch.close()
        state_pub.undeclare()
        mode_pub.undeclare()
        stop_process(proc)
