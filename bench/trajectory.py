"""Benchmarks 6-9 (issue 4): trajectories on the simulated arm, end to end through Zenoh.

Every case starts its own `armctl up --sim` on a free loopback port, as a user would, enables the
simulated drives and talks to the stack from a client-mode session, as armctl does. It records
arm/state/joints (measured, stamped at the bridge's cycle), arm/cmd/joints (the stream's setpoints,
stamped for the time they apply), arm/motion/status, arm/fault and arm/bridge/stats; the 500 Hz
topics are kept raw with their arrival time and decoded after the run.

- tracking: the paper's tracking test. A joint goal to A, then a linear goal A -> B (speed_scale
  1.0, and 0.3 like a careful harvesting move); the end point (FK) against the straight segment.
- target_latency: goal request -> the first setpoint of that goal at this client, from rest, with
  an echo queryable on the same router as the transport's baseline, interleaved.
- peak_speed: a long linear move along the rail; peak commanded and measured end-point speed.
- hold_pose: the end point held in the world while the base moves at 0.2 m/s.

    python -m bench.trajectory --case NAME [--json FILE]      (or: python -m bench --only NAME)

Figures go to docs/figures/ (tracking_path.png, tracking_speeds.png, hold_pose_error.png).
"""
from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from armctl.client import query
from bench._util import cli, fmt, kinematics, met, progress
from common.errors import RemoteError, ServiceUnavailable
from common.keys import Keys
from common.messages import ENCODING, BaseOdom, Fault, JointCommand, JointState, MotionStatus, unpack
from common.session import session_config
from hybrid_arm import testing
from hybrid_arm.kinematics.rotations import matrix_to_quat
from hybrid_arm.testing import armctl_stack
from services.trajectory.config import load_trajectory_config
from services.trajectory.planner import Planner, Refused

log = logging.getLogger(__name__)

KEYS = Keys("arm")
ROOT = Path(__file__).resolve().parent.parent
FIGURES = ROOT / "docs" / "figures"
ENABLED = "OPERATION ENABLED"
#: The paper's tracking points; the tool approaches along +y with its x axis up.
TOOL = np.column_stack([[0, 0, 1], [1, 0, 0], [0, 1, 0]]).astype(float)
A, B = np.array([0.30, 0.20, 0.40]), np.array([0.58, 0.20, 0.40])
RAIL_START, RAIL_END, RAIL_SHRINK_M = np.array([0.25, 0.20, 0.40]), np.array([1.0, 0.20, 0.40]), 0.01
APPROACH_SPEEDS = (0.5, 0.3, 0.3)  # joint goals to a case's start pose: first try, then after a fault
TRACKING_SPEEDS, RETRY_SPEED, MEASURED_RETRIES = (1.0, 0.3), 0.5, 1
N_LATENCY, ECHO_PER_GOAL, LATENCY_STEP_RAD, LATENCY_SPEED = 50, 4, 0.05, 0.5
ECHO_KEY = "bench/trajectory/echo"
ODOM_HZ, BASE_SPEED_M_S, TRANSIENT_S = 50.0, 0.2, 0.3
SMOOTH = 5                        # samples in the moving average of measured speeds
MAX_PLOTTED = 3                   # runs in a figure
MAX_NOTES = 8                     # notes shown in a table (all are in the JSON)
FIGURE_NOTE = ""                  # a line above every figure (what stack it came from), when set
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
        self.subs = [session.declare_subscriber(KEYS.state_joints, self._raw(self.states)),
                     session.declare_subscriber(KEYS.cmd_joints, self._raw(self.setpoints)),
                     session.declare_subscriber(KEYS.motion_status, self._on_status),
                     session.declare_subscriber(KEYS.fault, self._on_fault),
                     session.declare_subscriber(KEYS.bridge_stats, self._on_stats)]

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
        pick = lambda: next((s for s in self.statuses if s.goal_id == goal_id and s.state in ends), None)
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


def enable_drives(session: zenoh.Session, rec: Recorder, notes: list[str], reset: bool = False,
                  wait_services: bool = False) -> float:
    """Through the supervisor (the trajectory service takes goals only in READY): reset after a
    fault, then enable until six OPERATION ENABLED show on arm/state/joints, asking again every
    ENABLE_RETRY_S (hybrid_arm.testing.recover). Returns how long it took."""
    took = testing.recover(session, KEYS, reset=reset, wait_services=wait_services, timeout_s=ENABLE_PATIENCE_S,
                           retry_s=ENABLE_RETRY_S, notes=notes)
    if took > 1.0:
        notes.append(f"{'reset + ' if reset else ''}enable took {took:.1f} s until all six drives were OPERATION ENABLED")
    log.info("drives enabled in %.2f s", took)
    return took


def recover(session: zenoh.Session, rec: Recorder, notes: list[str], wait_services: bool = False) -> None:
    """After a fault: (every required service alive again,) reset, then enable (the drives come
    back where they stand)."""
    enable_drives(session, rec, notes, reset=True, wait_services=wait_services)


def all_faults(rec: Recorder) -> list[str]:
    return [f"{f.code}: {f.message}" for f in rec.faults]


@contextmanager
def arm_session(notes: list[str]):
    """A stack, a client session on it with a Recorder, the drives enabled: (session, rec, the
    stack's output lines, its endpoint)."""
    with sim_stack() as (ep, lines), zenoh.open(session_config(connect=[ep], mode="client")) as session:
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
    return {**bridge_numbers(rec), "stack_log": stack_warnings(lines), "loadavg": os.getloadavg()[0],
            "all_faults": all_faults(rec)}


# ---------------------------------------------------------------------------- goals
@dataclass
class Run:
    """One goal: request, reply, final status, and where its samples are in the Recorder."""
    request: dict
    reply: dict
    status: MotionStatus | None
    sent_ns: int                 # wall clock just before the query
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


