"""Benchmark 9: the end point held in the world while the base moves at 0.2 m/s."""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import zenoh

from bench._util import kinematics
from bench.trajectory.harness import (
    BASE_SPEED_M_S,
    KEYS,
    MEASURED_RETRIES,
    ODOM_HZ,
    TOOL,
    TRANSIENT_S,
    B,
    Recorder,
    Run,
    arm_session,
    giving_up,
    go_to,
    recover,
    run_goal,
    stack_summary,
)
from bench.trajectory.plots import plot_hold
from bench.trajectory.series import between, distribution, setpoint_series, state_series
from common.messages import ENCODING, BaseOdom
from services.trajectory.config import load_trajectory_config

log = logging.getLogger(__name__)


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
            self.pub.put(
                BaseOdom(stamp_ns=now, x=float(self.x_at(now / 1e9)), vx=BASE_SPEED_M_S).to_bytes()
            )

    def __enter__(self) -> Base:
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
    t_first, t_end = cmd["t"][0], run.status.stamp_ns / 1e9 + lead  # hold setpoints up to the abort
    hold = between(cmd, t_first, t_end)
    meas = between(state_series(rec, run.states), t_first, t_end)
    world = lambda t, q: kin.fk(q)[0] + np.outer(base.x_at(t), [1.0, 0.0, 0.0])
    ref = world(cmd["t"][:1], cmd["q"][:1])[0]
    err = np.linalg.norm(world(meas["t"], meas["q"]) - ref, axis=1)
    err_cmd = np.linalg.norm(world(hold["t"], hold["q"]) - ref, axis=1)
    late, late_cmd = meas["t"] - t_first > TRANSIENT_S, hold["t"] - t_first > TRANSIENT_S
    lefts = [
        s.hold_time_left_s
        for s in rec.statuses
        if s.goal_id == run.reply["goal_id"] and s.hold_time_left_s
    ]
    out = {
        "hold_s": float(t_end - t_first),
        "states": float(len(meas["t"])),
        "transient_max_mm": float(err[~late].max() * 1e3) if (~late).any() else float("nan"),
        **distribution(err[late], "err"),
        **distribution(err_cmd[late_cmd], "cmd_err"),
        "time_left_first_s": float(lefts[0]) if lefts else float("nan"),
        "slider1_start_m": float(cmd["q"][0, 0]),
        "slider1_end_m": float(meas["q"][-1, 0]) if len(meas["t"]) else float("nan"),
    }
    return out, {"t0": t_first, "cmd": hold, "meas": meas, "err": err}


def _hold_once(
    session: zenoh.Session, rec: Recorder, kin, qb: np.ndarray, notes: list[str]
) -> tuple[dict, dict | None]:
    """To the B pose, the base moving, hold_pose until it ends: (numbers, series or None)."""
    if not go_to(session, rec, qb, notes):
        return {
            "outcome": "not run: the B pose was not reached",
            "state": "",
            "reason": "",
            "faults": [],
        }, None
    with Base(session) as base:
        time.sleep(0.2)  # odometry flowing before the goal
        run = run_goal(session, rec, {"type": "hold_pose"}, margin_s=30.0)
    out = {
        "outcome": run.outcome(),
        "state": run.status.state if run.status else "",
        "reason": run.status.reason if run.status else "",
        "faults": [f"{f.code}: {f.message}" for f in run.faults],
    }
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
