"""Issue 19, the trajectory service's items over Zenoh: the service as its own process on a
real router under its own root, with a scripted arm (joint states that follow the setpoints)
and a scripted supervisor (a signed arm/mode, an arm/mode/request queryable)."""

from __future__ import annotations

import os
import signal
import subprocess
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
    CONTRACT_VERSION,
    ENCODING,
    Fault,
    JointCommand,
    JointState,
    ModeState,
    ServiceInfo,
    TeleopJog,
    pack,
    unpack,
)
from common.session import session_config
from hybrid_arm.collision.messages import BoxObstacle, WorldState
from hybrid_arm.kinematics.core import ArmKinematics
from tests.conftest import REPO, start_module, stop_process, wait_alive

KIN = ArmKinematics(load_arm_model())
Q_MID = np.array([0.3, 0.6, 0.3, -0.5, 1.2, 0.1])
ENABLED = "OPERATION ENABLED"


class ScriptedArm:
    """Joint states at 100 Hz at the newest setpoint (a perfect arm), and a supervisor: arm/mode
    at 20 Hz with its session's source info, and its arm/info reply."""

    def __init__(self, session: zenoh.Session, keys: Keys):
        self.keys, self.session = keys, session
        self.q = Q_MID.copy()
        self.mode = "READY"
        self.cond = threading.Condition()
        self.setpoints: list[tuple[float, JointCommand]] = []  # (arrival, monotonic), setpoint
        self.faults: list[Fault] = []
        self.stats: list[dict] = []
        self.lost = threading.Event()
        self._stop = threading.Event()
        self.state_pub = session.declare_publisher(keys.state_joints, encoding=ENCODING)
        self.mode_pub = session.declare_publisher(keys.mode, encoding=ENCODING)
        self.handles = [
            self.state_pub,
            self.mode_pub,
            session.declare_queryable(keys.info, self._on_info),
            session.declare_subscriber(keys.cmd_joints, self._on_setpoint),
            session.declare_subscriber(keys.fault, self._on_fault),
            session.declare_subscriber(f"{keys.root}/trajectory/stats", self._on_stats),
            session.liveliness().declare_subscriber(keys.alive("trajectory"), self._on_alive),
        ]
        self._sn = 0
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on_info(self, query):
        query.reply(
            query.key_expr,
            ServiceInfo(
                service="supervisor", version="test", contract=CONTRACT_VERSION, arm_model="test"
            ).to_bytes(),
            encoding=ENCODING,
        )

    def _on_setpoint(self, sample):
        sp = JointCommand.from_bytes(sample.payload.to_bytes())
        with self.cond:
            self.setpoints.append((time.monotonic(), sp))
            self.q = np.array(sp.position)
            self.cond.notify_all()

    def _on_fault(self, sample):
        with self.cond:
            self.faults.append(Fault.from_bytes(sample.payload.to_bytes()))
            self.cond.notify_all()

    def _on_stats(self, sample):
        with self.cond:
            self.stats.append(unpack(sample.payload.to_bytes()))
            self.cond.notify_all()

    def _on_alive(self, sample):
        if sample.kind == zenoh.SampleKind.DELETE:
            self.lost.set()

    def publish_mode(self):
        self._sn += 1
        now = time.time_ns()
        self.mode_pub.put(
            ModeState(stamp_ns=now, mode=self.mode, since_ns=now).to_bytes(),
            source_info=zenoh.SourceInfo(self.mode_pub.id, self._sn),
        )

    def _run(self):
        i = 0
        while not self._stop.wait(0.01):
            with self.cond:
                q = self.q.tolist()
            self.state_pub.put(
                JointState(
                    stamp_ns=time.time_ns(),
                    cycle=i,
                    position=q,
                    velocity=[0.0] * 6,
                    effort=[0.0] * 6,
                    drive_state=[ENABLED] * 6,
                ).to_bytes()
            )
            if i % 5 == 0:
                self.publish_mode()
            i += 1

    def wait(self, predicate, timeout_s: float, what: str):
        with self.cond:
            if not self.cond.wait_for(predicate, timeout_s):
                raise AssertionError(f"timed out waiting for {what}")

    def set_mode(self, mode: str) -> None:
        self.mode = mode
        self.publish_mode()

    def close(self):
        self._stop.set()
        self._thread.join()
        for h in reversed(self.handles):
            h.undeclare()


