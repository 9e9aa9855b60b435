"""The trajectory service: arm/motion/goal and arm/motion/cancel queryables, setpoints on
arm/cmd/joints at the bridge's rate, arm/motion/status; inputs arm/state/joints, arm/mode,
arm/base/odom and arm/teleop/jog. The planning and the stream live in the pure Executor."""
from __future__ import annotations

import logging
import threading
import time

import zenoh

from common.errors import MessageError
from common.messages import ENCODING, BaseOdom, ModeState, MotionCancel, MotionGoal, TeleopJog, TrajectoryLog
from common.service import ServiceContext, answer
from services.kinematics.core import ArmKinematics
from services.trajectory.config import load_trajectory_config
from services.trajectory.executor import Executor
from services.trajectory.stream import StreamLoop

log = logging.getLogger("trajectory")
NAME = "trajectory"


def add_arguments(parser) -> None:
    parser.add_argument("--trajectory-config", metavar="FILE.toml",
                        help="overrides of services/trajectory/trajectory.toml (or $TRAJECTORY_CONFIG)")


class TrajectoryNode:
    """The executor behind one lock, and its publishers."""

    def __init__(self, executor: Executor, cmd_pub, status_pub, log_pub=None):
        self.executor, self.cmd_pub, self.status_pub = executor, cmd_pub, status_pub
        self.log_pub = log_pub        # arm/log/trajectory: what a replay of this service needs
        self.lock = threading.Lock()
        self._warned = 0.0

    def _flush(self, setpoint) -> None:
        if setpoint is not None:
            self.cmd_pub.put(setpoint.to_bytes())
        for status in self.executor.drain_statuses():
            self.status_pub.put(status.to_bytes())

    def cycle(self, now_ns: int) -> None:
        with self.lock:
            self._flush(self.executor.tick(now_ns))

    def goal(self, payload: bytes) -> bytes:
        goal = MotionGoal.from_bytes(payload)
        with self.lock:
            now = time.time_ns()
            reply = self.executor.submit(goal, now)
            self._log("goal", goal.to_dict(), reply.to_dict(), now)
            self._flush(self.executor.tick(now) if reply.accepted else None)   # the first setpoint, now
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

    def raw_subscriber(self, handle):
        def on_sample(sample: zenoh.Sample) -> None:
            with self.lock:
                handle(sample.payload.to_bytes(), time.time_ns())
        return on_sample

    def subscriber(self, message_type, handle):
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = message_type.from_bytes(sample.payload.to_bytes())
            except MessageError as exc:
                now = time.monotonic()
                if now - self._warned > 1.0:
                    self._warned = now
                    log.warning("dropping a bad %s: %s", sample.key_expr, exc)
                return
            with self.lock:
                handle(message, time.time_ns())
        return on_sample


def start(ctx: ServiceContext) -> list:
    config = load_trajectory_config(ctx.args.trajectory_config)
    executor = Executor(ArmKinematics(ctx.model), config)
    session, keys = ctx.session, ctx.keys
    cmd_pub = session.declare_publisher(keys.cmd_joints, encoding=ENCODING, express=True,
                                        priority=zenoh.Priority.REAL_TIME)
    status_pub = session.declare_publisher(keys.motion_status, encoding=ENCODING)
    log_pub = session.declare_publisher(keys.log_trajectory, encoding=ENCODING)
    node = TrajectoryNode(executor, cmd_pub, status_pub, log_pub)
    log.info("streaming at %g Hz, %g ms ahead; supervisor %s", config.rate_hz, config.lead_s * 1e3,
             "required" if config.supervisor_required else "not required (supervisor.required = false)")
    handles = [
        cmd_pub, status_pub, log_pub,
        session.declare_subscriber(keys.state_joints, node.raw_subscriber(executor.on_joint_state_payload)),
        session.declare_subscriber(keys.mode, node.subscriber(ModeState, executor.on_mode)),
        session.declare_subscriber(keys.base_odom, node.subscriber(BaseOdom, executor.on_odom)),
        session.declare_subscriber(keys.teleop_jog, node.subscriber(TeleopJog, executor.on_jog)),
        session.declare_queryable(keys.motion_goal, lambda q: answer(q, node.goal)),
        session.declare_queryable(keys.motion_cancel, lambda q: answer(q, node.cancel)),
    ]
    return handles + [StreamLoop(config.period_s, node.cycle, config.realtime_priority).start()]
