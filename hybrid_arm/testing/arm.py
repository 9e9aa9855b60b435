"""Bringing the simulated arm back after a fault, through the supervisor (`recover`) or straight
at the bridge (`recover_bridge`), as an operator would: wait for what must be there, reset,
enable, and see six OPERATION ENABLED drives on arm/state/joints."""

from __future__ import annotations

import logging
import time

import zenoh

from common.errors import RemoteError, ServiceUnavailable
from common.keys import Keys
from common.messages import JointState, ModeState
from hybrid_arm.client.arm import query
from hybrid_arm.testing.watcher import Watcher

log = logging.getLogger(__name__)

OPERATION_ENABLED = "OPERATION ENABLED"  # the CiA 402 state's name on arm/state/joints
REQUEST_TIMEOUT_S = 15.0
ENABLE_RETRY_S = 5.0
#: Joint states between two tries of a refused fault_reset (its cause may persist a few cycles).
CYCLES_BETWEEN_RESETS = 25


def drives_enabled(state: JointState | dict | None) -> bool:
    """All six drives OPERATION ENABLED in a joint state (a JointState or its decoded dict)."""
    if state is None:
        return False
    drives = state["drive_state"] if isinstance(state, dict) else state.drive_state
    return list(drives) == [OPERATION_ENABLED] * 6


def mode_request(
    session: zenoh.Session, keys: Keys, request: str, timeout_s: float = REQUEST_TIMEOUT_S
) -> str:
    """A mode request to the supervisor: the mode it answers with (RemoteError when refused)."""
    return query(session, keys.mode_request, {"request": request}, timeout_s)["mode"]


def _try(session: zenoh.Session, keys: Keys, request: str, notes: list[str]) -> str | None:
    try:
        return mode_request(session, keys, request)
    except (RemoteError, ServiceUnavailable) as exc:
        notes.append(f"mode {request}: {exc}")
        log.warning(notes[-1])
        return None


def recover(
    session: zenoh.Session,
    keys: Keys | None = None,
    *,
    reset: bool = True,
    wait_services: bool = True,
    timeout_s: float = 60.0,
    retry_s: float = ENABLE_RETRY_S,
    notes: list[str] | None = None,
) -> float:
    """Through the supervisor: wait until arm/mode names no missing service (`armctl up`
    restarts a killed one), `reset`, then `enable` (again every `retry_s`, after a reset when
    the supervisor is in FAULT) until six OPERATION ENABLED drives show on arm/state/joints.
    Refusals go to `notes`. Returns the seconds it took; TimeoutError after `timeout_s`."""
    keys = keys or Keys()
    notes = notes if notes is not None else []
    t0 = time.monotonic()
    with Watcher(
        session, (keys.mode, ModeState.from_bytes), (keys.state_joints, JointState.from_bytes)
    ) as w:
        try:  # whether the drives are enabled already
            w.wait(
                lambda w: w.latest(keys.state_joints) is not None,
                min(2.0, timeout_s),
                "a joint state",
            )
        except AssertionError:
            pass  # no bridge yet: asked below all the same
        if wait_services:
            w.wait(
                lambda w: (m := w.latest(keys.mode)) is not None and not m.missing,
                timeout_s,
                "every required service alive (arm/mode)",
            )
        if reset:
            _try(session, keys, "reset", notes)
        while not drives_enabled(w.latest(keys.state_joints)):
            if _try(session, keys, "enable", notes) is None and "FAULT" in notes[-1]:
                _try(session, keys, "reset", notes)
            left = timeout_s - (time.monotonic() - t0)
            if left <= 0:
                raise TimeoutError(
                    f"drives not OPERATION ENABLED within {timeout_s:g} s: "
                    f"{w.describe()}; refusals: {notes[-3:]}"
                )
            try:
                w.wait(
                    lambda w: drives_enabled(w.latest(keys.state_joints)),
                    min(retry_s, left),
                    "six OPERATION ENABLED drives",
                )
            except AssertionError:
                continue  # ask again
    return time.monotonic() - t0


def _wait_cycles(w: Watcher, key: str, cycles: int, timeout_s: float) -> None:
    after = w.count(key) + cycles
    w.wait(lambda w: w.count(key) > after, timeout_s, f"{cycles} more {key}")


def recover_bridge(
    session: zenoh.Session, keys: Keys | None = None, *, attempts: int = 3, timeout_s: float = 10.0
) -> list[str]:
    """Straight at the bridge (no supervisor): fault_reset, then enable. A reset is refused while
    its cause persists (a heartbeat not heard again yet), so it is tried again after a few
    cycles, `attempts` times in all. Returns the drive states enable answered with."""
    keys = keys or Keys()
    with Watcher(session, keys.state_joints) as w:
        for attempt in range(attempts):
            try:
                query(session, keys.cmd("fault_reset"), {}, timeout_s)
                break
            except RemoteError:
                if attempt == attempts - 1:
                    raise
                _wait_cycles(w, keys.state_joints, CYCLES_BETWEEN_RESETS, timeout_s)
    return query(session, keys.cmd("enable"), {}, timeout_s)["drive_state"]
