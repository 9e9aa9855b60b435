"""The supervisor watching itself: its own stalls and its own link to the router.

A supervisor that did not run for longer than its session's lease (SIGSTOP, a starved host)
comes back to a router that dropped its session: on resuming it sees every required service's
token go away and come back within a few milliseconds (measured: 2 s SIGSTOP, the losses and
the returns 1-3 ms after SIGCONT). Those losses are its own, not the services'; the service
asks `own_cause()` before blaming a service (docs/supervisor.md, "Its own stalls").
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh

from common.session import LEASE_MS

log = logging.getLogger("supervisor")

TICK_S = 0.05
#: A gap in the ticks this long counts as a stall: 3/4 of the lease, the shortest stall after
#: which the other side may have heard nothing for a whole lease (keep-alives every lease/4).
#: Shorter hiccups are common on a loaded machine and cost no session: ignored.
STALL_S = 0.75 * LEASE_MS / 1000.0
#: Token losses this soon after a stall or a closed link are taken as consequences of it
#: (measured: 1-3 ms after SIGCONT); short, so a genuine loss soon after is still blamed right.
GRACE_S = 0.5


class StallWatch:
    """Ticks every TICK_S on the monotonic clock in a thread of its own; a gap longer than
    stall_s is a stall of the whole process (the ticker is the cheapest thread there is)."""

    def __init__(
        self,
        stall_s: float = STALL_S,
        grace_s: float = GRACE_S,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.stall_s, self.grace_s, self.clock = stall_s, grace_s, clock
        self.last_tick = clock()
        self.last_stall = (0.0, float("-inf"))  # (length s, when it ended)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="supervisor-ticker", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def _run(self) -> None:
        while not self._stop.wait(TICK_S):
            self.tick()

    def tick(self) -> None:
        now = self.clock()
        gap = now - self.last_tick
        if gap > self.stall_s:
            self.last_stall = (gap, now)
            log.warning("the supervisor did not run for %.2f s", gap)
        self.last_tick = now

    def recent(self) -> float:
        """The length of a stall going on now (the ticker not yet resumed) or ended within
        grace_s, else 0."""
        now = self.clock()
        gap = now - self.last_tick
        if gap > self.stall_s:
            return gap
        length, ended = self.last_stall
        return length if now - ended <= self.grace_s else 0.0


class LinkWatch:
    """The session's transports to routers, from Zenoh's transport events: whether the
    supervisor's own link is down now or closed within grace_s. The events can come after the
    token losses they cause (measured: a router closing, the losses 2 ms before the event), so
    `routers()` (the session's routers now) is asked too; it is already empty then."""

    def __init__(
        self,
        grace_s: float = GRACE_S,
        clock: Callable[[], float] = time.monotonic,
        routers: Callable[[], int] | None = None,
        on_closed: Callable[[float], None] | None = None,
    ):
        self.grace_s, self.clock, self.count_routers = grace_s, clock, routers
        self.on_closed = on_closed  # called (from the callback) with the time of a close
        self.routers: set[str] = set()
        self.closed_at = float("-inf")
        self.seen_router = False
        self._lock = threading.Lock()

    def on_event(self, event) -> None:
        """A Zenoh TransportEvent (callback: no Zenoh calls here)."""
        if str(event.transport.whatami) != "router":
            return
        zid = str(event.transport.zid)
        up = event.kind == zenoh.SampleKind.PUT
        with self._lock:
            if up:
                self.routers.add(zid)
                self.seen_router = True
            else:
                self.routers.discard(zid)
                self.closed_at = self.clock()
        log.info("link to router %s %s", zid[:8], "up" if up else "CLOSED")
        if not up and self.on_closed is not None:
            self.on_closed(self.closed_at)

    def recent_loss(self) -> bool:
        """Call from the worker, not from a Zenoh callback (it may ask the session)."""
        with self._lock:
            if not self.seen_router:  # a peer without routers: nothing to lose
                return False
            if not self.routers or self.clock() - self.closed_at <= self.grace_s:
                return True
        return self.count_routers is not None and self.count_routers() == 0


LINK_LOST = (
    "link_lost",
    "the supervisor's own link to the router closed; the services' tokens went with it",
)


def own_cause(stall: StallWatch, link: LinkWatch) -> tuple[str, str] | None:
    """(fault code, detail) when a token loss now is the supervisor's own doing, else None."""
    stalled_s = stall.recent()
    if stalled_s:
        return (
            "supervisor_stalled",
            f"the supervisor did not run for {stalled_s:.2f} s (session lease "
            f"{LEASE_MS / 1000:g} s) and lost its session; the services' tokens went with it",
        )
    if link.recent_loss():
        return LINK_LOST
    return None
