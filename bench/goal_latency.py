"""Issue 18.1: a goal's first setpoint, in the trajectory process and end to end.

`python -m bench.goal_latency [--goals N] [--linear N] [--json FILE]`. One run, one router:
- the router (`armctl router`), the trajectory service, a scripted arm (joint states at 100 Hz
  at the newest setpoint, drives enabled) and an echo queryable, each its own process on
  loopback (supervisor.required = false: no mode to fake);
- this process is the client: joint goals from rest alternating between two poses (joint1 by
  0.2 rad), each after ECHO_PER_GOAL echo round trips on the same router (the transport's
  baseline, interleaved), then a few linear goals (planned on the service's planner thread).

Numbers, median and p99:
- in process: the service's own span, query callback -> the first setpoint's put
  (`first_setpoint_us` in arm/<root>/trajectory/stats);
- end to end: query sent -> the first new arm/cmd/joints at this client, against the echo
  (query -> reply) and a "put echo" (query -> a sample it puts before replying, at this client:
  the same pattern as a goal's first setpoint, with no work);
  targets: in-process p99 <= 1 ms, end to end p99 <= echo p99 + 1 ms;
- where the time goes in the executor, in this process (no network): `submit` then `tick`
  (everything checked before the first setpoint, the old path) against `start_goal` then `tick`
  (the first setpoint after the cheap checks), per phase.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from bench._util import console, setup_logging
from common.config import load_arm_model
from common.keys import Keys
from common.messages import (
    ENCODING,
    OPERATION_ENABLED,
    JointCommand,
    JointState,
    MotionGoal,
    pack,
    unpack,
)
from common.session import session_config
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.testing.stack import (
    REPO,
    endpoint,
    free_port,
    raise_priority,
    start_module,
    stop_process,
    wait_alive,
)

ROOT = "bench/latency/arm"
ECHO_KEY = "bench/latency/echo"
PUT_ECHO_KEY = "bench/latency/put_echo"  # puts the payload on PUT_ECHO_KEY/out, then replies
ECHO_PER_GOAL = 5
Q_A = np.array([0.3, 0.6, 0.3, -0.5, 1.2, 0.1])
Q_B = Q_A + [0, 0, 0.2, 0, 0, 0]
IDLE_S = 0.25  # no setpoint for this long: the stream's tail is over, the arm at rest
REPLY_TIMEOUT_S = 10.0
ANSWER_WAIT_S = 3.0  # no reply by then: the query was not routed (counted, sent again)
CONFIG = "[supervisor]\nrequired = false\ncheck_source = false\n"


# ---------------------------------------------------------------------------- helper processes
def run_arm(ep: str) -> None:
    """The scripted arm: joint states at 100 Hz at the newest setpoint, every drive enabled."""
    keys = Keys(ROOT)
    session = zenoh.open(session_config(connect=[ep], mode="client"))
    q = [Q_A.tolist()]

    def follow(sample: zenoh.Sample) -> None:
        q[0] = list(JointCommand.from_bytes(sample.payload.to_bytes()).position)

    sub = session.declare_subscriber(keys.cmd_joints, follow)  # kept: a dropped one may go
    pub = session.declare_publisher(keys.state_joints, encoding=ENCODING)
    cycle = 0
    while True:
        pub.put(
            JointState(
                stamp_ns=time.time_ns(),
                cycle=cycle,
                position=q[0],
                velocity=[0.0] * 6,
                effort=[0.0] * 6,
                drive_state=[OPERATION_ENABLED] * 6,
            ).to_bytes()
        )
        cycle += 1
        time.sleep(0.01)  # a 100 Hz source, not a synchronization
        assert sub is not None


def run_echo(ep: str) -> None:
    session = zenoh.open(session_config(connect=[ep], mode="client"))
    out = session.declare_publisher(
        f"{PUT_ECHO_KEY}/out", encoding=ENCODING, express=True, priority=zenoh.Priority.REAL_TIME
    )  # as arm/cmd/joints

    def on_query(query: zenoh.Query) -> None:
        query.reply(
            query.key_expr, query.payload.to_bytes() if query.payload else b"", encoding=ENCODING
        )

    def on_put_query(query: zenoh.Query) -> None:
        out.put(query.payload.to_bytes() if query.payload else b"")
        on_query(query)

    handles = [
        out,
        session.declare_queryable(ECHO_KEY, on_query),
        session.declare_queryable(PUT_ECHO_KEY, on_put_query),
        session.liveliness().declare_token(f"{ECHO_KEY}/alive"),
    ]  # kept alive until killed
    threading.Event().wait()
    del handles


# ---------------------------------------------------------------------------- the client
class NotReady(RuntimeError):
    pass


class Client:
    def __init__(self, session: zenoh.Session):
        self.session, self.keys = session, Keys(ROOT)
        self.cond = threading.Condition()
        self.setpoints: list[tuple[int, int]] = []  # (perf_counter_ns at arrival, seq)
        self.spans_us: list[float] = []
        self.not_ready = 0  # goals sent again: the arm's state was late
        self.unanswered = 0  # queries that got no reply at all
        self.put_echoes: list[int] = []
        self.subs = [
            session.declare_subscriber(self.keys.cmd_joints, self._on_setpoint),
            session.declare_subscriber(f"{PUT_ECHO_KEY}/out", self._on_put_echo),
            session.declare_subscriber(f"{ROOT}/trajectory/stats", self._on_stats),
        ]

    def _on_setpoint(self, sample: zenoh.Sample) -> None:
        arrived = time.perf_counter_ns()
        seq = JointCommand.from_bytes(sample.payload.to_bytes()).seq
        with self.cond:
            self.setpoints.append((arrived, seq))
            self.cond.notify_all()

    def _on_put_echo(self, sample: zenoh.Sample) -> None:
        arrived = time.perf_counter_ns()
        with self.cond:
            self.put_echoes.append(arrived)
            self.cond.notify_all()

    def put_echo_ns(self, request: dict) -> int:
        """query sent -> the sample the echo put before its reply, at this client."""
        with self.cond:
            n = len(self.put_echoes)
        try:
            t0, _, _ = self.ask(PUT_ECHO_KEY, request)
        except TimeoutError:
            self.unanswered += 1
            return self.put_echo_ns(request)
        self.wait(lambda: len(self.put_echoes) > n, 5.0, "the put echo's sample")
        return self.put_echoes[n] - t0

    def _on_stats(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.spans_us += unpack(sample.payload.to_bytes()).get("first_setpoint_us", [])
            self.cond.notify_all()

    def wait(self, predicate, timeout_s: float, what: str) -> None:
        with self.cond:
            if not self.cond.wait_for(predicate, timeout_s):
                raise TimeoutError(f"no {what} within {timeout_s} s")

    def ask(self, key: str, request: dict) -> tuple[int, dict, int]:
        """(sent, reply, its arrival), perf_counter_ns. The reply comes to a callback while this
        thread waits on a condition: a blocking get here held this process's other callbacks
        (the setpoint's arrival) back until the reply came."""
        box: list = []

        def on_reply(reply: zenoh.Reply) -> None:
            arrived = time.perf_counter_ns()
            with self.cond:
                box.append((arrived, reply))
                self.cond.notify_all()

        sent = time.perf_counter_ns()
        self.session.get(key, on_reply, payload=pack(request), timeout=REPLY_TIMEOUT_S)
        self.wait(lambda: box, ANSWER_WAIT_S, f"reply on {key}")
        arrived, reply = box[0]
        if reply.ok is None:
            err = unpack(reply.err.payload.to_bytes())
            raise (NotReady if err.get("error") == "not_ready" else RuntimeError)(f"{key}: {err}")
        return sent, unpack(reply.ok.payload.to_bytes()), arrived

    def echo_ns(self, request: dict) -> int:
        try:
            sent, _, arrived = self.ask(ECHO_KEY, request)
        except TimeoutError:  # no reply at all (seen rarely under load): counted, asked again
            self.unanswered += 1
            return self.echo_ns(request)
        return arrived - sent

    def wait_idle(self) -> None:
        """Until no setpoint came for IDLE_S (polled on the arrivals, which are the events)."""
        while True:
            with self.cond:
                last = self.setpoints[-1][0] if self.setpoints else 0
            quiet_s = (time.perf_counter_ns() - last) / 1e9
            if quiet_s >= IDLE_S:
                return
            with self.cond:
                self.cond.wait(IDLE_S - quiet_s)

    def goal_ns(self, request: dict) -> tuple[int, dict]:
        """(query sent -> first new setpoint here, the reply)."""
        with self.cond:
            last_seq = self.setpoints[-1][1] if self.setpoints else -1
            n = len(self.setpoints)
        try:
            t0, reply, _ = self.ask(self.keys.motion_goal, request)
        except NotReady:
            self.not_ready += 1  # the scripted arm starved past state_timeout_s: again
            time.sleep(0.02)
            return self.goal_ns(request)
        except TimeoutError:  # no reply at all: not routed (a session's link went and came
            self.unanswered += 1  # back under load, its lease is short): sent again
            return self.goal_ns(request)
        if not reply.get("goal_id"):
            raise RuntimeError(f"goal refused: {reply}")
        self.wait(
            lambda: any(seq > last_seq for _, seq in self.setpoints[n:]), 5.0, "first setpoint"
        )
        with self.cond:
            first = next(t for t, seq in self.setpoints[n:] if seq > last_seq)
        return first - t0, reply


def pct(x) -> dict:
    a = np.asarray(x, float)
    if not len(a):
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    return {
        "p50": float(np.median(a)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "n": len(a),
    }


def end_to_end(n_joint: int, n_linear: int) -> dict:
    ep = endpoint(free_port())
    work = Path(tempfile.mkdtemp(prefix="goal-latency-"))
    (work / "trajectory.toml").write_text(CONFIG)
    raise_priority()  # as `armctl up` runs the stack; every process started here inherits it
    me = [sys.executable, "-m", "bench.goal_latency", "--endpoint", ep, "--role"]
    procs = [_start([sys.executable, "-m", "armctl", "router", "-l", ep], work / "router.log")]
    try:
        wait_for_port(ep, 10.0)
        procs += [
            start_module(
                "services.trajectory",
                ep,
                "--root",
                ROOT,
                "--trajectory-config",
                str(work / "trajectory.toml"),
                log_path=work / "trajectory.log",
            ),
            _start([*me, "arm"], work / "arm.log"),
            _start([*me, "echo"], work / "echo.log"),
        ]
        session = zenoh.open(session_config(connect=[ep], mode="client"))
        try:
            wait_alive(session, Keys(ROOT).alive("trajectory"), proc=procs[1])
            wait_alive(session, f"{ECHO_KEY}/alive", proc=procs[3])
            return _measure(Client(session), n_joint, n_linear)
        finally:
            session.close()
    finally:
        for proc in reversed(procs):
            stop_process(proc)


def wait_for_port(ep: str, timeout_s: float) -> None:
    """Until the router accepts TCP connections on `ep` (tcp/host:port)."""
    host, port = ep.removeprefix("tcp/").rsplit(":", 1)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection((host, int(port)), timeout=0.5).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no router on {ep} within {timeout_s} s") from None
            time.sleep(0.05)  # a refused connect returns at once: pace the retries


def _start(cmd: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(cmd, cwd=REPO, stdout=open(log, "wb"), stderr=subprocess.STDOUT)  # noqa: SIM115


def _measure(client: Client, n_joint: int, n_linear: int) -> dict:
    kin = ArmKinematics(load_arm_model())
    echo, put_echo, joint, linear = [], [], [], []
    _warm_up(client)
    client.not_ready = client.unanswered = 0
    for k in range(n_joint + n_linear):
        client.wait_idle()
        if k < n_joint:
            request = {"type": "joint", "joints": (Q_B if k % 2 == 0 else Q_A).tolist()}
        else:
            here = Q_A if (n_joint % 2 == 0) else Q_B
            point = kin.fk(here)[0][0] + ([0, 0, -0.03] if (k - n_joint) % 2 == 0 else [0, 0, 0])
            request = {"type": "linear", "position": point.tolist()}
        echo += [client.echo_ns(request) for _ in range(ECHO_PER_GOAL)]
        put_echo += [client.put_echo_ns(request) for _ in range(ECHO_PER_GOAL)]
        took, _ = client.goal_ns(request)
        (joint if k < n_joint else linear).append(took)
    n_spans = n_joint + n_linear
    try:  # the stats come at 1 Hz
        client.wait(
            lambda: len(client.spans_us) >= n_spans + 1, 3.0, "the service's spans in its stats"
        )
    except TimeoutError:
        console.print(f"only {len(client.spans_us)} spans from the service for {n_spans + 1} goals")
    spans = np.array(client.spans_us[1 : n_spans + 1])  # the warm-up's first
    out = {
        "echo_ms": pct(np.array(echo) / 1e6),
        "put_echo_ms": pct(np.array(put_echo) / 1e6),
        "joint_e2e_ms": pct(np.array(joint) / 1e6),
        "joint_in_process_ms": pct(spans[:n_joint] / 1e3),
    }
    if n_linear:
        out["linear_e2e_ms"] = pct(np.array(linear) / 1e6)
        out["linear_in_process_ms"] = pct(spans[n_joint:] / 1e3)
    out["joint_e2e_minus_echo_p99_ms"] = out["joint_e2e_ms"]["p99"] - out["echo_ms"]["p99"]
    out["joint_e2e_minus_echo_p50_ms"] = out["joint_e2e_ms"]["p50"] - out["echo_ms"]["p50"]
    out["in_process_spans"] = len(client.spans_us) - 1
    out["goals_sent_again_not_ready"] = client.not_ready
    out["queries_unanswered"] = client.unanswered
    return out


def _warm_up(client: Client) -> None:
    """Each query answered once (a queryable may be routed a moment after its session's token
    is seen: asked again until it is), the goal's once the service has a joint state too."""
    for ask in (
        lambda: client.echo_ns({}),
        lambda: client.put_echo_ns({}),
        lambda: client.goal_ns({"type": "joint", "joints": Q_A.tolist()}),
    ):
        deadline = time.monotonic() + 10.0
        while True:
            try:
                ask()
                break
            except (TimeoutError, RuntimeError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)


# ---------------------------------------------------------------------------- in this process
def executor_phases(n: int) -> dict:
    """ms per phase, goal bytes -> first setpoint bytes, on the executor alone (no network):
    the old path (`submit`: every check first) against the new (`start_goal`: the cheap ones)."""
    from services.trajectory import profiles
    from services.trajectory.config import load_trajectory_config
    from services.trajectory.executor import Executor

    kin = ArmKinematics(load_arm_model())
    config = dataclasses.replace(load_trajectory_config(), supervisor_required=False)
    payloads = [MotionGoal(type="joint", joints=q.tolist()).to_bytes() for q in (Q_B, Q_A)]
    rows: dict[str, list[int]] = {
        k: []
        for k in (
            "decode",
            "submit",
            "start_goal",
            "tick_encode",
            "old_first",
            "new_first",
            "late_check",
            "ruckig",
        )
    }
    for k in range(2 * n):
        old = k % 2 == 0
        ex = Executor(kin, config)
        now = time.time_ns()
        ex.on_joint_state(_state(Q_A if (k // 2) % 2 == 0 else Q_B, now), now)
        payload = payloads[(k // 2) % 2]
        t0 = time.perf_counter_ns()
        goal = MotionGoal.from_bytes(payload)
        t1 = time.perf_counter_ns()
        started = ex.submit(goal, now) if old else ex.start_goal(goal, now)
        t2 = time.perf_counter_ns()
        ex.tick(now).to_bytes()
        t3 = time.perf_counter_ns()
        rows["decode"].append(t1 - t0)
        rows["submit" if old else "start_goal"].append(t2 - t1)
        rows["tick_encode"].append(t3 - t2)
        rows["old_first" if old else "new_first"].append(t3 - t0)
        if not old:
            ex.finish_goal(started)
            rows["late_check"].append(time.perf_counter_ns() - t3)
            t4 = time.perf_counter_ns()
            profiles.to_position(started.start, np.array(goal.joints), ex.limits.scaled(1.0))
            rows["ruckig"].append(time.perf_counter_ns() - t4)
    out = {k: pct(np.array(v) / 1e6) for k, v in rows.items()}
    out["first_ratio_p50"] = out["new_first"]["p50"] / out["old_first"]["p50"]
    return out


def _state(q, now: int) -> JointState:
    return JointState(
        stamp_ns=now,
        cycle=0,
        position=list(q),
        velocity=[0.0] * 6,
        effort=[0.0] * 6,
        drive_state=[OPERATION_ENABLED] * 6,
    )


def run(n_joint: int = 60, n_linear: int = 10, n_phases: int = 200) -> dict:
    result = {"phases_ms": executor_phases(n_phases), **end_to_end(n_joint, n_linear)}
    ok_in = result["joint_in_process_ms"]["p99"] <= 1.0
    ok_e2e = result["joint_e2e_minus_echo_p99_ms"] <= 1.0
    result["met"] = {"in_process_p99_1ms": ok_in, "e2e_p99_within_echo_plus_1ms": ok_e2e}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(
        prog="python -m bench.goal_latency", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--goals", type=int, default=60, help="joint goals (default 60)")
    parser.add_argument(
        "--linear", type=int, default=10, help="linear goals after them (default 10)"
    )
    parser.add_argument("--json", metavar="FILE", help="write the numbers to FILE")
    parser.add_argument("--role", choices=("arm", "echo"), help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "arm":
        return run_arm(args.endpoint)
    if args.role == "echo":
        return run_echo(args.endpoint)
    setup_logging()
    result = run(args.goals, args.linear)
    console.print_json(json.dumps(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
