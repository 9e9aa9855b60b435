"""The supervisor service: the mode state machine (machine.py) on Zenoh.

Answers `arm/mode/request`, publishes `arm/mode` on every change and every mode_period_s, and
`arm/fault` (source "supervisor") when an event moves it to FAULT. Watches the liveliness
tokens of the required services, every `arm/fault`, the drives' states on `arm/state/joints`
and the trajectory's `arm/motion/status`. Drives the bridge through `arm/cmd/{enable, disable,
home, quick_stop, fault_reset}` and cancels goals on `arm/motion/cancel`.

Every input is decoded and validated in full, stamps judged on this clock, before anything is
acted on; drops are counted per key and reported as rate-limited `dropped_inputs` warnings. At
start it looks at the bridge's first joint state for a latched stop or fault (a restart does
not unlatch); token losses caused by its own stall or link are not blamed on the services
(watch.py). docs/supervisor.md has the rules.
"""
from __future__ import annotations

import argparse
import logging
import queue
import threading
import time

import zenoh

from common.errors import InvalidTransitionError, MessageError, RemoteError, ServiceUnavailable
from common.inputs import DropCounter, short, stamp_problem
from common.messages import (ENCODING, OPERATION_ENABLED, Fault, JointState, ModeReply, ModeRequest, ModeState, MotionStatus,
                             SupervisorLog, now_ns, pack, unpack)
from common.service import MAX_ERROR_MESSAGE, ServiceContext
from services.supervisor.config import SupervisorConfig, load_supervisor_config
from services.supervisor.machine import (CANCEL_GOAL, DISABLE, DRIVE_STATES, ENABLE, FAULT_RESET, HOME, QUICK_STOP,
                                         Change, InvalidTransition, ModeMachine, Pending, apply_event)
from services.supervisor.watch import LinkWatch, StallWatch, own_cause

log = logging.getLogger("supervisor")
NAME = "supervisor"
#: Best-effort actions: their failure does not fail the request (no goal, no trajectory).
BEST_EFFORT = (CANCEL_GOAL,)
CLOSE = ("close",)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--supervisor-config", metavar="FILE.toml",
                        help="overrides of services/supervisor/supervisor.toml (or $SUPERVISOR_CONFIG)")


def _check_drive_states(states: tuple[str, ...]) -> None:
    for i, state in enumerate(states):
        if state not in DRIVE_STATES:
            raise MessageError(f"drive_state[{i}]", f"expected a CiA 402 state name, got {short(state)}")