def run_goal(session: zenoh.Session, rec: Recorder, request: dict, margin_s: float = END_MARGIN_S) -> Run:
    """Send a goal, wait for its end (and the stream's tail), keep what was recorded meanwhile."""
    i_state, i_cmd, i_fault = len(rec.states), len(rec.setpoints), len(rec.faults)
    sent = time.time_ns()
    reply = query(session, KEYS.motion_goal, request, REPLY_TIMEOUT_S)
    status = None
    if reply.get("goal_id"):
        status = rec.final(reply["goal_id"], (reply.get("duration") or 0.0) + margin_s)
        time.sleep(TAIL_S)
    else:
        log.warning("%s goal refused: %s: %s", request["type"], reply.get("reason"), reply.get("message"))
    run = Run(request, reply, status, sent, slice(i_state, len(rec.states)), slice(i_cmd, len(rec.setpoints)),
              rec.faults[i_fault:])
    log.info("%s goal (speed_scale %s): %s", request["type"], request.get("speed_scale", "-"), run.outcome())
    return run


def go_to(session: zenoh.Session, rec: Recorder, q: np.ndarray, notes: list[str]) -> bool:
    """A joint goal to q (APPROACH_SPEEDS: after a failure, a fault, reset, enable and try slower).
    False when the arm did not get there (noted)."""
    for speed_scale in APPROACH_SPEEDS:
        run = run_goal(session, rec, {"type": "joint", "joints": [float(v) for v in q], "speed_scale": speed_scale})
        if run.ok:
            return True
        notes.append(f"joint goal to the start pose (speed_scale {speed_scale:g}): {run.outcome()}")
        if not run.accepted:
            break
        recover(session, rec, notes)
    return False


def short_outcome(run: Run) -> str:
    """"succeeded", or the state and the first fault's code, for a figure's legend."""
    if run.ok:
        return "succeeded"
    state = run.status.state if run.status else "no status"
    return f"{state}, {run.faults[0].code}" if run.faults else f"{state} ({run.status.reason if run.status else ''})"


def to_plot(series: dict[str, dict]) -> dict[str, dict]:
    """The runs that succeeded; if none did, the first attempt at each speed (their legends say how
    they ended); at most MAX_PLOTTED."""
    ok = {k: v for k, v in series.items() if v["ok"]}
    first = {k: v for k, v in series.items() if "retry" not in k}
    return dict(list((ok or first or series).items())[:MAX_PLOTTED])


def faulted(run: Run) -> bool:
    return run.accepted and not run.ok


def measured_runs(session: zenoh.Session, rec: Recorder, q_start: np.ndarray, request_at, speeds, analyse,
                  notes: list[str], runs: dict, series: dict) -> None:
    """Each speed_scale in turn, from q_start: the goal request_at(s), then analyse(run) ->
    (numbers, series). A run that faults is kept and noted, the drives reset and enabled, and it
    is tried once more at the same speed; a faulted 1.0 also adds RETRY_SPEED. Fills runs
    ({label: numbers}) and series ({label: series}) as it goes; `to_plot` picks the figures'."""
    queue = [(s, 1) for s in speeds]
    while queue:
        s, attempt = queue.pop(0)
        label = f"{s:g}" if attempt == 1 else f"{s:g} (retry {attempt - 1})"
        if not go_to(session, rec, q_start, notes):
            runs[label] = {"speed_scale": s, "outcome": "not run: the start pose was not reached", "faulted": True}
            break
        run = run_goal(session, rec, request_at(s))
        numbers = {"speed_scale": s, "attempt": attempt, "outcome": run.outcome(), "faulted": faulted(run)}
        if run.accepted and run.setpoints.stop - run.setpoints.start > 10 and run.states.stop - run.states.start > 10:
            try:
                extra, ser = analyse(run)
            except (ValueError, IndexError, ZeroDivisionError) as exc:      # a run cut short by a fault
                extra, ser = {"analysis_error": repr(exc)}, None
            numbers.update(extra)
            if ser is not None:
                series[label] = {**ser, "ok": run.ok, "short": short_outcome(run)}
        runs[label] = numbers
        if faulted(run):
            notes.append(f"{run.request['type']} goal at speed_scale {s:g} (attempt {attempt}): {run.outcome()}")
            recover(session, rec, notes)
            if attempt < 1 + MEASURED_RETRIES:
                queue.insert(0, (s, attempt + 1))
            if s == 1.0 and attempt == 1 and RETRY_SPEED not in speeds:
                queue.insert(1, (RETRY_SPEED, 1))


# ---------------------------------------------------------------------------- series and geometry
def state_series(rec: Recorder, window: slice) -> dict[str, np.ndarray]:
    msgs = [JointState.from_bytes(p) for _, p in rec.states[window]]
    return {"t": np.array([m.stamp_ns for m in msgs], dtype=float) / 1e9,
            "q": np.array([m.position for m in msgs], dtype=float).reshape(-1, 6),
            "qd": np.array([m.velocity for m in msgs], dtype=float).reshape(-1, 6)}


def setpoint_series(rec: Recorder, window: slice) -> dict[str, np.ndarray]:
    raw = rec.setpoints[window]
    msgs = [JointCommand.from_bytes(p) for _, p in raw]
    return {"t": np.array([m.stamp_ns for m in msgs], dtype=float) / 1e9,
            "seq": np.array([m.seq for m in msgs], dtype=np.int64),
            "q": np.array([m.position for m in msgs], dtype=float).reshape(-1, 6),
            "qd": np.array([m.velocity for m in msgs], dtype=float).reshape(-1, 6),
            "arrival_ns": np.array([a for a, _ in raw], dtype=np.int64)}


def between(series: dict, t0: float, t1: float) -> dict:
    keep = (series["t"] >= t0) & (series["t"] <= t1)
    return {k: v[keep] for k, v in series.items()}


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Perpendicular distance of points p (N, 3) to the segment ab (to its ends beyond them)."""
    ab = b - a
    u = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + u[:, None] * ab), axis=1)


def interp_rows(t: np.ndarray, tp: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t, tp, values[:, j]) for j in range(values.shape[1])], axis=1)


def speed(t: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|dp/dt| by finite differences, at the midpoints (duplicate stamps dropped)."""
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, p = t[keep], p[keep]
    return (t[1:] + t[:-1]) / 2, np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)


