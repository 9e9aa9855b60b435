"""The thread that re-checks the rest of the active motion when the world changes (issue 16),
off the stream's owner: a check along a long path takes tens of milliseconds, more than the
stream's lead allows on the owner. The owner posts the executor's ticket here; the newest
ticket wins (one for an older world is moot); the outcome is applied on the owner
(`common.actor.call`), which aborts and stops the arm when the rest collides."""

from __future__ import annotations

import logging
import threading
import time
from functools import partial

from common.actor import Inbox, call
from services.trajectory.world_check import Recheck

log = logging.getLogger("trajectory")
OWNER_TIMEOUT_S = 5.0


class Rechecker:
    def __init__(self, executor, inbox: Inbox, on_applied=None):
        self.executor, self.inbox, self.on_applied = executor, inbox, on_applied
        self._ticket: Recheck | None = None
        self._wake = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="trajectory-recheck", daemon=True)
        self.checks = 0  # rechecks run so far

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        with self._wake:
            self._closed = True
            self._wake.notify()
        self._thread.join(timeout=5.0)

    def post(self, ticket: Recheck) -> None:
        """From the owner: check this ticket next (replacing one not started yet)."""
        with self._wake:
            self._ticket = ticket
            self._wake.notify()

    def _take(self) -> Recheck | None:
        with self._wake:
            while self._ticket is None and not self._closed:
                self._wake.wait()
            ticket, self._ticket = self._ticket, None
            return ticket

    def _run(self) -> None:
        while True:
            ticket = self._take()
            if ticket is None:
                return
            try:
                problem = self.executor.run_recheck(ticket)
                call(self.inbox, partial(self._apply, ticket, problem), OWNER_TIMEOUT_S)
            except Exception:  # the next world's check must still run
                log.exception("re-checking the motion against the world failed")
            self.checks += 1

    def _apply(self, ticket, problem) -> None:
        self.executor.apply_recheck(ticket, problem, time.time_ns())
        if self.on_applied is not None:
            self.on_applied()
