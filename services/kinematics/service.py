"""The kinematics service: queryables arm/ik and arm/fk, and arm/state/tool from arm/state/joints."""
from __future__ import annotations

import gc
import logging
import time

import zenoh

from common.errors import MessageError
from common.messages import ENCODING
from common.service import ServiceContext, answer
from services.kinematics.handlers import KinematicsHandlers

log = logging.getLogger("kinematics")
NAME = "kinematics"


TOOL_RATE_HZ = 100.0     # arm/state/tool at most this often: the bridge's 500 Hz FK cost a third of a core


def add_arguments(parser) -> None:
    parser.add_argument("--tool-rate", type=float, default=TOOL_RATE_HZ, metavar="HZ",
                        help=f"most arm/state/tool per second (default {TOOL_RATE_HZ:g}; 0: every joint state)")


class _ToolPublisher:
    """Publishes arm/state/tool from arm/state/joints, at most `rate_hz` (the newest state when
    due, so it is never stale by more than one bridge cycle); bad states are logged, at most 1/s."""

    def __init__(self, handlers: KinematicsHandlers, publisher: zenoh.Publisher, rate_hz: float):
        self.handlers, self.publisher = handlers, publisher
        self.period_s = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self._next = 0.0
        self._last_warning = 0.0

    def __call__(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = max(self._next + self.period_s, now)
        try:
            self.publisher.put(self.handlers.tool_state(sample.payload.to_bytes()), encoding=ENCODING)
        except MessageError as exc:
            now = time.monotonic()
            if now - self._last_warning > 1.0:
                self._last_warning = now
                log.warning("dropping a bad %s: %s", sample.key_expr, exc)


def start(ctx: ServiceContext) -> list:
    # A 10k-pose batch makes ~10^5 short-lived objects and no reference cycles: collecting
    # less often saves ~10% of its time.
    gc.set_threshold(50_000, 20, 20)
    handlers = KinematicsHandlers(ctx.model)
    session, keys = ctx.session, ctx.keys
    tool_pub = session.declare_publisher(keys.state_tool, encoding=ENCODING)
    return [
        session.declare_queryable(keys.ik, lambda q: answer(q, handlers.ik)),
        session.declare_queryable(keys.fk, lambda q: answer(q, handlers.fk)),
        tool_pub,
        session.declare_subscriber(keys.state_joints, _ToolPublisher(handlers, tool_pub,
                                                                     getattr(ctx.args, "tool_rate", TOOL_RATE_HZ))),
    ]
