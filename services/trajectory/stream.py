"""The stream's owner: the one thread that owns the executor. It ticks every period on an
absolute schedule (a late cycle does not delay the next ones) and, between ticks, handles the
events the Zenoh callbacks and the planner thread post to its `Inbox` (common/actor.py) as
they come: it waits with `take(timeout_s=time to the next tick)`, so a goal is handled at once,
not at the next tick. `Call` events are run here too (the planner's prepare and commit)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from common.actor import Call, Inbox, run_call
from common.realtime import request_fifo

log = logging.getLogger("trajectory")
RESYNC_PERIODS = 10  # this far behind (a paused process): the schedule restarts from now


class StreamOwner:
    def __init__(
        self,
        period_s: float,
        inbox: Inbox,
        cycle: Callable[[int], None],
        handle: Callable[[object], None],
        realtime_priority: int = 0,
    ):
        self.period_s, self.inbox, self.cycle, self.handle = period_s, inbox, cycle, handle
        self.realtime_priority = realtime_priority
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="trajectory-stream", daemon=True)
        self.late_cycles = 0

    def on_ready(self) -> None:
        """Started once the service's declarations are done (nothing is put before)."""
        self._thread.start()

    def close(self) -> None:
        self._stopping = True
        self.inbox.wakeup()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        request_fifo(self.realtime_priority, "the setpoint stream")
        next_at = time.monotonic()
        while not self._stopping:
            left = next_at - time.monotonic()
            if left > 0:
                event = self.inbox.take(left)
                if event is not None:
                    self._dispatch(event)
                continue
            self._guarded(self.cycle, time.time_ns())
            next_at += self.period_s
            behind = time.monotonic() - next_at
            if behind > 0:
                self.late_cycles += 1
                if behind > RESYNC_PERIODS * self.period_s:
                    next_at = time.monotonic()

    def _dispatch(self, event) -> None:
        if isinstance(event, Call):
            run_call(event)
        else:
            self._guarded(self.handle, event)

    @staticmethod
    def _guarded(fn: Callable, arg) -> None:
        try:
            fn(arg)
        except Exception:  # one bad cycle or event must not end the stream; it is logged
            log.exception("stream owner: %s failed", getattr(fn, "__name__", fn))