def start_trajectory(router, root: str, tmp_path, name: str = "trajectory"):
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text("[supervisor]\nrequired = true\n")
    log = tmp_path / f"{name}.log"
    proc = start_module(
        "services.trajectory", router, "--root", root, "--trajectory-config", str(cfg), log_path=log
    )
    return proc, log


@pytest.fixture(scope="module")
def hostile(router, client, tmp_path_factory):
    keys = Keys("hostile/arm")
    arm = ScriptedArm(client, keys)
    proc, log = start_trajectory(router, keys.root, tmp_path_factory.mktemp("hostile"))
    try:
        wait_alive(client, keys.alive("trajectory"), proc=proc)
        yield keys, arm, proc, log
    finally:
        code = stop_process(proc)
        arm.close()
        text = log.read_text()
        assert code == 0 and "Traceback" not in text, text[-3000:]


def goal(session, keys, request, timeout_s=10.0):
    return query(session, keys.motion_goal, request, timeout_s)


def goal_when_ready(session, keys, request, timeout_s=5.0):
    """The mode reaches the service on another path than the query: ask until it is taken."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return goal(session, keys, request)
        except RemoteError as exc:
            if exc.code != "not_ready" or time.monotonic() > deadline:
                raise


def stop_motion(session, keys, arm):
    query(session, keys.motion_cancel, {}, 5.0)
    arm.wait(
        lambda: arm.setpoints and not any(arm.setpoints[-1][1].velocity), 10, "the arm at rest"
    )


# ---------------------------------------------------------------------------- 3. planning
def test_a_long_plan_while_moving_does_not_stall_the_stream(hostile, client):
    """Regression (issue 19.3): a goal's planning held the lock the 500 Hz stream needs, so no
    setpoint went out while it was planned. Now the stream runs on through the planning."""
    keys, arm, proc, _ = hostile
    arm.set_mode("READY")
    far = Q_MID + [0, 0, 0, 0, 0, 1.0]  # joint4 only: the end point stays where it is
    first = goal_when_ready(
        client, keys, {"type": "joint", "joints": far.tolist(), "speed_scale": 0.2}
    )
    assert first["goal_id"], first
    n = len(arm.setpoints)
    arm.wait(lambda: len(arm.setpoints) > n + 50, 5, "setpoints of the first goal")
    point = KIN.fk(Q_MID)[0][0] + [0.05, 0.0, 0.0]
    sent = time.monotonic()
    # ~32,000 cycles to check (65 s of motion): a few tenths of a second of IK
    reply = goal(
        client, keys, {"type": "linear", "position": point.tolist(), "speed_scale": 0.005}, 30.0
    )
    answered = time.monotonic()
    assert reply["goal_id"], reply
    with arm.cond:
        times = [t for t, _ in arm.setpoints if sent <= t <= answered]
    gaps = np.diff([sent, *times, answered])
    took = answered - sent
    assert took > 0.1, f"the plan took {took:.3f} s: too short to show anything"
    assert gaps.max() < 0.5 * took, (
        f"no setpoint for {gaps.max() * 1e3:.0f} ms of a {took * 1e3:.0f} ms plan"
    )
    assert not arm.lost.is_set(), "the service lost its session"
    stop_motion(client, keys, arm)


def test_a_goal_beyond_the_sample_cap_is_too_large_at_once(hostile, client):
    keys, arm, _, _ = hostile
    arm.set_mode("READY")
    point = KIN.fk(arm.q)[0][0] + [0.0, 0.0, -0.05]
    sent = time.monotonic()
    with pytest.raises(RemoteError) as err:
        goal_when_ready(
            client, keys, {"type": "linear", "position": point.tolist(), "speed_scale": 0.001}
        )
    assert err.value.code == "too_large" and "speed_scale" in err.value.message
    assert time.monotonic() - sent < 2.0
    for scale in (1e-5, 1e-12):
        with pytest.raises(RemoteError) as err:
            goal(client, keys, {"type": "linear", "position": point.tolist(), "speed_scale": scale})
        assert err.value.code == "bad_request" and "speed_scale" in err.value.message


# ---------------------------------------------------------------------------- issue 18.1: late
# checks
def test_a_joint_goal_that_fails_its_late_check_is_refused_as_before_and_streams_nothing_unsafe(
    hostile, client
):
    """A joint goal from rest streams its first setpoint (its start) before the carriage check
    along its path; a target 30 mm inside the minimum spacing fails that check afterwards: the
    reply is the refusal it always was and no setpoint on the way there went out."""
    keys, arm, _, _ = hostile
    arm.set_mode("READY")
    if arm.setpoints:
        stop_motion(client, keys, arm)
    with arm.cond:
        start = arm.q.copy()  # the arm follows the setpoints: it stands where they ended
    target = start.copy()
    target[1] = target[0] + KIN.model.min_carriage_spacing_m - 0.03
    n = len(arm.setpoints)
    reply = goal_when_ready(client, keys, {"type": "joint", "joints": target.tolist()})
    assert reply["goal_id"] == "" and reply["reason"] == "carriage_constraints", reply
    assert reply["message"].startswith("joint goal: the carriages would be"), reply
    # Then a goal that moves joint4 alone: once its setpoints come, the refused one's are over.
    turn = start + [0, 0, 0, 0, 0, 0.05]
    assert goal(client, keys, {"type": "joint", "joints": turn.tolist()})["goal_id"]
    arm.wait(lambda: abs(arm.setpoints[-1][1].position[5] - start[5]) > 1e-3, 5, "joint4 turning")
    with arm.cond:
        after = np.array([sp.position for _, sp in arm.setpoints[n:]])
    # the carriages never left their start (at most a period into the refused goal's S-curve)
    assert np.abs(after[:, :2] - start[:2]).max() <= 1e-6
    assert (after[:, 1] - after[:, 0]).min() >= KIN.model.min_carriage_spacing_m
    stop_motion(client, keys, arm)


# ---------------------------------------------------------------------------- 14. whose mode
def test_a_strangers_mode_is_not_taken(hostile, client, router):
    """Regression (issue 19.14): a stranger's TELEOP on arm/mode let jogs move the arm while
    the supervisor said READY. Samples from any session but the supervisor's are dropped."""
    keys, arm, _, _ = hostile
    arm.set_mode("READY")
    stranger = zenoh.open(session_config(connect=[router], mode="client"))
    try:
        pub = stranger.declare_publisher(keys.mode, encoding=ENCODING)
        jog_pub = stranger.declare_publisher(keys.teleop_jog, encoding=ENCODING)
        n, q5 = len(arm.setpoints), arm.q[5]
        moved = lambda: any(abs(sp.position[5] - q5) > 1e-9 for _, sp in arm.setpoints[n:])  # noqa: E731
        for i in range(40):
            now = time.time_ns()
            teleop = ModeState(stamp_ns=now, mode="TELEOP", since_ns=now).to_bytes()
            pub.put(teleop)  # unsigned
            pub.put(teleop, source_info=zenoh.SourceInfo(pub.id, i + 1))  # signed: its own session
            jog_pub.put(
                TeleopJog(stamp_ns=now, frame="joint", velocity=[0, 0, 0, 0, 0, 0.5]).to_bytes()
            )
            time.sleep(0.02)  # a stranger's pace (20 ms), not a synchronization
        arm.wait(
            lambda: any(s["dropped"].get(keys.mode, 0) >= 40 for s in arm.stats),
            5,
            "the mode drops counted",
        )
        assert not moved(), "a stranger's TELEOP let a jog move joint4"
        assert any(f.code == "dropped_inputs" and keys.mode in f.message for f in arm.faults)
        # the supervisor's own TELEOP: the same jogs move the arm
        arm.set_mode("TELEOP")
        deadline = time.monotonic() + 5.0
        while not moved() and time.monotonic() < deadline:
            now = time.time_ns()
            jog_pub.put(
                TeleopJog(stamp_ns=now, frame="joint", velocity=[0, 0, 0, 0, 0, 0.5]).to_bytes()
            )
            time.sleep(0.02)
        assert moved(), "the supervisor's TELEOP did not let jogs through"
        arm.wait(lambda: not any(arm.setpoints[-1][1].velocity), 10, "the deadman's stop")
    finally:
        arm.set_mode("READY")
        stranger.close()