def joint_speed(t: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dq/dt (N, k) by finite differences over the stamps, SMOOTH-sample moving average."""
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, q = t[keep], q[keep]
    v, tm = np.diff(q, axis=0) / np.diff(t)[:, None], (t[1:] + t[:-1]) / 2
    if len(v) < SMOOTH:
        return tm, v
    smooth = np.stack([moving_average(v[:, j]) for j in range(v.shape[1])], axis=1)
    return tm[SMOOTH // 2: SMOOTH // 2 + len(smooth)], smooth


def moving_average(x: np.ndarray, n: int = SMOOTH) -> np.ndarray:
    return np.convolve(x, np.ones(n) / n, mode="valid") if len(x) >= n else x


def distribution(x_m: np.ndarray, prefix: str) -> dict[str, float]:
    """RMS, p50, p99, max of distances in metres, as mm."""
    mm = np.asarray(x_m, float) * 1e3
    if not len(mm):
        return {f"{prefix}_{k}": float("nan") for k in ("rms_mm", "p50_mm", "p99_mm", "max_mm")}
    return {f"{prefix}_rms_mm": float(np.sqrt(np.mean(mm ** 2))), f"{prefix}_p50_mm": float(np.median(mm)),
            f"{prefix}_p99_mm": float(np.percentile(mm, 99)), f"{prefix}_max_mm": float(mm.max())}


def bridge_numbers(rec: Recorder) -> dict[str, float]:
    """The bridge's own 1 s reports over the case: cycle rate and overruns."""
    rates = [s["rate_hz"] for s in rec.stats] or [float("nan")]
    overruns = [s["overruns"] for s in rec.stats] or [0]
    return {"bridge_rate_hz_p50": float(np.median(rates)), "bridge_rate_hz_min": float(np.min(rates)),
            "bridge_rate_hz_max": float(np.max(rates)), "bridge_reports": float(len(rec.stats)),
            "bridge_overruns": float(overruns[-1] - overruns[0]),
            "bridge_period_max_ms": float(max((s["period_max_us"] for s in rec.stats), default=float("nan")) / 1e3)}


# ---------------------------------------------------------------------------- 6. tracking
def analyse_linear(kin, rec: Recorder, run: Run) -> tuple[dict, dict]:
    """The measured and the commanded end point of a linear run against the straight segment
    from the first setpoint's end point to the goal's position: (numbers, series to plot)."""
    cmd = setpoint_series(rec, run.setpoints)
    t0, t1 = cmd["t"][0], cmd["t"][-1]
    every = state_series(rec, run.states)
    meas = between(every, t0, t1)
    p_cmd, p_meas = kin.fk(cmd["q"])[0], kin.fk(meas["q"])[0]
    a, b = p_cmd[0], np.asarray(run.request["position"], float)
    dev_meas, dev_cmd = segment_distance(p_meas, a, b), segment_distance(p_cmd, a, b)
    lag = np.linalg.norm(p_meas - interp_rows(meas["t"], cmd["t"], p_cmd), axis=1)
    out = {"duration_s": float(run.reply["duration"]), "states": float(len(meas["t"])),
           "setpoints": float(len(cmd["t"])), "window_s": float(t1 - t0),
           "start_off_a_mm": float(np.linalg.norm(a - A) * 1e3),
           "final_error_mm": float(np.linalg.norm(kin.fk(every["q"][-1])[0][0] - b) * 1e3),
           "state_rate_hz": float((len(meas["t"]) - 1) / (meas["t"][-1] - meas["t"][0])),
           **distribution(dev_meas, "dev"), **distribution(dev_cmd, "cmd_dev"), **distribution(lag, "lag")}
    series = {"t0": t0, "cmd": cmd, "meas": meas, "p_cmd": p_cmd, "p_meas": p_meas, "dev_meas": dev_meas,
              "dev_cmd": dev_cmd, "a": a, "b": b}
    return out, series


def tracking() -> dict:
    kin = kinematics()
    qa = kin.ik_pose(A, TOOL).joints[0]
    quat = [float(v) for v in matrix_to_quat(TOOL)]
    out: dict = {"case": "tracking", "notes": [], "qa": qa.tolist(), "runs": {}}
    request_at = lambda s: {"type": "linear", "position": B.tolist(), "orientation": quat, "speed_scale": s}
    series: dict = {}
    with giving_up(out), arm_session(out["notes"]) as (session, rec, lines, ep):
        try:
            with giving_up(out):
                measured_runs(session, rec, qa, request_at, TRACKING_SPEEDS, lambda run: analyse_linear(kin, rec, run),
                              out["notes"], out["runs"], series)
        finally:
            out.update(stack_summary(rec, lines))
    out["figures"] = plot_tracking(to_plot(series))
    return out


def _span(commanded: np.ndarray, measured: np.ndarray, lo: float = 0.0, hi: float = 0.0) -> tuple[float, float]:
    """y limits that show the commanded curve and the bulk (1-99 %) of the measured one, not the
    drives' velocity spikes (those run off the top: the legend says so)."""
    both = np.concatenate([commanded.ravel(), np.percentile(measured, [1, 99]) if measured.size else []])
    lo, hi = min(lo, float(both.min())), max(hi, float(both.max()))
    margin = 0.15 * (hi - lo) or 1.0
    return lo - margin, hi + margin


def _note(fig) -> None:
    if FIGURE_NOTE:
        fig.suptitle(FIGURE_NOTE, fontsize=9, color="0.3")
    fig.tight_layout()


def _shown(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def _joint1_note(ax, s: dict) -> None:
    span = np.degrees(np.ptp(s["cmd"]["q"][:, 2]))
    if span < 0.1:
        ax.text(0.5, 0.5, f"joint1 stays put on this path (commanded span {span:.1e} deg):\n"
                "A -> B with a fixed tool orientation is a pure carriage translation",
                transform=ax.transAxes, ha="center", va="center", fontsize=8,
                bbox=dict(facecolor="white", alpha=0.8, edgecolor="0.7"))


def plot_tracking(series: dict[str, dict]) -> list[str]:
    if not series:
        return []
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    FIGURES.mkdir(parents=True, exist_ok=True)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7), gridspec_kw={"height_ratios": [1, 1.3]})
    a, b = A * 1e3, B * 1e3
    top.plot([a[0], b[0]], [a[2], b[2]], "k-", lw=3, alpha=0.3, label="planned line A -> B")
    for i, (key, s) in enumerate(series.items()):
        pm, pc, color = s["p_meas"] * 1e3, s["p_cmd"] * 1e3, f"C{i}"
        top.plot(pm[:, 0], pm[:, 2], lw=1, color=color, label=f"measured, speed_scale {key} ({s['short']})")
        bottom.plot(pm[:, 0], s["dev_meas"] * 1e3, lw=1, color=color, label=f"measured, speed_scale {key}")
        bottom.plot(pc[:, 0], s["dev_cmd"] * 1e3, lw=1, ls="--", color=color, alpha=0.6,
                    label=f"commanded, speed_scale {key}")
    top.plot([a[0], b[0]], [a[2], b[2]], "ko")
    top.annotate("A", (a[0], a[2]), textcoords="offset points", xytext=(-12, 6))
    top.annotate("B", (b[0], b[2]), textcoords="offset points", xytext=(6, 6))
    top.set(xlabel="x [mm]", ylabel="z [mm]", title="End point in the x-z plane (frame A), y = 200 mm")
    top.legend(fontsize=8)
    bottom.set(xlabel="x [mm]", ylabel="distance to the segment [mm]",
               title=f"Deviation from each run's planned segment (zoomed); paper: RMSE {PAPER_RMSE_MM} mm")
    bottom.axhline(PAPER_RMSE_MM, color="0.5", ls=":", lw=1, label=f"paper's RMSE {PAPER_RMSE_MM} mm")
    bottom.legend(fontsize=8)
    _note(fig)
    paths = [FIGURES / "tracking_path.png"]
    fig.savefig(paths[0], dpi=120)
    plt.close(fig)
    paths.append(_plot_tracking_speeds(plt, series))
    return [_shown(p) for p in paths]


