"""The trajectory service: arm/motion/goal and arm/motion/cancel queryables, setpoints on
arm/cmd/joints at the bridge's rate, arm/motion/status; inputs arm/state/joints, arm/mode,
arm/base/odom, arm/teleop/jog and arm/world/state. The planning and the stream live in the
pure Executor.

One owner (issue 13): the stream's thread (stream.py) owns the executor and every publisher.
Zenoh callbacks only decode and post events to its inbox; it handles them between ticks, at
once. arm/state/joints (500 Hz) is not posted: the callback leaves the newest payload in a
one-slot mailbox, which the owner decodes only when it uses it. Goals whose check is long
(linear, reorient, duck, reach: IK at every cycle; joint goals once a world was received: the
world check) are planned by a worker thread, off the owner:
their prepare and commit run on the owner (`common.actor.call`), the plan between (handover.py).
Cancels and stop goals void goals sent before them that are still being planned."""

from __future__ import annotations

import logging
import queue
import threading
import time
from functools import partial

import zenoh

from common.actor import Inbox, call
from common.errors import MessageError
from common.inputs import DropCounter
from common.keys import Keys
from common.messages import (
    ENCODING,
    BaseOdom,
    JointState,
    MotionCancel,
    MotionGoal,
    TeleopJog,
    TrajectoryLog,
    pack,
)
from common.service import Parts, ServiceContext, answer
from hybrid_arm.collision.checker import ArmChecker
from hybrid_arm.collision.messages import WorldState
from hybrid_arm.collision.world import load_collision_geometry
from hybrid_arm.kinematics.core import ArmKinematics
from services.trajectory.config import load_trajectory_config
from services.trajectory.events import (
    CancelArrived,
    GoalArrived,
    InputArrived,
    LatestPayload,
    Publishers,
)
from services.trajectory.executor import Executor, Provisional
from services.trajectory.mode_source import ModeSource
from services.trajectory.recheck_thread import Rechecker
from services.trajectory.stream import StreamOwner

log = logging.getLogger("trajectory")
NAME = "trajectory"
MAX_QUEUED_GOALS = 8  # goals waiting for the planner; more are answered busy
PLAN_ATTEMPTS = 3  # a plan made stale by the stream is prepared again, further ahead
STATS_PERIOD_S = 1.0
INBOX_SIZE = 1024  # events waiting for the owner; more are dropped (inputs) or busy (queries)
OWNER_TIMEOUT_S = 5.0  # the planner's wait for the owner to run its prepare or commit


class BusyError(MessageError):
    code = "busy"


def add_arguments(parser) -> None:
    parser.add_argument(
        "--trajectory-config",
        metavar="FILE.toml",
        help="overrides of services/trajectory/trajectory.toml (or $TRAJECTORY_CONFIG)",
    )