# ---------------------------------------------------------------------------- time sanity, garbage
def test_stamps_outside_the_window_and_garbage_are_dropped_counted_and_reported(hostile, client):
    keys, arm, proc, _ = hostile
    arm.set_mode("TELEOP")
    pub = client.declare_publisher(keys.teleop_jog, encoding=ENCODING)
    odom = client.declare_publisher(keys.base_odom, encoding=ENCODING)
    try:
        n, q2 = len(arm.setpoints), arm.q[2]
        now = time.time_ns()
        for ahead_s in (1.0, 60.0, 3600.0):
            pub.put(
                TeleopJog(
                    stamp_ns=now + int(ahead_s * 1e9), frame="joint", velocity=[0, 0, 0.5, 0, 0, 0]
                ).to_bytes()
            )
        pub.put(TeleopJog(stamp_ns=now, frame="joint", velocity=[0, 0, 1e308, 0, 0, 0]).to_bytes())
        odom.put(pack({"stamp_ns": now + 60 * 10**9, "x": 0.0, "vx": 0.2}))
        for garbage in (
            b"",
            b"\xff\xfe",
            b"\x93\x01\x02",
            pack([1, 2, 3]),
            pack({"stamp_ns": "x"}),
            b"{}" * 1000,
        ):
            pub.put(garbage)
            odom.put(garbage)
            arm.mode_pub.put(garbage, source_info=zenoh.SourceInfo(arm.mode_pub.id, 10**6))
        arm.wait(
            lambda: any(
                s["dropped"].get(keys.teleop_jog, 0) >= 10
                and s["dropped"].get(keys.base_odom, 0) >= 7
                for s in arm.stats
            ),
            5,
            "the drops counted in arm/trajectory/stats",
        )
        assert all(abs(sp.position[2] - q2) < 1e-9 for _, sp in arm.setpoints[n:]), (
            "a dropped jog moved joint1"
        )
        arm.wait(
            lambda: (
                any(f.code == "dropped_inputs" and keys.teleop_jog in f.message for f in arm.faults)
                and any(
                    f.code == "dropped_inputs" and keys.base_odom in f.message for f in arm.faults
                )
            ),
            5,
            "dropped_inputs warnings on arm/fault",
        )
        assert all(f.severity == "warning" for f in arm.faults if f.code == "dropped_inputs")
        assert proc.poll() is None
    finally:
        pub.undeclare()
        odom.undeclare()
        arm.set_mode("READY")
    q = arm.q.copy()
    reply = goal_when_ready(
        client, keys, {"type": "joint", "joints": (q + [0, 0, 0.05, 0, 0, 0]).tolist()}
    )
    assert reply["goal_id"], "a good goal after the garbage was not taken"
    arm.wait(lambda: abs(arm.q[2] - (q[2] + 0.05)) < 1e-6, 10, "the good goal's end")