def _plot_tracking_speeds(plt, series: dict[str, dict]) -> Path:
    """Like the paper's Fig. 18, one column per run: (a) slider speeds, (b) joint1 speed against
    its displacement, (c) the deviation from the line over time. Measured speeds are finite
    differences of the measured positions over the state stamps (SMOOTH-sample average); the
    drives' own velocity reports are drawn faint (the simulated drives advance one fixed step
    per SYNC, so below 500 Hz their velocities are in simulated, not wall-clock, time)."""
    fig, axes = plt.subplots(3, len(series), figsize=(6.5 * len(series), 10.5), squeeze=False)
    for col, (key, s) in enumerate(series.items()):
        (a, b, c), cmd, meas, t0 = axes[:, col], s["cmd"], s["meas"], s["t0"]
        tm, v = joint_speed(meas["t"], meas["q"])
        for j, name, color in ((0, "slider1", "C0"), (1, "slider2", "C1")):
            a.plot(cmd["t"] - t0, cmd["qd"][:, j] * 1e3, ls="--", lw=1.5, color=color, label=f"{name} commanded")
            a.plot(tm - t0, v[:, j] * 1e3, lw=1, color=color, alpha=0.8, label=f"{name} measured")
            a.plot(meas["t"] - t0, meas["qd"][:, j] * 1e3, lw=0.6, ls=":", color=color, alpha=0.5,
                   label=f"{name} drive-reported (clipped)")
        a.set(xlabel="t [s]", ylabel="speed [mm/s]", title=f"(a) sliders' speeds, speed_scale {key}: {s['short']}",
              ylim=_span(cmd["qd"][:, :2] * 1e3, v[:, :2] * 1e3))
        q10 = cmd["q"][0, 2]
        b.plot(np.degrees(cmd["q"][:, 2] - q10), np.degrees(cmd["qd"][:, 2]), ls="--", label="commanded")
        b.plot(np.degrees(np.interp(tm, meas["t"], meas["q"][:, 2]) - q10), np.degrees(v[:, 2]), lw=0.8,
               label="measured")
        b.set(xlabel="joint1 displacement [deg]", ylabel="joint1 speed [deg/s]", title="(b) joint1: speed vs displacement")
        _joint1_note(b, s)
        c.plot(meas["t"] - t0, s["dev_meas"] * 1e3, lw=0.8, label="measured")
        c.plot(cmd["t"] - t0, s["dev_cmd"] * 1e3, ls="--", label="commanded")
        c.set(xlabel="t [s] (from the first setpoint)", ylabel="distance to the segment AB [mm]",
              title="(c) deviation over time")
        for ax in (a, b, c):
            ax.legend(fontsize=7)
            ax.grid(alpha=0.3)
    _note(fig)
    path = FIGURES / "tracking_speeds.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------- 7. target latency
def echo_round_trips(session: zenoh.Session, request: dict, n: int) -> list[int]:
    """ns of n round trips to the echo queryable, through the same `query` as the goals."""
    out = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        query(session, ECHO_KEY, request, REPLY_TIMEOUT_S)
        out.append(time.perf_counter_ns() - t0)
    return out


def wait_idle(rec: Recorder) -> None:
    """Until no setpoint has arrived for IDLE_S (the stream's tail is over: the arm at rest)."""
    wait_until(lambda: not rec.setpoints or time.perf_counter_ns() - rec.setpoints[-1][0] > IDLE_S * 1e9,
               5.0, "the setpoint stream to go idle")