class Supervisor:
    """Glue between the pure machine and the network. Zenoh callbacks only queue events; one
    thread owns the machine and does all publishing, so no callback ever calls into Zenoh
    (which can deadlock against a declaration in progress) and the machine needs no lock."""

    def __init__(self, session: zenoh.Session, keys, config: SupervisorConfig):
        self.session, self.keys, self.config = session, keys, config
        self.machine = ModeMachine(since_ns=now_ns())
        self.machine.missing = set(config.required_services)   # until their tokens are seen
        self.all_enabled: bool | None = None
        self.drive_summary = ""
        self.mode_pub = session.declare_publisher(keys.mode, encoding=ENCODING)
        self.fault_pub = session.declare_publisher(keys.fault, encoding=ENCODING)
        # The machine's inputs that are not publications, with the time it used: a log replays it.
        self.log_pub = session.declare_publisher(keys.log_supervisor, encoding=ENCODING)
        self.events: queue.Queue = queue.Queue()
        # Bad or out-of-window inputs: counted per key, reported (rate-limited) through the worker.
        self.drops = DropCounter(NAME, lambda fault: self.events.put(("publish", fault)))
        self.stall = StallWatch()
        self.link = LinkWatch(routers=lambda: len(list(session.info.routers_zid())))
        self._first_state: tuple | None = None       # (drive_state, fault) of the first joint state
        self._first_seen = threading.Event()
        self._started = False                        # the start-up check is done
        self._mode_sn = 0                            # arm/mode's source sequence number
        self._worker = threading.Thread(target=self._run, name="supervisor", daemon=True)

    # ------------------------------------------------------------ the one thread
    def _run(self) -> None:
        self._start_up()
        next_publish = time.monotonic() + self.config.mode_period_s
        while True:
            try:
                event = self.events.get(timeout=max(0.0, next_publish - time.monotonic()))
            except queue.Empty:
                event = None
            if event is CLOSE:
                return
            published = False
            if event is not None:
                try:
                    published = self._handle(*event)
                except Exception:      # a bug must not stop the supervisor
                    log.exception("handling %s", event[0])
            if published or time.monotonic() >= next_publish:
                if not published:
                    self.publish_mode()
                self.drops.flush()          # the summary of drops since the last report
                next_publish = time.monotonic() + self.config.mode_period_s

    def _start_up(self) -> None:
        """The first mode: wait (first_state_wait_s) for the bridge's first joint state, so that
        a restart finds a latched stop or fault and starts in FAULT, not OFF."""
        if self._first_seen.wait(self.config.first_state_wait_s):
            self._started = True
            change = self.machine.on_start(*self._first_state, now_ns())
            if self._apply(change, event="latched_at_start"):
                return
        else:
            log.info("no joint state within %g s: starting in %s (checked when one arrives)",
                     self.config.first_state_wait_s, self.machine.mode)
        self.publish_mode()

    def _handle(self, kind: str, *args) -> bool:
        """One event; True when the mode was published."""
        m, now = self.machine, now_ns()
        if kind == "request":
            return self._request(*args)
        if kind == "publish":                # a dropped_inputs warning from the callbacks
            self.fault_pub.put(args[0].to_bytes(), encoding=ENCODING)
            return False
        if kind == "start":
            if self._started:
                return False
            self._started = True
        token_event = kind == "alive"
        if kind == "alive" and not args[1]:
            cause = own_cause(self.stall, self.link)
            if cause is not None:            # not the service's doing: do not blame it
                log.warning("%s's token went away with the supervisor's own session: %s", args[0], cause[0])
                kind, args = "own_loss", (args[0], *cause)
        query = None
        if kind == "finish":
            pending, error, query = args
            args = (pending, error)
            self.log_pub.put(SupervisorLog(stamp_ns=now, event="finish", request=pending.request, error=error).to_bytes())
        published = False
        for i, (change, fault_code) in enumerate(apply_event(m, kind, args, now, self.all_enabled, self.drive_summary)):
            published |= self._apply(change, event=fault_code)
            if i == 0 and query is not None:      # answered with the request's own outcome
                self._reply(query, args[0], args[1])
        if token_event and not published:
            self.publish_mode()          # `missing` changed: say so at once
            published = True
        return published

    def publish_mode(self) -> None:
        """arm/mode, with the source info (this session's id) by which the trajectory takes the
        mode only from the supervisor (issue 19.14, services/trajectory/mode_source.py)."""
        m = self.machine
        self._mode_sn += 1
        self.mode_pub.put(ModeState(stamp_ns=now_ns(), mode=m.mode, since_ns=m.since_ns, reason=m.reason,
                                    missing=tuple(sorted(m.missing))).to_bytes(), encoding=ENCODING,
                          source_info=zenoh.SourceInfo(self.mode_pub.id, self._mode_sn))

    def _apply(self, change: Change | None, event: str = "") -> bool:
        """Publish a change; start its actions in the background. True when published."""
        if change is None:
            return False
        log.info("mode %s: %s", change.mode, change.reason)
        self.publish_mode()
        if event and change.mode == "FAULT" and change.actions:    # a new fault, not a failed reset
            self.fault_pub.put(Fault(stamp_ns=now_ns(), source=NAME, code=event, message=change.reason,
                                     severity="error").to_bytes(), encoding=ENCODING)
        if change.actions:
            threading.Thread(target=self._run_actions, args=(change.actions,), daemon=True).start()
        return True

    # ------------------------------------------------------------ actions on the hardware side
    def _call(self, action: str) -> None:
        """One action; raises RemoteError or ServiceUnavailable when it fails."""
        key, timeout = {
            ENABLE: (self.keys.cmd("enable"), self.config.command_timeout_s),
            DISABLE: (self.keys.cmd("disable"), self.config.command_timeout_s),
            QUICK_STOP: (self.keys.cmd("quick_stop"), self.config.command_timeout_s),
            FAULT_RESET: (self.keys.cmd("fault_reset"), self.config.command_timeout_s),
            HOME: (self.keys.cmd("home"), self.config.homing_timeout_s),
            CANCEL_GOAL: (self.keys.motion_cancel, self.config.command_timeout_s),
        }[action]
        for reply in self.session.get(key, payload=pack({}), encoding=ENCODING, timeout=timeout):
            if reply.ok is not None:
                return
            err = unpack(reply.err.payload.to_bytes())
            raise RemoteError(str(err.get("error", "?")), str(err.get("message", ""))) if isinstance(err, dict) \
                else RemoteError("internal", repr(err))
        raise ServiceUnavailable(f"nothing answered on {key} within {timeout:g} s")

    def _call_retrying(self, action: str) -> None:
        """The stop of a FAULT or ESTOP is worth insisting on: "nothing answered" at once (the
        session reconnecting after a stall or a lost link) is retried until command_timeout_s,
        while the mode is still the one it stops for (never after a reset, into a new enable)."""
        deadline = time.monotonic() + self.config.command_timeout_s
        while True:
            try:
                return self._call(action)
            except ServiceUnavailable:
                # The mode is read without a lock: a str, replaced whole by the worker.
                if time.monotonic() + 0.05 >= deadline or self.machine.mode not in ("FAULT", "ESTOP"):
                    raise
                time.sleep(0.05)

    def _run_actions(self, actions: tuple[str, ...]) -> str:
        """Carry out `actions` in order (in a thread of their own); the first failure of a
        required one ends them."""
        for action in actions:
            try:
                self._call_retrying(action) if action == QUICK_STOP else self._call(action)
            except (RemoteError, ServiceUnavailable) as exc:
                if action in BEST_EFFORT:
                    log.info("%s: %s (ignored)", action, exc)
                    continue
                log.warning("%s failed: %s", action, exc)
                return f"{action}: {exc}"
        return ""

    # ------------------------------------------------------------ mode requests
    def _request(self, request: str, query: zenoh.Query) -> bool:
        now = now_ns()
        try:
            pending = self.machine.request(request, now)
        except InvalidTransition as exc:
            error = InvalidTransitionError("request", str(exc).removeprefix("request: "))
            query.reply_err(pack({"error": error.code, "message": str(error)}), encoding=ENCODING)
            return False
        log.info("request %s in %s: %s", request, pending.origin, ", ".join(pending.actions) or "no action")
        self.log_pub.put(SupervisorLog(stamp_ns=now, event="request", request=request).to_bytes())
        during = pending.transition.during
        if during:          # home: answer HOMING now; the caller follows arm/mode
            self.publish_mode()
            query.reply(query.key_expr, ModeReply(mode=during).to_bytes(), encoding=ENCODING)
            query = None

        def carry_out():
            self.events.put(("finish", pending, self._run_actions(pending.actions), query))
        threading.Thread(target=carry_out, daemon=True).start()
        return bool(during)

    def _reply(self, query: zenoh.Query, pending: Pending, error: str) -> None:
        mode = self.machine.mode
        if error:
            query.reply_err(pack({"error": "internal", "message": f"request {pending.request}: {error}; "
                                  f"mode {mode}"}), encoding=ENCODING)
        else:
            query.reply(query.key_expr, ModeReply(mode=mode).to_bytes(), encoding=ENCODING)

    # ------------------------------------------------------------ Zenoh callbacks: queue only
    def on_request(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if not payload:
                raise MessageError("payload", "empty; expected a msgpack map")
            request = ModeRequest.from_bytes(payload).request
        except MessageError as exc:
            self.drops.drop(self.keys.mode_request, str(exc))
            query.reply_err(pack({"error": exc.code, "message": str(exc)[:MAX_ERROR_MESSAGE]}), encoding=ENCODING)
            return
        self.events.put(("request", request, query))

    def on_alive(self, sample: zenoh.Sample) -> None:
        name = self.keys.service_of(str(sample.key_expr))
        if name in self.config.required_services:
            alive = sample.kind == zenoh.SampleKind.PUT
            log.info("service %s %s", name, "alive" if alive else "LOST")
            self.events.put(("alive", name, alive))

    def _decode(self, sample: zenoh.Sample, message, key: str):
        """The sample as `message`, fully validated and stamped inside the window on this
        clock; None (dropped and counted) otherwise. Nothing is acted on before this."""
        try:
            msg = message.from_bytes(sample.payload.to_bytes())
            if message is JointState:
                _check_drive_states(msg.drive_state)
        except MessageError as exc:
            self.drops.drop(key, str(exc))
            return None
        problem = stamp_problem(msg.stamp_ns, now_ns(), self.config.max_age_s, self.config.max_lead_s)
        if problem:
            self.drops.drop(key, f"stamp_ns: {problem}")
            return None
        return msg

    def on_fault(self, sample: zenoh.Sample) -> None:
        fault = self._decode(sample, Fault, self.keys.fault)
        if fault is not None and fault.source != NAME:
            self.events.put(("fault", fault.source, fault.code, fault.message, fault.severity))

    def on_state(self, sample: zenoh.Sample) -> None:
        state = self._decode(sample, JointState, self.keys.state_joints)
        if state is None:
            return
        states = state.drive_state
        if self._first_state is None:
            self._first_state = (states, state.fault)
            self._first_seen.set()
            self.events.put(("start", states, state.fault))
        all_enabled = all(s == OPERATION_ENABLED for s in states)
        if all_enabled != self.all_enabled:       # the common case at 500 Hz: nothing changed
            self.all_enabled = all_enabled
            self.drive_summary = ", ".join(sorted(set(states)))
            self.events.put(("drives", all_enabled, self.drive_summary))

    def on_status(self, sample: zenoh.Sample) -> None:
        status = self._decode(sample, MotionStatus, self.keys.motion_status)
        if status is not None:
            self.events.put(("goal", status.goal_id, status.type, status.state))

    def start(self) -> list:
        """Declare everything; the worker (which publishes) starts in on_ready, after the
        service's own liveliness token: events queue up until then."""
        keys, session = self.keys, self.session
        return [
            self.mode_pub, self.fault_pub, self.log_pub,
            session.liveliness().declare_subscriber(keys.alive("*"), self.on_alive, history=True),
            session.declare_subscriber(keys.fault, self.on_fault),
            session.declare_subscriber(keys.state_joints, self.on_state),
            session.declare_subscriber(keys.motion_status, self.on_status),
            session.declare_queryable(keys.mode_request, self.on_request),
            session.info.declare_transport_events_listener(self.link.on_event, history=True),
        ]

    def on_ready(self) -> None:
        self.stall.start()
        self._worker.start()

    def close(self) -> None:
        self.stall.stop()
        self.events.put(CLOSE)
        if self._worker.is_alive():
            self._worker.join(2.0)


def start(ctx: ServiceContext) -> list:
    config = load_supervisor_config(ctx.args.supervisor_config)
    log.info("watching %s", ", ".join(config.required_services) or "no services")
    supervisor = Supervisor(ctx.session, ctx.keys, config)
    return [*supervisor.start(), supervisor]     # closed first: its thread stops before the publishers