# ---------------------------------------------------------------------------- issue 16.3: the world
def goal_once_world_is_taken(client, keys, world_pub, state: WorldState, request, wanted):
    """The world reaches the service on another path than the query: sent again, with the
    goal, until the reply shows it was taken (`wanted(reply)`)."""
    deadline = time.monotonic() + 10.0
    while True:
        world_pub.put(state.to_bytes())
        reply = goal_when_ready(client, keys, request)
        if wanted(reply) or time.monotonic() > deadline:
            return reply


def test_goals_are_checked_against_the_world_on_arm_world_state(hostile, client):
    """A crate on arm/world/state where the tool is: a goal from there is refused with
    `collision` naming the tool's body and the crate; the world without it lets the same goal
    go. (Before the first world arrives the small joint4 turn is simply taken.) Last of the
    module's tests on `hostile`: the empty world it leaves stays in force there."""
    keys, arm, _, _ = hostile
    arm.set_mode("READY")
    if arm.setpoints:
        stop_motion(client, keys, arm)
    with arm.cond:
        start = arm.q.copy()
    p = tuple(float(v) for v in KIN.fk(start)[0][0])
    box = BoxObstacle(id="crate", shape="box", center=p, size=(0.04, 0.04, 0.04))
    request = {"type": "joint", "joints": (start + [0, 0, 0, 0, 0, 0.02]).tolist()}
    world_pub = client.declare_publisher(f"{keys.root}/world/state", encoding=ENCODING)
    try:
        now = time.time_ns()
        crate = WorldState(stamp_ns=now, version=1, obstacles=(box,))
        reply = goal_once_world_is_taken(
            client, keys, world_pub, crate, request, lambda r: r["reason"] == "collision"
        )
        assert reply["goal_id"] == "" and reply["reason"] == "collision", reply
        assert "obstacle 'crate'" in reply["message"], reply
        empty = WorldState(stamp_ns=now, version=2, obstacles=())
        reply = goal_once_world_is_taken(
            client, keys, world_pub, empty, request, lambda r: bool(r["goal_id"])
        )
        assert reply["goal_id"], reply
    finally:
        world_pub.undeclare()
    stop_motion(client, keys, arm)