def one_latency(session: zenoh.Session, rec: Recorder, request: dict) -> tuple[int, int, Run | None]:
    """(request -> first new setpoint at this client, request -> reply) in ns, and the goal."""
    last_seq = JointCommand.from_bytes(rec.setpoints[-1][1]).seq if rec.setpoints else -1
    i_cmd, i_state, i_fault, sent = len(rec.setpoints), len(rec.states), len(rec.faults), time.time_ns()
    t0 = time.perf_counter_ns()
    reply = query(session, KEYS.motion_goal, request, REPLY_TIMEOUT_S)
    t_reply = time.perf_counter_ns()
    if not reply.get("goal_id"):
        return -1, t_reply - t0, Run(request, reply, None, sent, slice(0), slice(0), [])
    status = rec.final(reply["goal_id"], reply["duration"] + END_MARGIN_S)
    first = next((a for a, p in rec.setpoints[i_cmd:] if JointCommand.from_bytes(p).seq > last_seq), None)
    run = Run(request, reply, status, sent, slice(i_state, len(rec.states)), slice(i_cmd, len(rec.setpoints)),
              rec.faults[i_fault:])
    return (first - t0 if first is not None else -1), t_reply - t0, run


def _echo_responder(ep: str):
    """A second client session on the same router with a trivial echo queryable."""
    session = zenoh.open(session_config(connect=[ep], mode="client"))
    queryable = session.declare_queryable(
        ECHO_KEY, lambda q: q.reply(q.key_expr, q.payload.to_bytes() if q.payload is not None else b"", encoding=ENCODING))
    return session, queryable


def _latency_loop(session: zenoh.Session, rec: Recorder, poses: list[np.ndarray], n: int, notes: list[str],
                  samples: dict[str, list[int]]) -> None:
    """n joint goals from rest, alternating between the poses, each after ECHO_PER_GOAL echoes;
    appends to samples["latency"], ["reply"], ["echo"] (ns)."""
    with progress() as bar:
        task = bar.add_task(f"goal -> first setpoint, {n} goals", total=n)
        for k in range(n):
            request = {"type": "joint", "joints": poses[(k + 1) % 2].tolist(), "speed_scale": LATENCY_SPEED}
            wait_idle(rec)
            samples["echo"] += echo_round_trips(session, request, ECHO_PER_GOAL)
            first, reply_ns, run = one_latency(session, rec, request)
            samples["latency"].append(first)
            samples["reply"].append(reply_ns)
            if not run.ok:
                notes.append(f"goal {k}: {run.outcome()}")
                if faulted(run):
                    recover(session, rec, notes)
            bar.advance(task)


def target_latency(n: int = N_LATENCY) -> dict:
    kin = kinematics()
    qa = kin.ik_pose(A, TOOL).joints[0]
    poses = [qa, qa + np.array([0, 0, LATENCY_STEP_RAD, 0, 0, 0])]
    out: dict = {"case": "target_latency", "notes": [], "n": float(n)}
    samples: dict[str, list[int]] = {"latency": [], "reply": [], "echo": []}
    with giving_up(out), arm_session(out["notes"]) as (session, rec, lines, ep):
        echo_session, queryable = _echo_responder(ep)
        try:
            with giving_up(out):
                if not go_to(session, rec, qa, out["notes"]):
                    out["notes"].append("latency goals sent from wherever the arm stood")
                _latency_loop(session, rec, poses, n, out["notes"], samples)
        finally:
            queryable.undeclare()
            echo_session.close()
            out.update(stack_summary(rec, lines))
    return _latency_numbers(out, samples)


def _latency_numbers(out: dict, samples: dict[str, list[int]]) -> dict:
    latency = samples["latency"]
    seen = np.array([x for x in latency if x >= 0], float) / 1e6
    e, r = np.array(samples["echo"], float) / 1e6, np.array(samples["reply"], float) / 1e6
    for name, x in (("latency", seen), ("echo", e), ("reply", r)):
        if not len(x):
            out.update({f"{name}_ms_{k}": float("nan") for k in ("p50", "p99", "max", "min")}, **{f"{name}_n": 0.0})
            continue
        out.update({f"{name}_ms_p50": float(np.median(x)), f"{name}_ms_p99": float(np.percentile(x, 99)),
                    f"{name}_ms_max": float(x.max()), f"{name}_ms_min": float(x.min()), f"{name}_n": float(len(x))})
    out["missed"] = float(sum(x < 0 for x in latency))
    out["ratio_p50"] = out["latency_ms_p50"] / out["echo_ms_p50"]
    out["ratio_p99"] = out["latency_ms_p99"] / out["echo_ms_p99"]
    return out


# ---------------------------------------------------------------------------- 8. peak speed
def rail_end(kin, q0: np.ndarray, speed_scale: float) -> tuple[np.ndarray, list[str]]:
    """The farthest end point along x (from RAIL_END back, RAIL_SHRINK_M at a time) that the
    service's own planner accepts from q0: ik_pose alone finds another branch far along the rail,
    the path has to stay on the start's. Also the refusals that shrank it (the first and the last)."""
    planner = Planner(kin, load_trajectory_config())
    end, refusals = RAIL_END.copy(), []
    while end[0] > RAIL_START[0] + 0.1:
        if len(kin.ik_pose(end, TOOL).joints):
            try:
                planner.linear(q0, end, matrix_to_quat(TOOL), speed_scale)
                return end, refusals[:1] + refusals[-1:] if len(refusals) > 1 else refusals
            except Refused as exc:
                refusals.append(f"x = {end[0] * 1e3:.0f} mm: {exc}")
        else:
            refusals.append(f"x = {end[0] * 1e3:.0f} mm: no IK solution")
        end[0] = round(end[0] - RAIL_SHRINK_M, 6)
    raise RuntimeError(f"no reachable end along the rail: {refusals[-3:]}")


def analyse_speed(kin, rec: Recorder, run: Run) -> tuple[dict, dict]:
    cmd = setpoint_series(rec, run.setpoints)
    meas = between(state_series(rec, run.states), cmd["t"][0], cmd["t"][-1])
    t_c, v_c = speed(cmd["t"], kin.fk(cmd["q"])[0])
    t_m, v_m = speed(meas["t"], kin.fk(meas["q"])[0])
    v_ms = moving_average(v_m)
    drive = np.linalg.norm(np.einsum("nij,nj->ni", kin.jacobian(meas["q"])[:, :3], meas["qd"]), axis=1)
    jac_cmd = np.linalg.norm(np.einsum("nij,nj->ni", kin.jacobian(cmd["q"])[:, :3], cmd["qd"]), axis=1)
    out = {"duration_s": float(run.reply["duration"]), "states": float(len(meas["t"])),
           "cmd_peak_m_s": float(v_c.max()), "cmd_jacobian_peak_m_s": float(jac_cmd.max()),
           "meas_peak_m_s": float(v_ms.max()), "meas_raw_peak_m_s": float(v_m.max()),
           "meas_drive_velocity_peak_m_s": float(drive.max()),
           "state_dt_ms_p50": float(np.median(np.diff(meas["t"])) * 1e3),
           "state_dt_ms_max": float(np.max(np.diff(meas["t"])) * 1e3)}
    return out, {"t_c": t_c, "v_c": v_c, "t_m": t_m, "v_m": v_m}


