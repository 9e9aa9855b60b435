"""Arm's mode requests: enable, home, teleop, ..., and waiting for arm/mode.

A part of `Arm` (hybrid_arm/client/arm.py), which holds the session, the latest samples and
the query helper these methods use.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from common.keys import Keys
from common.messages import ModeReply, ModeRequest, ModeState
from hybrid_arm.client import errors
from hybrid_arm.client.types import _argument

HOMING_TIMEOUT_S = 180.0


class Modes:
    """The supervisor's mode requests and arm/mode, for `Arm`."""

    keys: Keys
    timeout_s: float
    _changed: threading.Condition
    _latest: dict[str, tuple[bytes, float]]
    _query: Callable[..., Any]
    _wait_latest: Callable[[str, float | None], tuple[bytes, float]]

    def request_mode(self, request: str, timeout_s: float | None = None) -> str:
        """Any mode request by name; the mode the supervisor answers.

        HOMING for `home`: see home().
        """
        return self._mode_request(
            _argument(lambda: ModeRequest(request=request)).request, timeout_s
        )

    def _mode_request(self, request: str, timeout_s: float | None) -> str:
        reply = self._query(
            self.keys.mode_request,
            ModeRequest(request=request).to_dict(),
            timeout_s if timeout_s is not None else max(self.timeout_s, 10.0),
        )
        return ModeReply.from_dict(reply).mode

    def enable(self, timeout_s: float | None = None) -> str:
        return self._mode_request("enable", timeout_s)

    def disable(self, timeout_s: float | None = None) -> str:
        return self._mode_request("disable", timeout_s)

    def home(self, timeout_s: float = HOMING_TIMEOUT_S) -> str:
        """Home every axis; blocks until the supervisor leaves HOMING. Raises NotReady naming the
        reason when homing ends in another mode than READY (a fault)."""
        deadline = time.monotonic() + timeout_s
        mode = self._mode_request("home", timeout_s)
        while mode == "HOMING":
            state = self._next_mode(deadline)
            mode = state.mode
        if mode != "READY":
            raise errors.NotReady(f"homing ended in {mode}: {self.mode.reason}")
        return mode

    def teleop(self, timeout_s: float | None = None) -> str:
        return self._mode_request("teleop", timeout_s)

    def ready(self, timeout_s: float | None = None) -> str:
        return self._mode_request("ready", timeout_s)

    def reset(self, timeout_s: float | None = None) -> str:
        return self._mode_request("reset", timeout_s)

    def estop(self, timeout_s: float | None = None) -> str:
        return self._mode_request("estop", timeout_s)

    def release(self, timeout_s: float | None = None) -> str:
        return self._mode_request("release", timeout_s)

    def _next_mode(self, deadline: float) -> ModeState:
        """The next arm/mode published after this call (each is published on change)."""
        with self._changed:
            before = self._latest.get(self.keys.mode)
            while self._latest.get(self.keys.mode) is before:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError("no change of arm/mode in time")
                self._changed.wait(left)
            return ModeState.from_bytes(self._latest[self.keys.mode][0])

    def wait_mode(
        self, predicate: Callable[[ModeState], bool], timeout_s: float | None = None
    ) -> ModeState:
        """The first arm/mode (the latest, or one to come) for which `predicate` holds."""
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        state = self.mode
        while not predicate(state):
            state = self._next_mode(deadline)
        return state

    @property
    def mode(self) -> ModeState:
        """The supervisor's latest arm/mode (published on change and at 1 Hz)."""
        return ModeState.from_bytes(self._wait_latest(self.keys.mode, self.timeout_s)[0])
