"""The supervisor service: the mode state machine (machine.py) on Zenoh.

Answers `arm/mode/request`, publishes `arm/mode` on every change and every mode_period_s, and
`arm/fault` (source "supervisor") when an event moves it to FAULT. Watches the liveliness
tokens of the required services, every `arm/fault`, the drives' states on `arm/state/joints`
and the trajectory's `arm/motion/status`. Drives the bridge through `arm/cmd/{enable, disable,
home, quick_stop, fault_reset}` and cancels goals on `arm/motion/cancel`.
"""
from __future__ import annotations

import argparse
import logging
import threading

import zenoh

from common.errors import InvalidTransitionError, MessageError, RemoteError, ServiceUnavailable
from common.messages import ENCODING, Fault, ModeRequest, ModeState, MotionStatus, ModeReply, now_ns, pack, unpack
from common.service import ServiceContext
from services.supervisor.config import SupervisorConfig, load_supervisor_config
from services.supervisor.machine import (CANCEL_GOAL, DISABLE, ENABLE, FAULT_RESET, HOME, QUICK_STOP, Change,
                                         InvalidTransition, ModeMachine, Pending)

log = logging.getLogger("supervisor")
NAME = "supervisor"
ENABLED = "OPERATION ENABLED"
#: Best-effort actions: their failure does not fail the request (no goal, no trajectory).
BEST_EFFORT = (CANCEL_GOAL,)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--supervisor-config", metavar="FILE.toml",
                        help="overrides of services/supervisor/supervisor.toml (or $SUPERVISOR_CONFIG)")