def test_a_world_change_during_a_goal_aborts_it_and_a_pose_inside_is_warned_of(hostile, client):
    """Issue 16: an obstacle put ahead on arm/world/state while a joint goal streams is found by
    the re-check off the stream's owner: the goal ends aborted with `collision` and the arm
    stops short of it; a world with a box on the arm's pose warns on arm/fault (a warning, no
    fault). After the world test above (its empty world is version 2)."""
    keys, arm, _, _ = hostile
    arm.set_mode("READY")
    if arm.setpoints:
        stop_motion(client, keys, arm)
    with arm.cond:
        start = arm.q.copy()
    far = start + [0.2, 0.2, 0, 0, 0, 0]
    statuses: list[dict] = []
    seen = threading.Condition()

    def on_status(sample):
        with seen:
            statuses.append(unpack(sample.payload.to_bytes()))
            seen.notify_all()

    sub = client.declare_subscriber(keys.motion_status, on_status)
    world_pub = client.declare_publisher(f"{keys.root}/world/state", encoding=ENCODING)
    try:
        reply = goal_when_ready(
            client, keys, {"type": "joint", "joints": far.tolist(), "speed_scale": 0.3}
        )
        assert reply["goal_id"], reply
        center = tuple(float(v) for v in KIN.fk(start + 0.8 * (far - start))[0][0])
        ahead = BoxObstacle(id="crate", shape="box", center=center, size=(0.04, 0.04, 0.04))
        world_pub.put(
            WorldState(stamp_ns=time.time_ns(), version=10, obstacles=(ahead,)).to_bytes()
        )

        def ended():
            return [
                m for m in statuses if m["goal_id"] == reply["goal_id"] and m["state"] != "active"
            ]

        with seen:
            assert seen.wait_for(ended, 10.0), statuses[-3:]
            final = ended()[-1]
        assert final["state"] == "aborted" and final["reason"].startswith("collision: "), final
        assert "obstacle 'crate'" in final["reason"], final
        arm.wait(lambda: not any(arm.setpoints[-1][1].velocity), 10, "the arm at rest")
        with arm.cond:
            stopped = arm.q.copy()
        assert stopped[0] < start[0] + 0.8 * 0.2  # short of the crate
        box = BoxObstacle(
            id="on_it", shape="box", center=tuple(KIN.fk(stopped)[0][0]), size=(0.04,) * 3
        )
        world_pub.put(WorldState(stamp_ns=time.time_ns(), version=11, obstacles=(box,)).to_bytes())

        def warned():
            return [
                f for f in arm.faults if f.code == "pose_in_collision" and "'on_it'" in f.message
            ]

        arm.wait(warned, 10, "the pose_in_collision warning")
        assert warned()[0].severity == "warning", warned()
        world_pub.put(WorldState(stamp_ns=time.time_ns(), version=12, obstacles=()).to_bytes())
    finally:
        world_pub.undeclare()
        sub.undeclare()