def peak_speed() -> dict:
    kin = kinematics()
    q0 = kin.ik_pose(RAIL_START, TOOL).joints[0]
    quat = [float(v) for v in matrix_to_quat(TOOL)]
    end, refusals = rail_end(kin, q0, 1.0)
    out: dict = {"case": "peak_speed", "notes": [], "end_x_m": float(end[0]), "runs": {},
                 "length_m": float(end[0] - RAIL_START[0]), "shrunk_because": refusals}
    request_at = lambda s: {"type": "linear", "position": end.tolist(), "orientation": quat, "speed_scale": s}
    with giving_up(out), arm_session(out["notes"]) as (session, rec, lines, ep):
        try:
            with giving_up(out):
                measured_runs(session, rec, q0, request_at, (1.0,), lambda run: analyse_speed(kin, rec, run),
                              out["notes"], out["runs"], {})
        finally:
            out.update(stack_summary(rec, lines))
    return out


# ---------------------------------------------------------------------------- 9. hold_pose
class Base:
    """A simulated mobile base at BASE_SPEED_M_S along x, odometry on arm/base/odom at ODOM_HZ."""

    def __init__(self, session: zenoh.Session):
        self.pub = session.declare_publisher(KEYS.base_odom, encoding=ENCODING)
        self.stop_event = threading.Event()
        self.t0 = time.time()
        self.thread = threading.Thread(target=self._run, name="base-odom", daemon=True)

    def x_at(self, t_s: np.ndarray) -> np.ndarray:
        return BASE_SPEED_M_S * (np.asarray(t_s) - self.t0)

    def _run(self) -> None:
        while not self.stop_event.wait(1.0 / ODOM_HZ):
            now = time.time_ns()
            self.pub.put(BaseOdom(stamp_ns=now, x=float(self.x_at(now / 1e9)), vx=BASE_SPEED_M_S).to_bytes())

    def __enter__(self) -> "Base":
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop_event.set()
        self.thread.join()
        self.pub.undeclare()


def hold_start(kin) -> np.ndarray:
    """The B pose with the most rail ahead of the carriages (they move against the base, to -x)."""
    solutions = kin.ik_pose(B, TOOL).joints
    return solutions[int(np.argmax(solutions[:, 0]))]


def analyse_hold(kin, rec: Recorder, run: Run, base: Base) -> tuple[dict, dict]:
    """World end point = FK(joints).x + base x at the stamp; error against the point held from
    the first setpoint (the hold's reference: its start pose and the base there)."""
    lead = load_trajectory_config().lead_s
    cmd = setpoint_series(rec, run.setpoints)
    t_first, t_end = cmd["t"][0], run.status.stamp_ns / 1e9 + lead       # hold setpoints up to the abort
    hold = between(cmd, t_first, t_end)
    meas = between(state_series(rec, run.states), t_first, t_end)
    world = lambda t, q: kin.fk(q)[0] + np.outer(base.x_at(t), [1.0, 0.0, 0.0])
    ref = world(cmd["t"][:1], cmd["q"][:1])[0]
    err = np.linalg.norm(world(meas["t"], meas["q"]) - ref, axis=1)
    err_cmd = np.linalg.norm(world(hold["t"], hold["q"]) - ref, axis=1)
    late, late_cmd = meas["t"] - t_first > TRANSIENT_S, hold["t"] - t_first > TRANSIENT_S
    lefts = [s.hold_time_left_s for s in rec.statuses if s.goal_id == run.reply["goal_id"] and s.hold_time_left_s]
    out = {"hold_s": float(t_end - t_first), "states": float(len(meas["t"])),
           "transient_max_mm": float(err[~late].max() * 1e3) if (~late).any() else float("nan"),
           **distribution(err[late], "err"), **distribution(err_cmd[late_cmd], "cmd_err"),
           "time_left_first_s": float(lefts[0]) if lefts else float("nan"),
           "slider1_start_m": float(cmd["q"][0, 0]), "slider1_end_m": float(meas["q"][-1, 0]) if len(meas["t"]) else float("nan")}
    return out, {"t0": t_first, "cmd": hold, "meas": meas, "err": err}


def _hold_once(session: zenoh.Session, rec: Recorder, kin, qb: np.ndarray, notes: list[str]) -> tuple[dict, dict | None]:
    """To the B pose, the base moving, hold_pose until it ends: (numbers, series or None)."""
    if not go_to(session, rec, qb, notes):
        return {"outcome": "not run: the B pose was not reached", "state": "", "reason": "", "faults": []}, None
    with Base(session) as base:
        time.sleep(0.2)                  # odometry flowing before the goal
        run = run_goal(session, rec, {"type": "hold_pose"}, margin_s=30.0)
    out = {"outcome": run.outcome(), "state": run.status.state if run.status else "",
           "reason": run.status.reason if run.status else "", "faults": [f"{f.code}: {f.message}" for f in run.faults]}
    series = None
    if run.accepted and run.status is not None and run.setpoints.stop - run.setpoints.start > 10:
        numbers, series = analyse_hold(kin, rec, run, base)
        out.update(numbers)
    if run.faults:
        notes.append(f"hold_pose: {run.outcome()}")
        recover(session, rec, notes)
    return out, series


