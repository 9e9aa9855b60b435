"""Benchmark 6: the paper's tracking test, a linear goal A -> B, its end point against the line."""

from __future__ import annotations

import logging

import numpy as np

from bench._util import kinematics
from bench.trajectory.harness import (
    TOOL,
    TRACKING_SPEEDS,
    A,
    B,
    Recorder,
    Run,
    arm_session,
    giving_up,
    measured_runs,
    stack_summary,
    to_plot,
)
from bench.trajectory.plots import plot_tracking
from bench.trajectory.series import (
    between,
    distribution,
    interp_rows,
    segment_distance,
    setpoint_series,
    state_series,
)
from hybrid_arm.kinematics.rotations import matrix_to_quat

log = logging.getLogger(__name__)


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
    out = {
        "duration_s": float(run.reply["duration"]),
        "states": float(len(meas["t"])),
        "setpoints": float(len(cmd["t"])),
        "window_s": float(t1 - t0),
        "start_off_a_mm": float(np.linalg.norm(a - A) * 1e3),
        "final_error_mm": float(np.linalg.norm(kin.fk(every["q"][-1])[0][0] - b) * 1e3),
        "state_rate_hz": float((len(meas["t"]) - 1) / (meas["t"][-1] - meas["t"][0])),
        **distribution(dev_meas, "dev"),
        **distribution(dev_cmd, "cmd_dev"),
        **distribution(lag, "lag"),
    }
    series = {
        "t0": t0,
        "cmd": cmd,
        "meas": meas,
        "p_cmd": p_cmd,
        "p_meas": p_meas,
        "dev_meas": dev_meas,
        "dev_cmd": dev_cmd,
        "a": a,
        "b": b,
    }
    return out, series


def tracking() -> dict:
    kin = kinematics()
    qa = kin.ik_pose(A, TOOL).joints[0]
    quat = [float(v) for v in matrix_to_quat(TOOL)]
    out: dict = {"case": "tracking", "notes": [], "qa": qa.tolist(), "runs": {}}
    request_at = lambda s: {
        "type": "linear",
        "position": B.tolist(),
        "orientation": quat,
        "speed_scale": s,
    }
    series: dict = {}
    with giving_up(out), arm_session(out["notes"]) as (session, rec, lines, ep):
        try:
            with giving_up(out):
                measured_runs(
                    session,
                    rec,
                    qa,
                    request_at,
                    TRACKING_SPEEDS,
                    lambda run: analyse_linear(kin, rec, run),
                    out["notes"],
                    out["runs"],
                    series,
                )
        finally:
            out.update(stack_summary(rec, lines))
    out["figures"] = plot_tracking(to_plot(series))
    return out