def test_a_reach_goal_over_zenoh_replies_with_its_plan_and_arrives(hostile, client):
    """Issue 16 item 4: a reach goal is planned off the owner and streamed; its reply carries
    the plan (the contract's solution, ducked, clearance, duration); no route is `no_path`."""
    keys, arm, _, _ = hostile
    arm.set_mode("READY")
    if arm.setpoints:
        stop_motion(client, keys, arm)
    with arm.cond:
        start = arm.q.copy()
    target = KIN.fk(start)[0][0] + [0.05, 0.0, 0.0]
    request = {"type": "reach", "position": target.tolist(), "pitch": 0.3, "approach": 0.02}
    reply = goal_when_ready(client, keys, request)
    assert reply["goal_id"], reply
    plan = reply["plan"]
    assert set(plan) == {"solution", "ducked", "clearance", "duration"}, plan
    assert plan["duration"] == reply["duration"] and plan["ducked"] is False
    arm.wait(lambda: np.allclose(arm.q, plan["solution"], atol=1e-9), 20, "the arm at the solution")
    np.testing.assert_allclose(KIN.fk(np.array(plan["solution"]))[0][0], target, atol=1e-6)
    refused = goal(client, keys, {"type": "reach", "position": [0.6, 0.2, 1.4], "pitch": 0.0})
    assert refused["goal_id"] == "" and refused["reason"] == "no_path", refused


# ---------------------------------------------------------------------------- 18. armctl move
def test_armctl_move_notices_at_once_that_the_trajectory_died(router, client, tmp_path):
    """Regression (issue 19.18): `armctl move` waited the goal's duration + 10 s when the
    trajectory service died; it now ends when the service's liveliness token goes."""
    keys = Keys("dying/arm")
    arm = ScriptedArm(client, keys)
    proc, _ = start_trajectory(router, keys.root, tmp_path)
    try:
        wait_alive(client, keys.alive("trajectory"), proc=proc)
        target = Q_MID + [0, 0, 1.0, 0, 0, 0]
        human = [f"{v * 1000:.4f}" for v in target[:2]] + [
            f"{np.degrees(v):.5f}" for v in target[2:]
        ]
        move = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "armctl",
                "move",
                "joint",
                *human,
                "--speed-scale",
                "0.05",
                "--root",
                keys.root,
                "-e",
                router,
            ],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )
        line = move.stdout.readline()
        assert "accepted" in line, line + move.stderr.read()
        proc.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        out, err = move.communicate(timeout=30)
        waited = time.monotonic() - killed
        assert waited < 3.0, f"armctl move waited {waited:.1f} s after the trajectory died"
        assert move.returncode != 0 and "trajectory" in err, (move.returncode, out, err)
    finally:
        stop_process(proc)
        arm.close()