class Supervisor:
    """Glue between the pure machine and the network; every machine call holds `lock`."""

    def __init__(self, session: zenoh.Session, keys, config: SupervisorConfig):
        self.session, self.keys, self.config = session, keys, config
        self.machine = ModeMachine(since_ns=now_ns())
        self.lock = threading.Lock()
        self.all_enabled: bool | None = None
        self.mode_pub = session.declare_publisher(keys.mode, encoding=ENCODING)
        self.fault_pub = session.declare_publisher(keys.fault, encoding=ENCODING)
        self._published = threading.Event()
        self._closed = threading.Event()
        self.machine.missing = set(config.required_services)   # until their tokens are seen
        self._ticker = threading.Thread(target=self._tick, name="supervisor-mode", daemon=True)

    # ------------------------------------------------------------ publishing
    def publish_mode(self) -> None:
        m = self.machine
        self.mode_pub.put(ModeState(stamp_ns=now_ns(), mode=m.mode, since_ns=m.since_ns, reason=m.reason,
                                    missing=tuple(sorted(m.missing))).to_bytes(), encoding=ENCODING)
        self._published.set()

    def _tick(self) -> None:
        while not self._closed.is_set():
            self._published.clear()
            if not self._published.wait(self.config.mode_period_s) and not self._closed.is_set():
                with self.lock:
                    self.publish_mode()

    def _apply(self, change: Change | None, event: str = "") -> None:
        """Publish a change (lock held); run its actions in the background."""
        if change is None:
            return
        log.info("mode %s: %s", change.mode, change.reason)
        self.publish_mode()
        if event and change.mode == "FAULT" and change.actions:    # a new fault, not a failed reset
            self.fault_pub.put(Fault(stamp_ns=now_ns(), source=NAME, code=event, message=change.reason,
                                     severity="error").to_bytes(), encoding=ENCODING)
        if change.actions:
            threading.Thread(target=self._run_actions, args=(change.actions,), daemon=True).start()

    # ------------------------------------------------------------ actions on the hardware side
    def _call(self, action: str) -> None:
        """One action; raises RemoteError or ServiceUnavailable when it fails."""
        key, request, timeout = {
            ENABLE: (self.keys.cmd("enable"), {}, self.config.command_timeout_s),
            DISABLE: (self.keys.cmd("disable"), {}, self.config.command_timeout_s),
            QUICK_STOP: (self.keys.cmd("quick_stop"), {}, self.config.command_timeout_s),
            FAULT_RESET: (self.keys.cmd("fault_reset"), {}, self.config.command_timeout_s),
            HOME: (self.keys.cmd("home"), {}, self.config.homing_timeout_s),
            CANCEL_GOAL: (self.keys.motion_cancel, {}, self.config.command_timeout_s),
        }[action]
        for reply in self.session.get(key, payload=pack(request), encoding=ENCODING, timeout=timeout):
            if reply.ok is not None:
                return
            err = unpack(reply.err.payload.to_bytes())
            raise RemoteError(str(err.get("error", "?")), str(err.get("message", ""))) if isinstance(err, dict) \
                else RemoteError("internal", repr(err))
        raise ServiceUnavailable(f"nothing answered on {key} within {timeout:g} s")

    def _run_actions(self, actions: tuple[str, ...]) -> str:
        """Carry out `actions` in order; the first failure (of a required one) ends them."""
        for action in actions:
            try:
                self._call(action)
            except (RemoteError, ServiceUnavailable) as exc:
                if action in BEST_EFFORT:
                    log.info("%s: %s (ignored)", action, exc)
                    continue
                log.warning("%s failed: %s", action, exc)
                return f"{action}: {exc}"
        return ""

    # ------------------------------------------------------------ mode requests
    def on_request(self, query: zenoh.Query) -> None:
        """arm/mode/request. Requests with a mode of their own while they run (home) answer at
        once; the others answer when their actions are done."""
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if not payload:
                raise MessageError("payload", "empty; expected a msgpack map")
            request = ModeRequest.from_bytes(payload).request
            with self.lock:
                try:
                    pending = self.machine.request(request, now_ns())
                except InvalidTransition as exc:
                    raise InvalidTransitionError("request", str(exc).removeprefix("request: ")) from None
                if pending.transition.during:
                    self.publish_mode()
        except MessageError as exc:
            query.reply_err(pack({"error": exc.code, "message": str(exc)}), encoding=ENCODING)
            return
        log.info("request %s in %s: %s", request, pending.origin, ", ".join(pending.actions) or "no action")
        if pending.transition.during:
            query.reply(query.key_expr, ModeReply(mode=pending.transition.during).to_bytes(), encoding=ENCODING)
            query = None
        threading.Thread(target=self._carry_out, args=(pending, query), daemon=True).start()

    def _carry_out(self, pending: Pending, query: zenoh.Query | None) -> None:
        error = self._run_actions(pending.actions)
        with self.lock:
            self._apply(self.machine.finish(pending, error, now_ns()), event=f"{pending.request}_failed")
            mode = self.machine.mode
        if query is None:
            return
        if error and mode != pending.transition.target:
            query.reply_err(pack({"error": "internal", "message": f"request {pending.request}: {error}; "
                                  f"mode {mode}"}), encoding=ENCODING)
        else:
            query.reply(query.key_expr, ModeReply(mode=mode).to_bytes(), encoding=ENCODING)

    # ------------------------------------------------------------ events
    def on_alive(self, sample: zenoh.Sample) -> None:
        name = self.keys.service_of(str(sample.key_expr))
        if name not in self.config.required_services:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        log.info("service %s %s", name, "alive" if alive else "LOST")
        with self.lock:
            change = self.machine.on_service(name, alive, now_ns())
            self._apply(change, event="service_lost")
            if change is None:
                self.publish_mode()          # `missing` changed: say so at once

    def on_fault(self, sample: zenoh.Sample) -> None:
        try:
            fault = Fault.from_bytes(sample.payload.to_bytes())
        except MessageError as exc:
            log.warning("dropping a bad fault: %s", exc)
            return
        if fault.source == NAME:
            return
        with self.lock:
            self._apply(self.machine.on_fault(fault.source, fault.code, fault.message, fault.severity, now_ns()))

    def on_state(self, sample: zenoh.Sample) -> None:
        try:
            states = unpack(sample.payload.to_bytes())["drive_state"]
            all_enabled = all(s == ENABLED for s in states)
        except (MessageError, KeyError, TypeError):
            return
        if all_enabled == self.all_enabled:
            return                               # the common case at 500 Hz: nothing changed
        self.all_enabled = all_enabled
        summary = ", ".join(sorted(set(states)))
        with self.lock:
            self._apply(self.machine.on_drives(all_enabled, summary, now_ns()), event="drives_disabled")

    def on_status(self, sample: zenoh.Sample) -> None:
        try:
            status = MotionStatus.from_bytes(sample.payload.to_bytes())
        except MessageError:
            return
        with self.lock:
            self._apply(self.machine.on_goal(status.goal_id, status.type, status.state, now_ns()))

    def start(self) -> list:
        keys, session = self.keys, self.session
        handles = [
            self.mode_pub, self.fault_pub,
            session.liveliness().declare_subscriber(keys.alive("*"), self.on_alive, history=True),
            session.declare_subscriber(keys.fault, self.on_fault),
            session.declare_subscriber(keys.state_joints, self.on_state),
            session.declare_subscriber(keys.motion_status, self.on_status),
            session.declare_queryable(keys.mode_request, self.on_request),
        ]
        with self.lock:
            self.publish_mode()
        self._ticker.start()
        return handles

    def close(self) -> None:
        self._closed.set()
        self._published.set()


def start(ctx: ServiceContext) -> list:
    config = load_supervisor_config(ctx.args.supervisor_config)
    log.info("watching %s", ", ".join(config.required_services) or "no services")
    supervisor = Supervisor(ctx.session, ctx.keys, config)
    return [supervisor, *supervisor.start()]
