"""The stack, the client that records it, goals and their runs: what every case shares."""

from __future__ import annotations

import logging
import os
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from armctl.client import query
from bench.trajectory.series import bridge_numbers
from common.errors import RemoteError, ServiceUnavailable
from common.keys import Keys
from common.messages import Fault, JointState, MotionStatus, unpack
from common.session import session_config
from hybrid_arm import testing
from hybrid_arm.testing import armctl_stack

log = logging.getLogger(__name__)

KEYS = Keys("arm")
ROOT = Path(__file__).resolve().parents[2]
FIGURES = ROOT / "docs" / "figures"
ENABLED = "OPERATION ENABLED"
#: The paper's tracking points; the tool approaches along +y with its x axis up.
TOOL = np.column_stack([[0, 0, 1], [1, 0, 0], [0, 1, 0]]).astype(float)
A, B = np.array([0.30, 0.20, 0.40]), np.array([0.58, 0.20, 0.40])
RAIL_START, RAIL_END, RAIL_SHRINK_M = (
    np.array([0.25, 0.20, 0.40]),
    np.array([1.0, 0.20, 0.40]),
    0.01,
)
APPROACH_SPEEDS = (
    0.5,
    0.3,
    0.3,
)  # joint goals to a case's start pose: first try, then after a fault
TRACKING_SPEEDS, RETRY_SPEED, MEASURED_RETRIES = (1.0, 0.3), 0.5, 1
N_LATENCY, ECHO_PER_GOAL, LATENCY_STEP_RAD, LATENCY_SPEED = 50, 4, 0.05, 0.5
ECHO_KEY = "bench/trajectory/echo"
ODOM_HZ, BASE_SPEED_M_S, TRANSIENT_S = 50.0, 0.2, 0.3
MAX_PLOTTED = 3  # runs in a figure
MAX_NOTES = 8  # notes shown in a table (all are in the JSON)
FIGURE_NOTE = ""  # a line above every figure (what stack it came from), when set
UP_TIMEOUT_S, REPLY_TIMEOUT_S, END_MARGIN_S, TAIL_S, IDLE_S = 90.0, 10.0, 10.0, 0.3, 0.2
ENABLE_RETRY_S, ENABLE_PATIENCE_S = 5.0, 60.0
PAPER_RMSE_MM, PAPER_LATENCY_MS, TARGET_LATENCY_MS, PAPER_SPEED_M_S = 0.38, 10.0, 1.0, 1.5
CASES = ("tracking", "target_latency", "peak_speed", "hold_pose")


# ---------------------------------------------------------------------------- the stack
@contextmanager
def sim_stack(*extra: str):
    """`armctl up --sim` on a free loopback port (hybrid_arm.testing's, as the tests start it):
    yields (endpoint, the stack's output lines so far). `extra`: more arguments of `armctl up`
    (e.g. "--record", DIR)."""
    with armctl_stack(*extra, up_timeout_s=UP_TIMEOUT_S) as (ep, _, lines):
        yield ep, lines.all


def stack_warnings(lines: list[str], limit: int = 30) -> list[str]:
    """The stack's WARNING and ERROR lines (faults, stopped streams), for the notes."""
    return [line.rstrip() for line in lines if " WARNING " in line or " ERROR " in line][:limit]


class Recorder:
    """What the stack publishes, from one client session. The 500 Hz topics are kept raw as
    (perf_counter_ns at arrival, payload), decoded afterwards by the series functions."""

    def __init__(self, session: zenoh.Session):
        self.states: list[tuple[int, bytes]] = []
        self.setpoints: list[tuple[int, bytes]] = []
        self.statuses: list[MotionStatus] = []
        self.faults: list[Fault] = []
        self.stats: list[dict] = []
        self.cond = threading.Condition()
        self.subs = [
            session.declare_subscriber(KEYS.state_joints, self._raw(self.states)),
            session.declare_subscriber(KEYS.cmd_joints, self._raw(self.setpoints)),
            session.declare_subscriber(KEYS.motion_status, self._on_status),
            session.declare_subscriber(KEYS.fault, self._on_fault),
            session.declare_subscriber(KEYS.bridge_stats, self._on_stats),
        ]

    @staticmethod
    def _raw(into: list):
        return lambda sample: into.append((time.perf_counter_ns(), sample.payload.to_bytes()))

    def _on_status(self, sample) -> None:
        with self.cond:
            self.statuses.append(MotionStatus.from_bytes(sample.payload.to_bytes()))
            self.cond.notify_all()

    def _on_fault(self, sample) -> None:
        fault = Fault.from_bytes(sample.payload.to_bytes())
        log.warning("arm/fault from %s: %s: %s", fault.source, fault.code, fault.message)
        with self.cond:
            self.faults.append(fault)
            self.cond.notify_all()

    def _on_stats(self, sample) -> None:
        self.stats.append(unpack(sample.payload.to_bytes()))

    def state(self) -> JointState | None:
        return JointState.from_bytes(self.states[-1][1]) if self.states else None

    def final(self, goal_id: str, timeout_s: float) -> MotionStatus | None:
        ends = ("succeeded", "aborted", "cancelled")
        pick = lambda: next(
            (s for s in self.statuses if s.goal_id == goal_id and s.state in ends), None
        )
        with self.cond:
            self.cond.wait_for(lambda: pick() is not None, timeout_s)
            return pick()

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