def hold_pose() -> dict:
    kin = kinematics()
    qb = hold_start(kin)
    out: dict = {"case": "hold_pose", "notes": [], "qb": qb.tolist(), "attempts": []}
    series = None
    with giving_up(out), arm_session(out["notes"]) as (session, rec, lines, ep):
        try:
            with giving_up(out):
                for _ in range(1 + MEASURED_RETRIES):
                    numbers, series = _hold_once(session, rec, kin, qb, out["notes"])
                    out["attempts"].append(numbers)
                    if not numbers["faults"]:
                        break
        finally:
            out.update(stack_summary(rec, lines))
    if out["attempts"]:
        out.update(out["attempts"][-1])
    if series is not None:
        out["figures"] = plot_hold(series)
    return out


def plot_hold(s: dict) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    FIGURES.mkdir(parents=True, exist_ok=True)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    t0, cmd, meas = s["t0"], s["cmd"], s["meas"]
    top.plot(meas["t"] - t0, s["err"] * 1e3, lw=1, label="|world end point - held point| (measured joints)")
    top.axvspan(0, TRANSIENT_S, color="0.9", label=f"transient (first {TRANSIENT_S:g} s)")
    top.set(ylabel="world error [mm]", title=f"hold_pose while the base moves at {BASE_SPEED_M_S:g} m/s along x")
    top.legend(fontsize=8)
    tm, v = joint_speed(meas["t"], meas["q"])
    for j, name, color in ((0, "slider1", "C0"), (1, "slider2", "C1")):
        bottom.plot(cmd["t"] - t0, cmd["qd"][:, j], ls="--", lw=1.5, color=color, label=f"{name} commanded")
        bottom.plot(tm - t0, v[:, j], lw=1, color=color, alpha=0.8, label=f"{name} measured (positions over stamps)")
        bottom.plot(meas["t"] - t0, meas["qd"][:, j], lw=0.6, ls=":", color=color, alpha=0.5,
                    label=f"{name} drive-reported")
    bottom.axhline(-BASE_SPEED_M_S, color="0.5", ls=":", label=f"-(base speed) = {-BASE_SPEED_M_S:g} m/s")
    bottom.set(xlabel="t since the hold's first setpoint [s]", ylabel="carriage speed [m/s]",
               ylim=_span(cmd["qd"][:, :2], v[:, :2], -1.5 * BASE_SPEED_M_S, 0.5 * BASE_SPEED_M_S))
    bottom.legend(fontsize=8)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    _note(fig)
    path = FIGURES / "hold_pose_error.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [_shown(path)]


# ---------------------------------------------------------------------------- tables
def cpu_probe() -> float:
    """Seconds for 10^6 Python additions: how fast this VM is right now (it varies by 3x)."""
    t0, x = time.perf_counter(), 0
    for i in range(1_000_000):
        x += i
    return time.perf_counter() - t0


def run(case: str) -> dict:
    probe = cpu_probe()
    out = {"tracking": tracking, "target_latency": target_latency, "peak_speed": peak_speed,
           "hold_pose": hold_pose}[case]()
    return {**out, "cpu_probe_s": probe, "cpu_probe_after_s": cpu_probe()}


def _mm(x: float) -> str:
    return f"{fmt(x)} mm"


def _info(metric: str, median: str, notes: str, p99: str = "") -> tuple[str, ...]:
    return metric, median, p99, notes, "(info)", ""


def _bridge_row(r: dict) -> tuple[str, ...]:
    nan = float("nan")
    g = lambda k: r.get(k, nan)
    return _info("bridge cycle rate during the case (its 1 s reports)", f"{g('bridge_rate_hz_p50'):.1f} Hz",
                 f"min {g('bridge_rate_hz_min'):.1f}, max {g('bridge_rate_hz_max'):.1f} Hz over "
                 f"{g('bridge_reports'):.0f} reports; {g('bridge_overruns'):.0f} overruns; longest period "
                 f"{fmt(g('bridge_period_max_ms'))} ms; the simulated drives step 2 ms per SYNC, so their time ran at "
                 f"~{g('bridge_rate_hz_p50') / 500:.0%} of wall-clock time; load average after {g('loadavg'):.2f}; "
                 f"10^6 Python additions took {g('cpu_probe_s') * 1e3:.0f} ms before, {g('cpu_probe_after_s') * 1e3:.0f} ms after")


def _common_rows(r: dict) -> list[tuple[str, ...]]:
    shown = r.get("notes", [])[:MAX_NOTES]
    notes = "; ".join(shown) + (f"; ... ({len(r['notes']) - MAX_NOTES} more in the JSON)" if len(r.get("notes", [])) > MAX_NOTES else "")
    notes = notes or "none"
    log_lines = r.get("stack_log", [])
    rows = [_bridge_row(r),
            _info("arm/fault messages during the case", str(len(r.get("all_faults", []))),
                  "; ".join(sorted(set(r.get("all_faults", [])))) or "none"),
            _info("faults, retries, refusals", str(len(r.get("notes", []))), notes.replace("|", "\\|")),
            _info("stack WARNING/ERROR lines", str(len(log_lines)), "<br>".join(log_lines[:6]).replace("|", "\\|") or "none")]
    if r.get("gave_up"):
        rows.insert(0, ("the case ended early", "", "", r["gave_up"].replace("|", "\\|"), "", ""))
    return rows


def _tracking_rows(r: dict) -> list[tuple[str, ...]]:
    rows = []
    for key, x in r.get("runs", {}).items():
        if "dev_rms_mm" not in x:
            rows.append((f"linear A -> B, speed_scale {key}", "n/a", "", x["outcome"], "", ""))
            continue
        rows += [
            (f"linear A -> B, speed_scale {key}: measured end point off the line, RMSE", _mm(x["dev_rms_mm"]),
             _mm(x["dev_p99_mm"]), f"median {_mm(x['dev_p50_mm'])}, max {_mm(x['dev_max_mm'])}; "
             f"{x['states']:.0f} states ({x['state_rate_hz']:.0f}/s) over {x['window_s']:.2f} s; planned "
             f"{x['duration_s']:.3f} s; {x['outcome']}", f"RMSE <= {PAPER_RMSE_MM} mm (paper)",
             met(x["dev_rms_mm"] <= PAPER_RMSE_MM and not x["faulted"])),
            _info(f"  commanded end point off the line, speed_scale {key}", _mm(x["cmd_dev_rms_mm"]),
                  f"max {_mm(x['cmd_dev_max_mm'])} over {x['setpoints']:.0f} setpoints (IK every 2 ms)",
                  _mm(x["cmd_dev_p99_mm"])),
            _info(f"  tracking error \\|measured - commanded\\| at the same time, speed_scale {key}",
                  _mm(x["lag_p50_mm"]), f"max {_mm(x['lag_max_mm'])}; final error at B "
                  f"{_mm(x['final_error_mm'])}", _mm(x["lag_p99_mm"])),
        ]
    return rows


