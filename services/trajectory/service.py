"""The trajectory service: arm/motion/goal and arm/motion/cancel queryables, setpoints on
arm/cmd/joints at the bridge's rate, arm/motion/status; inputs arm/state/joints, arm/mode,
arm/base/odom and arm/teleop/jog. The planning and the stream live in the pure Executor.

No long work in a Zenoh callback or under the lock the 500 Hz paths take (issue 19.3):
goals are planned by a worker thread, off the lock (handover.py); arm/state/joints is stored
without the lock; cancels and stop goals are answered at once (they void goals sent before
them that are still being planned)."""
from __future__ import annotations

import logging
import queue
import threading
import time

import zenoh

from common.errors import MessageError
from common.inputs import DropCounter
from common.keys import Keys
from common.messages import ENCODING, BaseOdom, MotionCancel, MotionGoal, TeleopJog, TrajectoryLog, pack
from common.service import ServiceContext, answer
from hybrid_arm.kinematics.core import ArmKinematics
from services.trajectory.config import load_trajectory_config
from services.trajectory.executor import Executor
from services.trajectory.mode_source import ModeSource
from services.trajectory.stream import StreamLoop

log = logging.getLogger("trajectory")
NAME = "trajectory"
MAX_QUEUED_GOALS = 8          # goals waiting for the planner; more are answered busy
PLAN_ATTEMPTS = 3             # a plan made stale by the stream is prepared again, further ahead
STATS_PERIOD_S = 1.0


class BusyError(MessageError):
    code = "busy"


def add_arguments(parser) -> None:
    parser.add_argument("--trajectory-config", metavar="FILE.toml",
                        help="overrides of services/trajectory/trajectory.toml (or $TRAJECTORY_CONFIG)")


class TrajectoryNode:
    """The executor behind one lock, its publishers and the goal planner's thread."""

    def __init__(self, executor: Executor, cmd_pub, status_pub, log_pub=None, stats_pub=None):
        self.executor, self.cmd_pub, self.status_pub = executor, cmd_pub, status_pub
        self.log_pub = log_pub        # arm/log/trajectory: what a replay of this service needs
        self.stats_pub = stats_pub
        self.lock = threading.Lock()
        self.goals: queue.Queue = queue.Queue(MAX_QUEUED_GOALS)
        self._worker = threading.Thread(target=self._plan_goals, name="trajectory-planner", daemon=True)
        self._next_stats = time.monotonic() + STATS_PERIOD_S
        self._ready = False               # no stats put before the service's declarations are done
        self.planned = 0

    def on_ready(self) -> None:
        self._ready = True
        self._worker.start()

    def close(self) -> None:
        self.goals.put(None)
        self._worker.join(timeout=5.0)

    def _flush(self, setpoint) -> None:
        if setpoint is not None:
            self.cmd_pub.put(setpoint.to_bytes())
        for status in self.executor.drain_statuses():
            self.status_pub.put(status.to_bytes())

    def cycle(self, now_ns: int) -> None:
        with self.lock:
            self._flush(self.executor.tick(now_ns))
        if self._ready and time.monotonic() >= self._next_stats:
            self._next_stats += STATS_PERIOD_S
            self.executor.drops.flush()
            self._publish_stats(now_ns)

    def _publish_stats(self, now_ns: int) -> None:
        if self.stats_pub is not None:
            self.stats_pub.put(pack({"stamp_ns": now_ns, "dropped": self.executor.drops.snapshot(),
                                     "goals_waiting": self.goals.qsize(), "goals_planned": self.planned}))

    # ------------------------------------------------------------------ goals
    def on_goal_query(self, query: zenoh.Query) -> None:
        """Zenoh callback: bad requests and stop goals answered at once, the rest queued."""
        cancels = self.executor.cancels           # a cancel after this voids the goal
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            goal = MotionGoal.from_bytes(payload) if payload else None
        except MessageError:
            goal = None
        if goal is None or goal.type == "stop":
            answer(query, self.goal)              # the error, or the stop: cheap
            return
        try:
            self.goals.put_nowait((query, goal, cancels))
        except queue.Full:
            answer(query, self._busy)
            query.drop()

    def _busy(self, payload: bytes) -> bytes:
        raise BusyError("goal", f"{MAX_QUEUED_GOALS} goals are waiting to be planned; try again")

    def _plan_goals(self) -> None:
        while True:
            item = self.goals.get()
            if item is None:
                return
            query, goal, cancels = item
            del item
            try:
                answer(query, lambda payload: self.planned_goal(goal, cancels))
                query.drop()         # the final reply goes now, not when the object is collected
            except Exception as exc:     # a reply that cannot go (the querier left): the next goal still can
                log.warning("could not answer a %s goal: %s: %s", goal.type, type(exc).__name__, exc)
            del query
            self.planned += 1

    def planned_goal(self, goal: MotionGoal, cancels: int) -> bytes:
        """Prepare under the lock, plan without it, commit under it; prepared again (further
        ahead) when the stream made the plan stale meanwhile."""
        handover_ns = int(self.executor.config.planning_handover_s * 1e9)
        for _ in range(PLAN_ATTEMPTS):
            with self.lock:
                ticket = self.executor.prepare(goal, time.time_ns(), handover_ns, cancels)
            started = time.monotonic()
            planned = self.executor.plan_ticket(ticket)
            took_ns = int((time.monotonic() - started) * 1e9)
            with self.lock:
                now = time.time_ns()
                reply = self.executor.commit(ticket, planned, now)
                if reply is not None:
                    self._log("goal", goal.to_dict(), reply.to_dict(), now)
                    self._flush(self.executor.tick(now) if reply.accepted else None)   # the first setpoint, now
                    return reply.to_bytes()
            handover_ns = max(2 * handover_ns, 3 * took_ns)
            log.info("a %s goal's plan went stale (%.0f ms); planning it again", goal.type, took_ns / 1e6)
        raise BusyError("goal", "the arm's motion kept changing while the goal was planned; send it again")

    def goal(self, payload: bytes) -> bytes:
        """A goal planned whole under the lock: stop goals (cheap), and tests."""
        goal = MotionGoal.from_bytes(payload)
        with self.lock:
            now = time.time_ns()
            reply = self.executor.submit(goal, now)
            self._log("goal", goal.to_dict(), reply.to_dict(), now)
            self._flush(self.executor.tick(now) if reply.accepted else None)
        return reply.to_bytes()

    def cancel(self, payload: bytes) -> bytes:
        request = MotionCancel.from_bytes(payload)
        with self.lock:
            now = time.time_ns()
            reply = self.executor.cancel(request, now)
            self._log("cancel", request.to_dict(), reply.to_dict(), now)
            self._flush(None)
        return reply.to_bytes()

    def _log(self, event: str, request: dict, reply: dict, now_ns: int) -> None:
        if self.log_pub is not None:
            self.log_pub.put(TrajectoryLog(stamp_ns=now_ns, event=event, request=request, reply=reply).to_bytes())

    # ------------------------------------------------------------------ inputs
    def raw_subscriber(self, handle):
        """500 Hz: stored as it comes (one reference assignment), without the lock."""
        def on_sample(sample: zenoh.Sample) -> None:
            handle(sample.payload.to_bytes(), time.time_ns())
        return on_sample

    def subscriber(self, key: str, message_type, handle, accept=None):
        """Decoded and validated before anything acts on it; bad ones dropped and counted.
        `accept(sample)` may refuse a sample by its origin (a reason, or None to take it)."""
        drops = self.executor.drops

        def on_sample(sample: zenoh.Sample) -> None:
            problem = accept(sample) if accept is not None else None
            if problem:
                drops.drop(key, problem)
                return
            try:
                message = message_type.from_bytes(sample.payload.to_bytes())
            except MessageError as exc:
                drops.drop(key, str(exc))
                return
            with self.lock:
                handle(message, time.time_ns())
        return on_sample


