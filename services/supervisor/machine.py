"""The supervisor's mode state machine: pure (no I/O, no clock of its own).

Everything the machine may do is in TRANSITIONS, read as "in MODE, REQUEST does ACTIONS and
leads to MODE". Events that are not requests (a fault, a lost service, the trajectory
starting or ending a goal, the drives dropping out) are handled by the `on_*` methods below
it. The service carries out the actions (drive commands over `arm/cmd/**`) and reports back
with `finish`; the machine never talks to anything.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from common.messages import GOAL_MODES, MODES, OPERATION_ENABLED, REQUESTS

# Actions the service carries out, in the order given.
ENABLE, DISABLE, HOME, QUICK_STOP, FAULT_RESET, CANCEL_GOAL = (
    "enable",
    "disable",
    "home",
    "quick_stop",
    "fault_reset",
    "cancel_goal",
)
ACTIONS = (ENABLE, DISABLE, HOME, QUICK_STOP, FAULT_RESET, CANCEL_GOAL)


@dataclass(frozen=True)
class Transition:
    actions: tuple[str, ...]
    target: str  # the mode once every action succeeded
    during: str | None = None  # the mode while the actions run (HOMING), else unchanged


def _t(target: str, *actions: str, during: str | None = None) -> Transition:
    return Transition(tuple(actions), target, during)


# ESTOP at once (a fault while the stop runs must not take its place); the stop first.
_ESTOP = _t("ESTOP", QUICK_STOP, CANCEL_GOAL, during="ESTOP")
_STOP_AND_DISABLE = _t("OFF", QUICK_STOP, CANCEL_GOAL, DISABLE)

#: mode -> request -> transition. A request missing here is refused (invalid_transition).
TRANSITIONS: dict[str, dict[str, Transition]] = {
    "OFF": {"enable": _t("READY", ENABLE), "disable": _t("OFF", DISABLE), "estop": _ESTOP},
    "HOMING": {"disable": _STOP_AND_DISABLE, "estop": _ESTOP},
    "READY": {
        "disable": _t("OFF", DISABLE),
        "home": _t("READY", HOME, during="HOMING"),
        "teleop": _t("TELEOP"),
        "ready": _t("READY"),
        "estop": _ESTOP,
    },
    "MOVING": {"ready": _t("READY", CANCEL_GOAL), "disable": _STOP_AND_DISABLE, "estop": _ESTOP},
    "TELEOP": {"ready": _t("READY"), "disable": _STOP_AND_DISABLE, "estop": _ESTOP},
    "HOLD_POSE": {"ready": _t("READY", CANCEL_GOAL), "disable": _STOP_AND_DISABLE, "estop": _ESTOP},
    # FAULT and ESTOP latch: reset is the only way out of FAULT, release (then reset) of ESTOP.
    "FAULT": {"reset": _t("OFF", FAULT_RESET), "disable": _t("FAULT", DISABLE), "estop": _ESTOP},
    "ESTOP": {"release": _t("FAULT"), "estop": _t("ESTOP")},
}
assert set(TRANSITIONS) == set(MODES) and all(set(t) <= set(REQUESTS) for t in TRANSITIONS.values())

#: Modes in which the drives are meant to be OPERATION ENABLED.
ENABLED_MODES = ("READY", "MOVING", "TELEOP", "HOLD_POSE", "HOMING")
#: Modes that a goal of the trajectory service shows as.
GOAL_MODE = {"hold_pose": "HOLD_POSE"}  # any other goal type: MOVING
SERVICE_LOST = "service_lost: "  # the reason's prefix when a required service's token went
#: Characters of another service's text (a fault's message, the bridge's latched code) that a
#: reason quotes: arm/mode goes out every second and into every log.
QUOTE_CHARS = 300
#: Drive states that, found at start-up, mean the arm was stopped or faulted (or enabled
#: behind the supervisor's back): it starts in FAULT, not OFF (a restart must not unlatch).
START_FAULT_STATES = ("QUICK STOP ACTIVE", "FAULT", "FAULT REACTION ACTIVE", OPERATION_ENABLED)


def start_fault(drive_states: tuple[str, ...] | None, bridge_fault: str | None) -> str:
    """Why the first joint state a supervisor sees means FAULT ("" when it does not): the
    bridge's latched fault, else the drives' states that START_FAULT_STATES names."""
    if bridge_fault:
        return f"the bridge holds a latched fault: {cut(bridge_fault)}"
    found = sorted({s for s in drive_states or () if s in START_FAULT_STATES})
    return f"drives found {', '.join(found)}" if found else ""


def cut(text: str, limit: int = QUOTE_CHARS) -> str:
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


class InvalidTransition(Exception):
    """A request the current mode does not allow; `allowed` lists those it does."""

    def __init__(self, mode: str, request: str, allowed: tuple[str, ...], why: str = ""):
        detail = why or f"{request!r} is not allowed in {mode}"
        super().__init__(f"request: {detail}; allowed in {mode}: {', '.join(allowed) or 'none'}")
        self.mode, self.request, self.allowed = mode, request, allowed


@dataclass(frozen=True)
class Change:
    """What happened to the mode; `actions` are for the service to carry out now."""

    mode: str
    reason: str
    actions: tuple[str, ...] = ()


@dataclass(frozen=True)
class Pending:
    """A request whose actions the service is running; hand it back to `finish`."""

    request: str
    origin: str  # the mode it was asked in
    transition: Transition

    @property
    def actions(self) -> tuple[str, ...]:
        return self.transition.actions


@dataclass
class ModeMachine:
    mode: str = "OFF"
    since_ns: int = 0
    reason: str = "start-up"
    missing: set[str] = field(default_factory=set)  # required services not alive now
    goal_id: str = ""  # the goal that MOVING or HOLD_POSE shows
    cancelled_goal: str = ""  # its late "active" statuses are ignored
    busy: Pending | None = None  # the request whose actions are running

    # ---------------------------------------------------------------- requests
    def allowed(self) -> tuple[str, ...]:
        return tuple(TRANSITIONS[self.mode])

    def request(self, request: str, now_ns: int) -> Pending:
        """Check `request` against the table; raise InvalidTransition, or return what the
        service now runs (and then hands back to `finish`)."""
        if request not in REQUESTS:
            raise ValueError(f"request: expected one of {', '.join(REQUESTS)}, got {request!r}")
        transition = TRANSITIONS[self.mode].get(request)
        if transition is None:
            raise InvalidTransition(self.mode, request, self.allowed())
        interrupts = request == "estop" or (request == "disable" and self.mode == "HOMING")
        if self.busy is not None and not interrupts:
            raise InvalidTransition(
                self.mode,
                request,
                ("estop",) + (("disable",) if self.mode == "HOMING" else ()),
                f"{self.mode} is still carrying out {self.busy.request!r}",
            )
        if request in ("enable", "reset") and self.missing:
            raise InvalidTransition(
                self.mode,
                request,
                self.allowed(),
                f"{request} needs every required "
                f"service alive; missing: {', '.join(sorted(self.missing))}",
            )
        pending = Pending(request, self.mode, transition)
        self.busy = pending
        if CANCEL_GOAL in transition.actions and self.goal_id:
            self.cancelled_goal, self.goal_id = self.goal_id, ""
        if transition.during:
            self._set(transition.during, f"request {request}", now_ns)
        return pending

    def finish(self, pending: Pending, error: str, now_ns: int) -> Change | None:
        """The actions of `pending` ended; `error` is empty when all of them succeeded."""
        if self.busy is not pending:
            return None  # overtaken by a later request (estop, disable)
        self.busy = None
        latched = self.mode in ("FAULT", "ESTOP")
        target = pending.transition.target
        if latched and pending.origin != self.mode and target != self.mode:
            # A fault overtook the request and stays. If the request enabled the drives after
            # the fault's quick stop went out, stop them again.
            enabled = not error and (ENABLE in pending.actions or HOME in pending.actions)
            return Change(self.mode, self.reason, (QUICK_STOP,)) if enabled else None
        if error:
            if target == "ESTOP":  # the stop command failed: still ESTOP, say why
                return self._set("ESTOP", f"emergency stop; {error}", now_ns)
            if pending.request == "reset":
                return self._set("FAULT", f"{self.reason}; reset failed: {error}", now_ns)
            if pending.request in ("enable", "home"):
                return self._fault(f"{pending.request} failed: {error}", now_ns)
            if latched:
                return None  # the first cause stays the reason
            return self._set(self.mode, f"{pending.request} failed: {error}", now_ns)
        if target == self.mode and target == "FAULT":
            return None  # disable in FAULT: the cause stays the reason
        reason = {
            "READY": "homed" if pending.request == "home" else "drives enabled",
            "OFF": "drives disabled",
            "TELEOP": "jogs accepted",
            "ESTOP": "emergency stop",
            "FAULT": "estop released; reset to clear",
        }[target]
        if target == "ESTOP" and pending.origin == "ESTOP":
            reason = self.reason
        return self._set(target, reason, now_ns)

    # ---------------------------------------------------------------- events
    def on_service(self, name: str, alive: bool, now_ns: int) -> Change | None:
        """A required service's liveliness token appeared (alive) or went away."""
        if alive:
            self.missing.discard(name)
            return None
        self.missing.add(name)
        return self._fault(f"{SERVICE_LOST}{name}", now_ns)

    def on_own_loss(self, name: str, cause: str, now_ns: int) -> Change | None:
        """A required service's token went away because the supervisor itself lost its session
        (it stalled, or its own link closed): FAULT naming that cause, not the service."""
        self.missing.add(name)
        return self._fault(cause, now_ns)

    def on_own_link_closed(self, cause: str, now_ns: int) -> Change | None:
        """The supervisor's own link closed just after a token loss that it blamed on the service
        (a router going away can send the tokens' losses before it closes the link): the same
        FAULT, its stop already sent, now named for its cause. Any other mode or cause: None."""
        if self.mode != "FAULT" or not self.reason.startswith(SERVICE_LOST):
            return None
        return self._set("FAULT", cause, now_ns)

    def on_start(
        self, drive_states: tuple[str, ...] | None, bridge_fault: str | None, now_ns: int
    ) -> Change | None:
        """The first joint state since start: a latched stop or fault found there is FAULT."""
        why = start_fault(drive_states, bridge_fault)
        if not why or self.mode != "OFF" or self.busy is not None:
            return None
        return self._fault(f"start-up: {why}", now_ns)

    def on_fault(
        self, source: str, code: str, message: str, severity: str, now_ns: int
    ) -> Change | None:
        """An arm/fault; warnings are only logged by the service."""
        if severity not in ("error", "fatal"):
            return None
        return self._fault(cut(f"{source}: {code}: {message}"), now_ns)

    def on_drives(self, all_enabled: bool, summary: str, now_ns: int) -> Change | None:
        """Called whenever the drives' "all OPERATION ENABLED" changes (from arm/state/joints)."""
        if not all_enabled and self.mode in ENABLED_MODES and self.busy is None:
            return self._fault(f"drives_disabled: {summary}", now_ns)
        return None

    def on_goal(self, goal_id: str, goal_type: str, state: str, now_ns: int) -> Change | None:
        """A status of the trajectory service: an active goal shows as MOVING or HOLD_POSE."""
        if state == "active":
            if self.mode not in GOAL_MODES or self.busy is not None:
                return None
            if goal_id == self.cancelled_goal:
                return None  # still stopping after ready: READY stays
            mode = GOAL_MODE.get(goal_type, "MOVING")
            if goal_id == self.goal_id and mode == self.mode:
                return None
            self.goal_id = goal_id
            return self._set(mode, f"goal {goal_id} ({goal_type})", now_ns)
        if goal_id == self.goal_id and self.goal_id:
            self.goal_id = ""
            if self.mode in ("MOVING", "HOLD_POSE"):
                return self._set("READY", f"goal {goal_id} {state}", now_ns)
        return None

    # ---------------------------------------------------------------- internals
    def _fault(self, reason: str, now_ns: int) -> Change | None:
        """Latch FAULT and stop the drives; in FAULT or ESTOP the first cause stays the reason."""
        if self.mode in ("FAULT", "ESTOP"):
            return None
        if self.goal_id:
            self.cancelled_goal, self.goal_id = self.goal_id, ""
        change = self._set("FAULT", reason, now_ns)
        return Change(change.mode, change.reason, (QUICK_STOP, CANCEL_GOAL))

    def _set(self, mode: str, reason: str, now_ns: int) -> Change:
        if mode != self.mode:
            self.since_ns = now_ns
        self.mode, self.reason = mode, reason
        return Change(mode, reason)


