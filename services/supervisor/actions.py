"""The supervisor's actions on the hardware side: drive commands to the bridge over
`arm/cmd/**` and the cancel of a goal, each a query through common.query, run in a thread of
their own (never on the supervisor's owner thread: an ESTOP must not wait behind homing)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import zenoh

from common.errors import ArmError, ServiceUnavailable
from common.query import query as ask
from services.supervisor.config import SupervisorConfig
from services.supervisor.machine import (
    CANCEL_GOAL,
    DISABLE,
    ENABLE,
    FAULT_RESET,
    HOME,
    QUICK_STOP,
)

log = logging.getLogger("supervisor")
#: Best-effort actions: their failure does not fail the request (no goal, no trajectory).
BEST_EFFORT = (CANCEL_GOAL,)
RETRY_S = 0.05


class DriveActions:
    """The machine's actions as queries; `mode()` is the supervisor's mode now (read without a
    lock: a str, replaced whole by the owner)."""

    def __init__(
        self, session: zenoh.Session, keys, config: SupervisorConfig, mode: Callable[[], str]
    ):
        self.session, self.keys, self.config, self.mode = session, keys, config, mode

    def call(self, action: str) -> None:
        """One action; raises RemoteError or ServiceUnavailable when it fails."""
        key, timeout = {
            ENABLE: (self.keys.cmd("enable"), self.config.command_timeout_s),
            DISABLE: (self.keys.cmd("disable"), self.config.command_timeout_s),
            QUICK_STOP: (self.keys.cmd("quick_stop"), self.config.command_timeout_s),
            FAULT_RESET: (self.keys.cmd("fault_reset"), self.config.command_timeout_s),
            HOME: (self.keys.cmd("home"), self.config.homing_timeout_s),
            CANCEL_GOAL: (self.keys.motion_cancel, self.config.command_timeout_s),
        }[action]
        ask(self.session, key, {}, timeout)

    def call_retrying(self, action: str) -> None:
        """The stop of a FAULT or ESTOP is worth insisting on: "nothing answered" at once (the
        session reconnecting after a stall or a lost link) is retried until command_timeout_s,
        while the mode is still the one it stops for (never after a reset, into a new enable)."""
        deadline = time.monotonic() + self.config.command_timeout_s
        while True:
            try:
                return self.call(action)
            except ServiceUnavailable:
                late = time.monotonic() + RETRY_S >= deadline
                if late or self.mode() not in ("FAULT", "ESTOP"):
                    raise
                time.sleep(RETRY_S)

    def run(self, actions: tuple[str, ...]) -> str:
        """Carry out `actions` in order; the first failure of a required one ends them: what
        failed ("" when none did)."""
        for action in actions:
            try:
                self.call_retrying(action) if action == QUICK_STOP else self.call(action)
            except ArmError as exc:  # refused, nothing answered, an undecodable reply
                if action in BEST_EFFORT:
                    log.info("%s: %s (ignored)", action, exc)
                    continue
                log.warning("%s failed: %s", action, exc)
                return f"{action}: {exc}"
        return ""