def _latency_rows(r: dict) -> list[tuple[str, ...]]:
    ms = lambda v: f"{fmt(v)} ms"
    row = ("goal request -> first setpoint at this client", ms(r["latency_ms_p50"]), ms(r["latency_ms_p99"]),
           f"max {ms(r['latency_ms_max'])}, min {ms(r['latency_ms_min'])}; {r['latency_n']:.0f} joint goals from "
           f"rest; {r['missed']:.0f} without a setpoint")
    return [(*row, f"p99 <= {PAPER_LATENCY_MS:g} ms (paper's budget)", met(r["latency_ms_p99"] <= PAPER_LATENCY_MS)),
            ("  the same against our target", ms(r["latency_ms_p50"]), ms(r["latency_ms_p99"]), "",
             f"p99 <= {TARGET_LATENCY_MS:g} ms (ours)", met(r["latency_ms_p99"] <= TARGET_LATENCY_MS)),
            ("echo queryable round trip on the same router [baseline]", ms(r["echo_ms_p50"]), ms(r["echo_ms_p99"]),
             f"max {ms(r['echo_ms_max'])}; {r['echo_n']:.0f} round trips, {ECHO_PER_GOAL} before each goal", "", ""),
            _info("ratio latency / echo", f"{r['ratio_p50']:.2f}x", "p50 / p50 and p99 / p99", f"{r['ratio_p99']:.2f}x"),
            _info("goal request -> reply (the goal's round trip)", ms(r["reply_ms_p50"]),
                  f"max {ms(r['reply_ms_max'])}", ms(r["reply_ms_p99"]))]


def _speed_rows(r: dict) -> list[tuple[str, ...]]:
    rows = [_info("path along the rail", f"{r['length_m'] * 1e3:.0f} mm",
                  f"({RAIL_START[0] * 1e3:.0f}, 200, 400) -> ({r['end_x_m'] * 1e3:.0f}, 200, 400) mm; shrunk from "
                  f"x = {RAIL_END[0] * 1e3:.0f} mm: {'; '.join(r['shrunk_because']) or 'not needed'}")]
    for key, x in r.get("runs", {}).items():
        if "cmd_peak_m_s" not in x:
            rows.append((f"speed_scale {key}", "n/a", "", x["outcome"], "", ""))
            continue
        rows += [(f"speed_scale {key}: peak commanded end-point speed", f"{x['cmd_peak_m_s']:.3f} m/s", "",
                  f"FK of the setpoints, finite differences; J·qd {x['cmd_jacobian_peak_m_s']:.3f} m/s; planned "
                  f"{x['duration_s']:.3f} s; {x['outcome']}", f">= {PAPER_SPEED_M_S:g} m/s (paper)",
                  met(x["cmd_peak_m_s"] >= PAPER_SPEED_M_S * 0.995)),
                 (f"speed_scale {key}: peak measured end-point speed", f"{x['meas_peak_m_s']:.3f} m/s", "",
                  f"FK of the measured joints over the state stamps, {SMOOTH}-sample moving average; raw "
                  f"{x['meas_raw_peak_m_s']:.3f} m/s; from the drives' velocities (J·qd) "
                  f"{x['meas_drive_velocity_peak_m_s']:.3f} m/s; state interval p50 {fmt(x['state_dt_ms_p50'])} ms, "
                  f"max {fmt(x['state_dt_ms_max'])} ms", f">= {PAPER_SPEED_M_S:g} m/s (paper)",
                  met(x["meas_peak_m_s"] >= PAPER_SPEED_M_S * 0.995 and not x["faulted"]))]
    return rows


def _hold_rows(r: dict) -> list[tuple[str, ...]]:
    if "err_rms_mm" not in r:
        return [("hold_pose", "n/a", "", r.get("outcome", "not run"), "", "")]
    return [_info(f"world error of the end point after the first {TRANSIENT_S:g} s, RMS", _mm(r["err_rms_mm"]),
                  f"median {_mm(r['err_p50_mm'])}, max {_mm(r['err_max_mm'])}; {r['states']:.0f} states",
                  _mm(r["err_p99_mm"])),
            _info(f"  the transient (first {TRANSIENT_S:g} s, carriages reaching {BASE_SPEED_M_S:g} m/s), max",
                  _mm(r["transient_max_mm"]), ""),
            _info("  the same from the setpoints (the plan itself), RMS", _mm(r["cmd_err_rms_mm"]),
                  f"max {_mm(r['cmd_err_max_mm'])}", _mm(r["cmd_err_p99_mm"])),
            _info("hold duration", f"{r['hold_s']:.2f} s", f"slider1 {r['slider1_start_m'] * 1e3:.0f} -> "
                  f"{r['slider1_end_m'] * 1e3:.0f} mm; first hold_time_left {r['time_left_first_s']:.2f} s"),
            _info("final status", r["state"], f"reason {r['reason'] or '-'}; faults: {'; '.join(r['faults']) or 'none'}")]


def rows(r: dict) -> list[tuple[str, ...]]:
    table = {"tracking": _tracking_rows, "target_latency": _latency_rows, "peak_speed": _speed_rows,
             "hold_pose": _hold_rows}[r["case"]]
    return table(r) + _common_rows(r)


if __name__ == "__main__":
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--case", choices=CASES, required=True, help="which trajectory benchmark")
    known, sys.argv[1:] = pre.parse_known_args()
    cli(lambda: run(known.case), f"{__spec__.name} --case {known.case}")