def start(ctx: ServiceContext) -> list:
    config = load_trajectory_config(ctx.args.trajectory_config)
    session, keys = ctx.session, ctx.keys
    fault_pub = session.declare_publisher(keys.fault, encoding=ENCODING)
    drops = DropCounter(NAME, lambda fault: fault_pub.put(fault.to_bytes()))
    executor = Executor(ArmKinematics(ctx.model), config, drops, keys)
    cmd_pub = session.declare_publisher(keys.cmd_joints, encoding=ENCODING, express=True,
                                        priority=zenoh.Priority.REAL_TIME)
    status_pub = session.declare_publisher(keys.motion_status, encoding=ENCODING)
    log_pub = session.declare_publisher(keys.log_trajectory, encoding=ENCODING)
    stats_pub = session.declare_publisher(stats_key(keys), encoding=ENCODING)
    node = TrajectoryNode(executor, cmd_pub, status_pub, log_pub, stats_pub)
    source = ModeSource(session, keys, config.supervisor_check_source)
    if config.supervisor_check_source:
        source.probe()       # before the mode subscription: the supervisor's first arm/mode is not lost
    log.info("streaming at %g Hz, %g ms ahead; supervisor %s", config.rate_hz, config.lead_s * 1e3,
             "required" if config.supervisor_required else "not required (supervisor.required = false)")
    handles = [
        fault_pub, cmd_pub, status_pub, log_pub, stats_pub, node, source,
        session.declare_subscriber(keys.state_joints, node.raw_subscriber(executor.on_joint_state_payload)),
        session.declare_subscriber(keys.mode, node.subscriber(keys.mode, *source.subscription(executor.on_mode))),
        session.declare_subscriber(keys.base_odom, node.subscriber(keys.base_odom, BaseOdom, executor.on_odom)),
        session.declare_subscriber(keys.teleop_jog, node.subscriber(keys.teleop_jog, TeleopJog, executor.on_jog)),
        session.declare_queryable(keys.motion_goal, node.on_goal_query),
        session.declare_queryable(keys.motion_cancel, lambda q: answer(q, node.cancel)),
    ]
    return handles + [StreamLoop(config.period_s, node.cycle, config.realtime_priority).start()]


def stats_key(keys: Keys) -> str:
    """`arm/trajectory/stats` (ours): the service's input drops and planner queue, 1 Hz."""
    return f"{keys.root}/trajectory/stats"