# ---------------------------------------------------------------------------- events
# The machine's inputs that are not requests, as the service's inbox carries them (and a log
# replays them).
@dataclass(frozen=True)
class ServiceSeen:
    """A required service's liveliness token appeared (alive) or went away."""

    name: str
    alive: bool


@dataclass(frozen=True)
class OwnLoss:
    """A token went away with the supervisor's own session (watch.py): `code` names the cause."""

    name: str
    code: str
    detail: str


@dataclass(frozen=True)
class FirstState:
    """The bridge's first joint state since the supervisor started."""

    drive_states: tuple[str, ...] | None
    bridge_fault: str | None


@dataclass(frozen=True)
class FaultSeen:
    """An arm/fault of another source."""

    source: str
    code: str
    message: str
    severity: str


@dataclass(frozen=True)
class DrivesChanged:
    """The drives' "all OPERATION ENABLED" changed."""

    all_enabled: bool
    summary: str


@dataclass(frozen=True)
class GoalSeen:
    """A status of the trajectory service's goal."""

    goal_id: str
    goal_type: str
    state: str


@dataclass(frozen=True)
class Finished:
    """The actions of a request ended; `error` is empty when all of them succeeded."""

    pending: Pending
    error: str


MachineEvent = ServiceSeen | OwnLoss | FirstState | FaultSeen | DrivesChanged | GoalSeen | Finished
#: The events by the names a log replay uses (`apply_event`).
EVENT_KINDS = {
    "alive": ServiceSeen,
    "own_loss": OwnLoss,
    "start": FirstState,
    "fault": FaultSeen,
    "drives": DrivesChanged,
    "goal": GoalSeen,
    "finish": Finished,
}


