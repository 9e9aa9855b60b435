"""The world service: the queryable `arm/world` (get, put, remove, replace; every reply the
whole world with its version) and the publication `arm/world/state` on every change and at
1 Hz (contract, issue 16).

One owner thread (common.actor.Actor) holds the world; Zenoh's callbacks only decode a request
and post it. A request that does not decode is answered `bad_request` at once; one that does
not apply to the world (an unknown id, too many obstacles) is answered by the owner. Either
way the world stays as it was: a World is immutable and replaced whole only when a change is
valid.
"""

from __future__ import annotations

import logging
import os
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

import zenoh

from common.actor import Actor
from common.errors import MessageError
from common.messages import ENCODING, now_ns
from common.service import ServiceContext, own, payload_of, reply_error
from common.world_messages import WorldRequest, WorldState
from hybrid_arm.collision.world import World, load_world_file

log = logging.getLogger("world")
NAME = "world"
STATE_PERIOD_S = 1.0
INBOX_SIZE = 256
WORLD_ENV = "ARM_WORLD"  # the world file when --world is not given (compose sets it)


def add_arguments(parser) -> None:
    parser.add_argument(
        "--world",
        metavar="FILE.toml",
        default=os.environ.get(WORLD_ENV) or None,
        help="obstacles to start with (a world file, e.g. config/world.toml); default "
        f"${WORLD_ENV}, else none (an empty world)",
    )
    parser.add_argument(
        "--state-period",
        type=float,
        default=STATE_PERIOD_S,
        metavar="S",
        help=f"arm/world/state at least this often (default {STATE_PERIOD_S:g} s)",
    )


@dataclass(frozen=True)
class RequestArrived:
    request: WorldRequest
    query: Any  # the zenoh.Query to answer


class WorldService:
    """The Service (common.service): the world, its queryable and its publication."""

    def __init__(self, world: World, state_period_s: float = STATE_PERIOD_S):
        if not state_period_s > 0:
            raise ValueError("state_period_s: must be > 0")
        self.world = world
        self.actor: Actor = Actor(
            NAME,
            self._handle,
            maxsize=INBOX_SIZE,
            on_idle=self.publish,
            idle_s=state_period_s,
            on_start=self.publish,
        )
        self._stack = ExitStack()

    @classmethod
    def build(cls, ctx: ServiceContext) -> WorldService:
        world = load_world_file(ctx.args.world) if ctx.args.world else World()
        log.info("world version %d: %s", world.version, ", ".join(world.ids()) or "no obstacles")
        return cls(world, ctx.args.state_period)

    def declare(self, session: zenoh.Session, keys) -> None:
        self.state_pub = own(
            self._stack, session.declare_publisher(keys.world_state, encoding=ENCODING)
        )
        own(self._stack, session.declare_queryable(keys.world, self.on_query))

    def on_ready(self) -> None:
        self.actor.start()  # publishes the first state at once

    def close(self) -> None:
        self.actor.close()
        self._stack.close()

    # ------------------------------------------------------------ Zenoh's threads
    def on_query(self, query: zenoh.Query) -> None:
        try:
            request = WorldRequest.from_bytes(payload_of(query))
        except MessageError as exc:
            reply_error(query, exc.code, str(exc))
            return
        if not self.actor.post(RequestArrived(request, query)):
            reply_error(query, "busy", "the world service is behind its requests; try again")

    # ------------------------------------------------------------ the owner thread
    def _handle(self, event: RequestArrived) -> None:
        try:
            world = self.world.apply(event.request)
        except MessageError as exc:
            reply_error(event.query, exc.code, str(exc))
            return
        except Exception as exc:  # a bug: the client still gets an answer, the world stays
            log.exception("applying %s", event.request.op)
            reply_error(event.query, "internal", f"{type(exc).__name__}: {exc}")
            return
        if world is not self.world:
            self.world = world
            log.info(
                "world version %d (%s): %s",
                world.version,
                event.request.op,
                ", ".join(world.ids()) or "no obstacles",
            )
            self.publish()
            self.actor.defer_idle()
        event.query.reply(event.query.key_expr, world.reply().to_bytes(), encoding=ENCODING)

    def publish(self) -> None:
        state = WorldState(
            stamp_ns=now_ns(), version=self.world.version, obstacles=self.world.obstacles
        )
        self.state_pub.put(state.to_bytes(), encoding=ENCODING)
