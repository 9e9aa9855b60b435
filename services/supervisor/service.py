"""The supervisor service: the mode state machine (machine.py) on Zenoh.

Answers `arm/mode/request`, publishes `arm/mode` on every change and every mode_period_s, and
`arm/fault` (source "supervisor") when an event moves it to FAULT. Watches the liveliness
tokens of the required services, every `arm/fault`, the drives' states on `arm/state/joints`
and the trajectory's `arm/motion/status`. Drives the bridge and cancels goals (actions.py).

Every input is decoded and validated in full, stamps judged on this clock, before anything is
acted on; drops are counted per key and reported as rate-limited `dropped_inputs` warnings. At
start it looks at the bridge's first joint state for a latched stop or fault (a restart does
not unlatch); token losses caused by its own stall or link are not blamed on the services
(watch.py). docs/supervisor.md has the rules.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from contextlib import ExitStack

import zenoh

from common.actor import Actor
from common.errors import InvalidTransitionError, MessageError
from common.inputs import DropCounter
from common.messages import (
    ENCODING,
    OPERATION_ENABLED,
    Fault,
    JointState,
    ModeReply,
    ModeRequest,
    ModeState,
    MotionStatus,
    SupervisorLog,
    now_ns,
)
from common.service import ServiceContext, own, payload_of, reply_error
from services.supervisor.actions import DriveActions
from services.supervisor.config import SupervisorConfig, load_supervisor_config
from services.supervisor.events import (
    ActionsDone,
    LinkClosed,
    PublishFault,
    RequestArrived,
    TokenChanged,
)
from services.supervisor.machine import (
    SERVICE_LOST,
    Change,
    DrivesChanged,
    FaultSeen,
    Finished,
    FirstState,
    GoalSeen,
    InvalidTransition,
    MachineEvent,
    ModeMachine,
    OwnLoss,
    Pending,
    ServiceSeen,
    apply,
)
from services.supervisor.watch import LINK_LOST, LinkWatch, StallWatch, own_cause

log = logging.getLogger("supervisor")
NAME = "supervisor"
#: Events the inbox holds. Only a flood could fill it (a joint state is posted only when the
#: drives' summary changes); a request then is answered busy, a warning is lost.
INBOX_SIZE = 10_000
RETRY_S = 0.05  # an ActionsDone waiting for room in a full inbox


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--supervisor-config",
        metavar="FILE.toml",
        help="overrides of services/supervisor/supervisor.toml (or $SUPERVISOR_CONFIG)",
    )


class Supervisor:
    """Glue between the pure machine and the network. Zenoh callbacks only post events; the
    actor's thread owns the machine and does all publishing, so no callback ever calls into
    Zenoh (which can deadlock against a declaration in progress) and the machine needs no lock."""

    def __init__(self, config: SupervisorConfig):
        self.config = config
        self.machine = ModeMachine(since_ns=now_ns())
        self.machine.missing = set(config.required_services)  # until their tokens are seen
        self.all_enabled: bool | None = None
        self.drive_summary = ""
        self.actor: Actor = Actor(
            NAME,
            self._handle,
            maxsize=INBOX_SIZE,
            on_start=self._start_up,
            on_idle=self._on_idle,
            idle_s=config.mode_period_s,
        )
        # Bad or out-of-window inputs: counted per key, reported (rate-limited) through the actor.
        self.drops = DropCounter(NAME, lambda fault: self.actor.post(PublishFault(fault)))
        self.stall = StallWatch()
        self._window = (config.max_age_s, config.max_lead_s)
        self._first_state: FirstState | None = None
        self._first_seen = threading.Event()
        self._started = False  # the start-up check is done
        self._mode_sn = 0  # arm/mode's source sequence number
        self._blamed_at: float | None = None  # when the token that a service_lost blames went
        self._stack = ExitStack()
        self.actions: DriveActions | None = None  # in declare: they need the session

    @classmethod
    def build(cls, ctx: ServiceContext) -> Supervisor:
        config = load_supervisor_config(ctx.args.supervisor_config)
        log.info("watching %s", ", ".join(config.required_services) or "no services")
        return cls(config)

    # ------------------------------------------------------------ the Service
    def declare(self, session: zenoh.Session, keys) -> None:
        """Everything the supervisor declares; the actor (which publishes) starts in on_ready,
        after the service's own liveliness token: events queue up until then."""
        self.session, self.keys = session, keys
        self.actions = DriveActions(session, keys, self.config, lambda: self.machine.mode)
        self.link = LinkWatch(
            routers=lambda: len(list(session.info.routers_zid())),
            on_closed=lambda at_s: self.actor.post(LinkClosed(at_s)),
        )
        s, stack = session, self._stack
        self.mode_pub = own(stack, s.declare_publisher(keys.mode, encoding=ENCODING))
        self.fault_pub = own(stack, s.declare_publisher(keys.fault, encoding=ENCODING))
        # The machine's inputs that are not publications, with the time it used: a log replays it.
        self.log_pub = own(stack, s.declare_publisher(keys.log_supervisor, encoding=ENCODING))
        own(stack, s.liveliness().declare_subscriber(keys.alive("*"), self.on_alive, history=True))
        own(stack, s.declare_subscriber(keys.fault, self.on_fault))
        own(stack, s.declare_subscriber(keys.state_joints, self.on_state))
        own(stack, s.declare_subscriber(keys.motion_status, self.on_status))
        own(stack, s.declare_queryable(keys.mode_request, self.on_request))
        own(stack, s.info.declare_transport_events_listener(self.link.on_event, history=True))

    def on_ready(self) -> None:
        self.stall.start()
        self.actor.start()

    def close(self) -> None:
        """The actor stops before the publishers go."""
        self.stall.stop()
        self.actor.close()
        self._stack.close()

    # ------------------------------------------------------------ the actor's thread
    def _start_up(self) -> None:
        """The first mode: wait (first_state_wait_s) for the bridge's first joint state, so that
        a restart finds a latched stop or fault and starts in FAULT, not OFF."""
        if self._first_seen.wait(self.config.first_state_wait_s):
            self._started = True
            first = self._first_state
            change = self.machine.on_start(first.drive_states, first.bridge_fault, now_ns())
            if self._apply(change, event="latched_at_start"):
                return
        else:
            log.info(
                "no joint state within %g s: starting in %s (checked when one arrives)",
                self.config.first_state_wait_s,
                self.machine.mode,
            )
        self.publish_mode()

    def _on_idle(self) -> None:
        self.publish_mode()
        self.drops.flush()  # the summary of drops since the last report

    def _handle(self, event) -> None:
        if self._dispatch(event):  # published now: the periodic one can wait a period
            self.actor.defer_idle()
            self.drops.flush()

    def _dispatch(self, event) -> bool:
        """One event; True when the mode was published."""
        if isinstance(event, RequestArrived):
            return self._request(event.request, event.query)
        if isinstance(event, PublishFault):
            self.fault_pub.put(event.fault.to_bytes(), encoding=ENCODING)
            return False
        if isinstance(event, ActionsDone):
            return self._finish(event.finished, event.query)
        if isinstance(event, FirstState):
            if self._started:
                return False
            self._started = True
        if isinstance(event, TokenChanged):
            return self._token(event.seen, event.at_s)
        if isinstance(event, LinkClosed):
            return self._link_closed(event.at_s)
        return self._machine_event(event)

    def _machine_event(self, event: MachineEvent) -> bool:
        published = False
        for change, fault_code in apply(
            self.machine, event, now_ns(), self.all_enabled, self.drive_summary
        ):
            published |= self._apply(change, event=fault_code)
        return published

    def _token(self, seen: ServiceSeen, at_s: float) -> bool:
        event: MachineEvent = seen
        if not seen.alive:
            cause = own_cause(self.stall, self.link)
            if cause is not None:  # not the service's doing: do not blame it
                log.warning(
                    "%s's token went away with the supervisor's own session: %s",
                    seen.name,
                    cause[0],
                )
                event = OwnLoss(seen.name, *cause)
        faulted = self.machine.mode == "FAULT"
        if not self._machine_event(event):
            self.publish_mode()  # `missing` changed: say so at once
        if not faulted and event is seen and self.machine.reason.startswith(SERVICE_LOST):
            self._blamed_at = at_s  # this loss is the FAULT's cause
        return True

    def _link_closed(self, at_s: float) -> bool:
        """A router going away may send the services' token losses before it closes the link:
        a service_lost whose token went within the grace before the link closed was the
        supervisor's own loss (docs/supervisor.md, "Its own stalls")."""
        blamed_at, self._blamed_at = self._blamed_at, None
        if blamed_at is None or abs(at_s - blamed_at) > self.link.grace_s:
            return False
        lost_reason = self.machine.reason
        change = self.machine.on_own_link_closed(": ".join(LINK_LOST), now_ns())
        if change is None:
            return False
        log.warning(
            "%s was the supervisor's own link: its link closed %.3f s after",
            lost_reason,
            at_s - blamed_at,
        )
        self.fault_pub.put(
            Fault(
                stamp_ns=now_ns(),
                source=NAME,
                code=LINK_LOST[0],
                severity="warning",
                message=f"{lost_reason} was the supervisor's own link: {change.reason}",
            ).to_bytes(),
            encoding=ENCODING,
        )
        return self._apply(change)

    def _finish(self, finished: Finished, query: zenoh.Query | None) -> bool:
        pending, error = finished.pending, finished.error
        self.log_pub.put(
            SupervisorLog(
                stamp_ns=now_ns(), event="finish", request=pending.request, error=error
            ).to_bytes()
        )
        published = False
        changes = apply(self.machine, finished, now_ns(), self.all_enabled, self.drive_summary)
        for i, (change, fault_code) in enumerate(changes):
            published |= self._apply(change, event=fault_code)
            if i == 0 and query is not None:  # answered with the request's own outcome
                self._reply(query, pending, error)
        return published

    def publish_mode(self) -> None:
        """arm/mode, with the source info (this session's id) by which the trajectory takes the
        mode only from the supervisor (issue 19.14, services/trajectory/mode_source.py)."""
        m = self.machine
        self._mode_sn += 1
        self.mode_pub.put(
            ModeState(
                stamp_ns=now_ns(),
                mode=m.mode,
                since_ns=m.since_ns,
                reason=m.reason,
                missing=tuple(sorted(m.missing)),
            ).to_bytes(),
            encoding=ENCODING,
            source_info=zenoh.SourceInfo(self.mode_pub.id, self._mode_sn),
        )

    def _apply(self, change: Change | None, event: str = "") -> bool:
        """Publish a change; start its actions in the background. True when published."""
        if change is None:
            return False
        log.info("mode %s: %s", change.mode, change.reason)
        self.publish_mode()
        if event and change.mode == "FAULT" and change.actions:  # a new fault, not a failed reset
            self.fault_pub.put(
                Fault(
                    stamp_ns=now_ns(),
                    source=NAME,
                    code=event,
                    message=change.reason,
                    severity="error",
                ).to_bytes(),
                encoding=ENCODING,
            )
        if change.actions:
            threading.Thread(target=self.actions.run, args=(change.actions,), daemon=True).start()
        return True

    # ------------------------------------------------------------ mode requests
    def _request(self, request: str, query: zenoh.Query) -> bool:
        now = now_ns()
        try:
            pending = self.machine.request(request, now)
        except InvalidTransition as exc:
            error = InvalidTransitionError("request", str(exc).removeprefix("request: "))
            reply_error(query, error.code, str(error))
            return False
        log.info(
            "request %s in %s: %s",
            request,
            pending.origin,
            ", ".join(pending.actions) or "no action",
        )
        self.log_pub.put(SupervisorLog(stamp_ns=now, event="request", request=request).to_bytes())
        during = pending.transition.during
        if during:  # home: answer HOMING now; the caller follows arm/mode
            self.publish_mode()
            query.reply(query.key_expr, ModeReply(mode=during).to_bytes(), encoding=ENCODING)
            query = None

        def carry_out():
            self._post_surely(
                ActionsDone(Finished(pending, self.actions.run(pending.actions)), query)
            )

        threading.Thread(target=carry_out, daemon=True).start()
        return bool(during)

    def _reply(self, query: zenoh.Query, pending: Pending, error: str) -> None:
        mode = self.machine.mode
        if error:
            reply_error(query, "internal", f"request {pending.request}: {error}; mode {mode}")
        else:
            query.reply(query.key_expr, ModeReply(mode=mode).to_bytes(), encoding=ENCODING)

    def _post_surely(self, event) -> None:
        """The end of a request must reach the machine (it stays busy until then): retried
        while the inbox is full, from the action's own thread."""
        while not self.actor.post(event):
            log.warning("the inbox is full; %s waits", type(event).__name__)
            time.sleep(RETRY_S)

    # ------------------------------------------------------------ Zenoh callbacks: post only
    def on_request(self, query: zenoh.Query) -> None:
        try:
            request = ModeRequest.from_bytes(payload_of(query)).request
        except MessageError as exc:
            self.drops.drop(self.keys.mode_request, str(exc))
            reply_error(query, exc.code, str(exc))
            return
        if not self.actor.post(RequestArrived(request, query)):
            reply_error(query, "busy", "the supervisor is behind its inputs; try again")

    def on_alive(self, sample: zenoh.Sample) -> None:
        name = self.keys.service_of(str(sample.key_expr))
        if name in self.config.required_services:
            alive = sample.kind == zenoh.SampleKind.PUT
            log.info("service %s %s", name, "alive" if alive else "LOST")
            self.actor.post(TokenChanged(ServiceSeen(name, alive), time.monotonic()))

    def on_fault(self, sample: zenoh.Sample) -> None:
        fault = self.drops.decode(
            self.keys.fault, Fault.from_bytes, sample.payload.to_bytes(), self._window
        )
        if fault is not None and fault.source != NAME:
            self.actor.post(FaultSeen(fault.source, fault.code, fault.message, fault.severity))

    def on_state(self, sample: zenoh.Sample) -> None:
        state = self.drops.decode(
            self.keys.state_joints, JointState.from_bytes, sample.payload.to_bytes(), self._window
        )
        if state is None:
            return
        states = state.drive_state
        if self._first_state is None:
            self._first_state = FirstState(states, state.fault)
            self._first_seen.set()
            self.actor.post(self._first_state)
        all_enabled = all(s == OPERATION_ENABLED for s in states)
        if all_enabled != self.all_enabled:  # the common case at 500 Hz: nothing changed
            self.all_enabled = all_enabled
            self.drive_summary = ", ".join(sorted(set(states)))
            self.actor.post(DrivesChanged(all_enabled, self.drive_summary))

    def on_status(self, sample: zenoh.Sample) -> None:
        status = self.drops.decode(
            self.keys.motion_status,
            MotionStatus.from_bytes,
            sample.payload.to_bytes(),
            self._window,
        )
        if status is not None:
            self.actor.post(GoalSeen(status.goal_id, status.type, status.state))