def apply(
    m: ModeMachine, event: MachineEvent, now_ns: int, all_enabled: bool | None, drive_summary: str
) -> list[tuple[Change | None, str]]:
    """The machine's side of one event: the changes, each with the fault code it publishes
    when it is a new FAULT. The service and the log replay share it."""
    match event:
        case Finished(pending, error):
            out = [(m.finish(pending, error, now_ns), f"{pending.request}_failed")]
            if all_enabled is False and pending.request != "enable":
                # The drives dropped out while the request ran (on_drives ignores that then).
                out.append((m.on_drives(False, drive_summary, now_ns), "drives_disabled"))
            return out
        case ServiceSeen(name, alive):
            return [(m.on_service(name, alive, now_ns), "service_lost")]
        case OwnLoss(name, code, detail):
            return [(m.on_own_loss(name, f"{code}: {detail}", now_ns), code)]
        case FirstState(states, fault):
            return [(m.on_start(states, fault, now_ns), "latched_at_start")]
        case FaultSeen(source, code, message, severity):
            return [(m.on_fault(source, code, message, severity, now_ns), "")]
        case DrivesChanged(enabled, summary):
            return [(m.on_drives(enabled, summary, now_ns), "drives_disabled")]
        case GoalSeen(goal_id, goal_type, state):
            return [(m.on_goal(goal_id, goal_type, state, now_ns), "")]
    raise ValueError(f"event: not a supervisor event: {event!r}")


def apply_event(
    m: ModeMachine,
    kind: str,
    args: tuple,
    now_ns: int,
    all_enabled: bool | None,
    drive_summary: str,
) -> list[tuple[Change | None, str]]:
    """`apply` with the event given by its kind's name and its fields (a log replay's form)."""
    if kind not in EVENT_KINDS:
        raise ValueError(f"kind: unknown supervisor event {kind!r}")
    return apply(m, EVENT_KINDS[kind](*args), now_ns, all_enabled, drive_summary)