def wait_until(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out waiting for {what}")
        time.sleep(0.02)


def enabled(rec: Recorder) -> bool:
    return (s := rec.state()) is not None and list(s.drive_state) == [ENABLED] * 6


def _mode(session: zenoh.Session, request: str, notes: list[str]) -> str | None:
    """A request to the supervisor; the mode it answered, or None (noted)."""
    try:
        return query(session, KEYS.mode_request, {"request": request}, REPLY_TIMEOUT_S)["mode"]
    except (RemoteError, ServiceUnavailable) as exc:
        notes.append(f"mode {request}: {exc}")
        log.warning(notes[-1])
        return None


def enable_drives(
    session: zenoh.Session,
    rec: Recorder,
    notes: list[str],
    reset: bool = False,
    wait_services: bool = False,
) -> float:
    """Through the supervisor (the trajectory service takes goals only in READY): reset after a
    fault, then enable until six OPERATION ENABLED show on arm/state/joints, asking again every
    ENABLE_RETRY_S (hybrid_arm.testing.recover). Returns how long it took."""
    took = testing.recover(
        session,
        KEYS,
        reset=reset,
        wait_services=wait_services,
        timeout_s=ENABLE_PATIENCE_S,
        retry_s=ENABLE_RETRY_S,
        notes=notes,
    )
    if took > 1.0:
        notes.append(
            f"{'reset + ' if reset else ''}enable took {took:.1f} s until all six drives were "
            "OPERATION ENABLED"
        )
    log.info("drives enabled in %.2f s", took)
    return took


def recover(
    session: zenoh.Session, rec: Recorder, notes: list[str], wait_services: bool = False
) -> None:
    """After a fault: (every required service alive again,) reset, then enable (the drives come
    back where they stand)."""
    enable_drives(session, rec, notes, reset=True, wait_services=wait_services)


def all_faults(rec: Recorder) -> list[str]:
    return [f"{f.code}: {f.message}" for f in rec.faults]


@contextmanager
def arm_session(notes: list[str]):
    """A stack, a client session on it with a Recorder, the drives enabled: (session, rec, the
    stack's output lines, its endpoint)."""
    with (
        sim_stack() as (ep, lines),
        zenoh.open(session_config(connect=[ep], mode="client")) as session,
    ):
        rec = Recorder(session)
        try:
            enable_drives(session, rec, notes)
            yield session, rec, lines, ep
        finally:
            rec.close()


#: What ends a case early: the stack stopped answering or could not be enabled again.
GIVE_UP = (TimeoutError, RuntimeError, RemoteError, ServiceUnavailable)


@contextmanager
def giving_up(out: dict):
    """Keep what a case measured so far when the stack gives up: noted as `gave_up`."""
    try:
        yield
    except GIVE_UP as exc:
        out["gave_up"] = f"{type(exc).__name__}: {exc}"
        out["notes"].append(f"the case ended early: {out['gave_up']}")
        log.error("the case ended early: %s", out["gave_up"])


def stack_summary(rec: Recorder, lines: list[str]) -> dict:
    return {
        **bridge_numbers(rec),
        "stack_log": stack_warnings(lines),
        "loadavg": os.getloadavg()[0],
        "all_faults": all_faults(rec),
    }


# ---------------------------------------------------------------------------- goals
@dataclass
class Run:
    """One goal: request, reply, final status, and where its samples are in the Recorder."""

    request: dict
    reply: dict
    status: MotionStatus | None
    sent_ns: int  # wall clock just before the query
    states: slice
    setpoints: slice
    faults: list

    @property
    def accepted(self) -> bool:
        return bool(self.reply.get("goal_id"))

    @property
    def ok(self) -> bool:
        return self.status is not None and self.status.state == "succeeded" and not self.faults

    def outcome(self) -> str:
        if not self.accepted:
            return f"refused: {self.reply.get('reason')}: {self.reply.get('message')}"
        text = "no final status" if self.status is None else self.status.state
        if self.status is not None and self.status.reason:
            text += f" ({self.status.reason})"
        if self.faults:
            text += "; faults: " + "; ".join(f"{f.code}: {f.message}" for f in self.faults)
        return text


def run_goal(
    session: zenoh.Session, rec: Recorder, request: dict, margin_s: float = END_MARGIN_S
) -> Run:
    """Send a goal, wait for its end (and the stream's tail), keep what was recorded meanwhile."""
    i_state, i_cmd, i_fault = len(rec.states), len(rec.setpoints), len(rec.faults)
    sent = time.time_ns()
    reply = query(session, KEYS.motion_goal, request, REPLY_TIMEOUT_S)
    status = None
    if reply.get("goal_id"):
        status = rec.final(reply["goal_id"], (reply.get("duration") or 0.0) + margin_s)
        time.sleep(TAIL_S)
    else:
        log.warning(
            "%s goal refused: %s: %s", request["type"], reply.get("reason"), reply.get("message")
        )
    run = Run(
        request,
        reply,
        status,
        sent,
        slice(i_state, len(rec.states)),
        slice(i_cmd, len(rec.setpoints)),
        rec.faults[i_fault:],
    )
    log.info(
        "%s goal (speed_scale %s): %s",
        request["type"],
        request.get("speed_scale", "-"),
        run.outcome(),
    )
    return run


def go_to(session: zenoh.Session, rec: Recorder, q: np.ndarray, notes: list[str]) -> bool:
    """A joint goal to q (APPROACH_SPEEDS: after a failure, a fault, reset, enable and try slower).
    False when the arm did not get there (noted)."""
    for speed_scale in APPROACH_SPEEDS:
        run = run_goal(
            session,
            rec,
            {"type": "joint", "joints": [float(v) for v in q], "speed_scale": speed_scale},
        )
        if run.ok:
            return True
        notes.append(f"joint goal to the start pose (speed_scale {speed_scale:g}): {run.outcome()}")
        if not run.accepted:
            break
        recover(session, rec, notes)
    return False


def short_outcome(run: Run) -> str:
    """ "succeeded", or the state and the first fault's code, for a figure's legend."""
    if run.ok:
        return "succeeded"
    state = run.status.state if run.status else "no status"
    return (
        f"{state}, {run.faults[0].code}"
        if run.faults
        else f"{state} ({run.status.reason if run.status else ''})"
    )


def to_plot(series: dict[str, dict]) -> dict[str, dict]:
    """The runs that succeeded; if none did, the first attempt at each speed (their legends say how
    they ended); at most MAX_PLOTTED."""
    ok = {k: v for k, v in series.items() if v["ok"]}
    first = {k: v for k, v in series.items() if "retry" not in k}
    return dict(list((ok or first or series).items())[:MAX_PLOTTED])


def faulted(run: Run) -> bool:
    return run.accepted and not run.ok


def measured_runs(
    session: zenoh.Session,
    rec: Recorder,
    q_start: np.ndarray,
    request_at,
    speeds,
    analyse,
    notes: list[str],
    runs: dict,
    series: dict,
) -> None:
    """Each speed_scale in turn, from q_start: the goal request_at(s), then analyse(run) ->
    (numbers, series). A run that faults is kept and noted, the drives reset and enabled, and it
    is tried once more at the same speed; a faulted 1.0 also adds RETRY_SPEED. Fills runs
    ({label: numbers}) and series ({label: series}) as it goes; `to_plot` picks the figures'."""
    queue = [(s, 1) for s in speeds]
    while queue:
        s, attempt = queue.pop(0)
        label = f"{s:g}" if attempt == 1 else f"{s:g} (retry {attempt - 1})"
        if not go_to(session, rec, q_start, notes):
            runs[label] = {
                "speed_scale": s,
                "outcome": "not run: the start pose was not reached",
                "faulted": True,
            }
            break
        run = run_goal(session, rec, request_at(s))
        numbers = {
            "speed_scale": s,
            "attempt": attempt,
            "outcome": run.outcome(),
            "faulted": faulted(run),
        }
        if (
            run.accepted
            and run.setpoints.stop - run.setpoints.start > 10
            and run.states.stop - run.states.start > 10
        ):
            try:
                extra, ser = analyse(run)
            except (ValueError, IndexError, ZeroDivisionError) as exc:  # a run cut short by a fault
                extra, ser = {"analysis_error": repr(exc)}, None
            numbers.update(extra)
            if ser is not None:
                series[label] = {**ser, "ok": run.ok, "short": short_outcome(run)}
        runs[label] = numbers
        if faulted(run):
            notes.append(
                f"{run.request['type']} goal at speed_scale {s:g} (attempt {attempt}): "
                f"{run.outcome()}"
            )
            recover(session, rec, notes)
            if attempt < 1 + MEASURED_RETRIES:
                queue.insert(0, (s, attempt + 1))
            if s == 1.0 and attempt == 1 and RETRY_SPEED not in speeds:
                queue.insert(1, (RETRY_SPEED, 1))