class TrajectoryService:
    """The Zenoh side of one Executor: callbacks that post events, the owner's handlers (the
    only code that touches the executor or publishes) and the planner's thread."""

    def __init__(self, executor: Executor, pubs: Publishers):
        self.executor, self.pubs = executor, pubs
        config = executor.config
        self.inbox: Inbox = Inbox(INBOX_SIZE)
        self.joint_states = LatestPayload()
        self.owner = StreamOwner(
            config.period_s, self.inbox, self.cycle, self.handle, config.realtime_priority
        )
        self.plans: queue.Queue = queue.Queue(MAX_QUEUED_GOALS)
        self._worker = threading.Thread(
            target=self._plan_goals, name="trajectory-planner", daemon=True
        )
        self.rechecker = Rechecker(executor, self.inbox, self._post_recheck)
        self._next_stats = time.monotonic() + STATS_PERIOD_S
        self.planned = 0
        # goal callback -> its first setpoint's put, since the last stats
        self.first_setpoint_ns: list[int] = []

    def on_ready(self) -> None:
        self._worker.start()
        self.rechecker.start()

    def close(self) -> None:
        self.plans.put(None)
        self._worker.join(timeout=5.0)
        self.rechecker.close()

    # ------------------------------------------------------------------ Zenoh callbacks
    def on_joint_state(self, sample: zenoh.Sample) -> None:
        """500 Hz: the newest payload kept (decoded by the owner when it uses it)."""
        self.joint_states.put(sample.payload.to_bytes(), time.time_ns())

    def subscriber(self, key: str, message_type, handle, accept=None):
        """Decoded and validated here, acted on by the owner; bad ones dropped and counted.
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
            if not self.inbox.post(InputArrived(handle, message, time.time_ns())):
                drops.drop(key, f"the stream's inbox is full ({INBOX_SIZE} events)")

        return on_sample

    def on_goal_query(self, query: zenoh.Query) -> None:
        """A bad request is answered here (it needs no state), every other goal by the owner."""
        arrived_ns = time.perf_counter_ns()
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            goal = MotionGoal.from_bytes(payload) if payload else None
        except MessageError:
            goal = None
        if goal is None:
            answer(query, MotionGoal.from_bytes)  # raises: the error, naming the field
        elif not self.inbox.post(GoalArrived(query, goal, arrived_ns)):
            answer(query, self._busy)

    def on_cancel_query(self, query: zenoh.Query) -> None:
        if not self.inbox.post(CancelArrived(query)):
            answer(query, self._busy)

    def _busy(self, payload: bytes) -> bytes:
        raise BusyError("goal", "the trajectory service is too busy to take it now; try again")

    # ------------------------------------------------------------------ the owner
    def handle(self, event) -> None:
        if isinstance(event, InputArrived):
            self._take_joint_state()  # a jog may start a motion from the measured joints
            event.handle(event.message, event.at_ns)
            self._post_recheck()  # a new world: the rest of the motion, off the owner
        elif isinstance(event, GoalArrived):
            self._on_goal(event)
        elif isinstance(event, CancelArrived):
            answer(event.query, self._cancel)
            event.query.drop()

    def cycle(self, now_ns: int) -> None:
        if self.executor.motion is not None:  # idle: nothing reads the joint state
            self._take_joint_state()
        self._flush(self.executor.tick(now_ns))
        if time.monotonic() >= self._next_stats:
            self._next_stats += STATS_PERIOD_S
            self.executor.drops.flush()
            self._publish_stats(now_ns)

    def _take_joint_state(self) -> None:
        latest = self.joint_states.take()
        if latest is None:
            return
        payload, at_ns = latest
        try:
            self.executor.on_joint_state(JointState.from_bytes(payload), at_ns)
        except MessageError as exc:
            self.executor.drops.drop(self.executor.inputs.keys.state_joints, str(exc))

    def _flush(self, setpoint) -> None:
        if setpoint is not None:
            self.pubs.cmd.put(setpoint.to_bytes())
        for status in self.executor.drain_statuses():
            self.pubs.status.put(status.to_bytes())
        for fault in self.executor.drain_faults():
            if self.pubs.fault is not None:
                self.pubs.fault.put(fault.to_bytes())

    def _post_recheck(self) -> None:
        ticket = self.executor.take_recheck()
        if ticket is not None:
            self.rechecker.post(ticket)

    def _publish_stats(self, now_ns: int) -> None:
        if self.pubs.stats is not None:
            spans, self.first_setpoint_ns = self.first_setpoint_ns, []
            self.pubs.stats.put(
                pack(
                    {
                        "stamp_ns": now_ns,
                        "dropped": self.executor.drops.snapshot(),
                        "goals_waiting": self.plans.qsize(),
                        "goals_planned": self.planned,
                        "first_setpoint_us": [round(ns / 1e3, 1) for ns in spans],
                    }
                )
            )

    def _log(self, event: str, request: dict, reply: dict, now_ns: int) -> None:
        if self.pubs.log is not None:
            self.pubs.log.put(
                TrajectoryLog(stamp_ns=now_ns, event=event, request=request, reply=reply).to_bytes()
            )

    def _on_goal(self, event: GoalArrived) -> None:
        """Stop goals, and cheap goals with none waiting for the planner, now; the rest in turn."""
        query, goal = event.query, event.goal
        cheap = not self.executor.off_owner(goal)  # joint goals too, once a world came
        if goal.type == "stop" or (cheap and self.plans.unfinished_tasks == 0):
            answer(query, lambda payload: self._submit(goal, event.arrived_ns))
            query.drop()  # the final reply goes now, not when the object is collected
            return
        try:  # a cancel after this voids it
            self.plans.put_nowait((query, goal, self.executor.cancels, event.arrived_ns))
        except queue.Full:
            answer(query, self._busy)
            query.drop()

    def _submit(self, goal: MotionGoal, arrived_ns: int) -> bytes:
        """A goal planned on the owner. Its first setpoint goes out first, before the reply and
        the log; a joint goal from rest streams it (its start, where the arm is) even before the
        sampled check along its path, which may still refuse it (executor.start_goal)."""
        self._take_joint_state()
        now = time.time_ns()
        started = self.executor.start_goal(goal, now)
        if isinstance(started, Provisional):
            self._first_setpoint(self.executor.tick(now), arrived_ns)
            reply = self.executor.finish_goal(started)
        else:
            reply = started
            if reply.accepted:
                self._first_setpoint(self.executor.tick(now), arrived_ns)
        self._log("goal", goal.to_dict(), reply.to_dict(), now)
        self._flush(None)
        return reply.to_bytes()

    def _first_setpoint(self, setpoint, arrived_ns: int) -> None:
        if setpoint is not None:
            self.pubs.cmd.put(setpoint.to_bytes())
            self.first_setpoint_ns.append(time.perf_counter_ns() - arrived_ns)

    def _cancel(self, payload: bytes) -> bytes:
        request = MotionCancel.from_bytes(payload)
        now = time.time_ns()
        reply = self.executor.cancel(request, now)
        self._log("cancel", request.to_dict(), reply.to_dict(), now)
        self._flush(None)
        return reply.to_bytes()

    # ------------------------------------------------------------------ the planner's thread
    def _plan_goals(self) -> None:
        while True:
            item = self.plans.get()
            if item is None:
                return
            self._answer_planned(*item)
            del item  # the query's last reference: its final reply goes now
            self.planned += 1
            self.plans.task_done()

    def _answer_planned(
        self, query: zenoh.Query, goal: MotionGoal, cancels: int, arrived_ns: int
    ) -> None:
        try:
            answer(query, lambda payload: self._planned_goal(goal, cancels, arrived_ns))
            query.drop()
        except Exception as exc:  # a reply that cannot go (the querier left): the next goal can
            log.warning("could not answer a %s goal: %s: %s", goal.type, type(exc).__name__, exc)

    def _planned_goal(self, goal: MotionGoal, cancels: int, arrived_ns: int) -> bytes:
        """Prepare on the owner, plan here, commit on the owner; prepared again (further
        ahead) when the stream made the plan stale meanwhile."""
        ex = self.executor
        handover_ns = int(ex.config.planning_handover_s * 1e9)
        for _ in range(PLAN_ATTEMPTS):
            # partial, not a lambda: the owner runs them with this attempt's values, bound now
            ticket = self._on_owner(partial(self._prepare, goal, handover_ns, cancels))
            started = time.monotonic()
            planned = ex.plan_ticket(ticket)
            took_ns = int((time.monotonic() - started) * 1e9)
            reply = self._on_owner(partial(self._commit, goal, ticket, planned, arrived_ns))
            if reply is not None:
                return reply
            handover_ns = max(2 * handover_ns, 3 * took_ns)
            log.info(
                "a %s goal's plan went stale (%.0f ms); planning it again", goal.type, took_ns / 1e6
            )
        raise BusyError(
            "goal", "the arm's motion kept changing while the goal was planned; send it again"
        )

    def _on_owner(self, fn):
        try:
            return call(self.inbox, fn, OWNER_TIMEOUT_S)
        except TimeoutError:
            raise BusyError(
                "goal", f"the stream did not take the goal within {OWNER_TIMEOUT_S:g} s"
            ) from None

    def _prepare(self, goal: MotionGoal, handover_ns: int, cancels: int):
        self._take_joint_state()
        return self.executor.prepare(goal, time.time_ns(), handover_ns, cancels)

    def _commit(self, goal: MotionGoal, ticket, planned, arrived_ns: int) -> bytes | None:
        self._take_joint_state()
        now = time.time_ns()
        reply = self.executor.commit(ticket, planned, now)
        if reply is None:
            return None
        if reply.accepted:
            self._first_setpoint(self.executor.tick(now), arrived_ns)  # the first setpoint, now
        self._log("goal", goal.to_dict(), reply.to_dict(), now)
        self._flush(None)
        return reply.to_bytes()


def start(ctx: ServiceContext, parts: Parts) -> None:
    """The service's pieces, in order (common.service.Parts closes them last first: the
    queryables and subscriptions, then the planner (its last commit still served by the owner),
    then the owner, then the publishers)."""
    config = load_trajectory_config(ctx.args.trajectory_config)
    session, keys = ctx.session, ctx.keys
    fault_pub = parts.entity(session.declare_publisher(keys.fault, encoding=ENCODING))
    drops = DropCounter(NAME, lambda fault: fault_pub.put(fault.to_bytes()))
    checker = ArmChecker(ctx.model, load_collision_geometry(ctx.model, ctx.args.arm_config))
    executor = Executor(ArmKinematics(ctx.model), config, drops, keys, checker)
    pubs = Publishers(
        cmd=parts.entity(
            session.declare_publisher(
                keys.cmd_joints, encoding=ENCODING, express=True, priority=zenoh.Priority.REAL_TIME
            )
        ),
        status=parts.entity(session.declare_publisher(keys.motion_status, encoding=ENCODING)),
        log=parts.entity(session.declare_publisher(keys.log_trajectory, encoding=ENCODING)),
        stats=parts.entity(session.declare_publisher(stats_key(keys), encoding=ENCODING)),
        fault=fault_pub,
    )
    service = TrajectoryService(executor, pubs)
    source = ModeSource(session, keys, config.supervisor_check_source)
    if config.supervisor_check_source:
        source.probe()  # before the mode subscription: the supervisor's first arm/mode is not lost
    log.info(
        "streaming at %g Hz, %g ms ahead; supervisor %s",
        config.rate_hz,
        config.lead_s * 1e3,
        "required" if config.supervisor_required else "not required (supervisor.required = false)",
    )
    sub, world = service.subscriber, world_state_key(keys)
    for part in (service.owner, service, source):
        parts.part(part)
    for entity in (
        session.declare_subscriber(keys.state_joints, service.on_joint_state),
        session.declare_subscriber(
            keys.mode, sub(keys.mode, *source.subscription(executor.on_mode))
        ),
        session.declare_subscriber(keys.base_odom, sub(keys.base_odom, BaseOdom, executor.on_odom)),
        session.declare_subscriber(
            keys.teleop_jog, sub(keys.teleop_jog, TeleopJog, executor.on_jog)
        ),
        session.declare_subscriber(world, sub(world, WorldState, executor.on_world)),
        session.declare_queryable(keys.motion_goal, service.on_goal_query),
        session.declare_queryable(keys.motion_cancel, service.on_cancel_query),
    ):
        parts.entity(entity)


def world_state_key(keys: Keys) -> str:
    """`arm/world/state` (the world service's, docs/world.md): goals are checked against it."""
    return f"{keys.root}/world/state"


def stats_key(keys: Keys) -> str:
    """`arm/trajectory/stats` (ours): the service's input drops and planner queue, 1 Hz."""
    return f"{keys.root}/trajectory/stats"
