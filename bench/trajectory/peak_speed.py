"""Benchmark 8: the peak end-point speed of a long linear move along the rail."""

from __future__ import annotations

import logging

import numpy as np

from bench._util import kinematics
from bench.trajectory.harness import (
    RAIL_END,
    RAIL_SHRINK_M,
    RAIL_START,
    TOOL,
    Recorder,
    Run,
    arm_session,
    giving_up,
    measured_runs,
    stack_summary,
)
from bench.trajectory.series import between, moving_average, setpoint_series, speed, state_series
from hybrid_arm.kinematics.rotations import matrix_to_quat
from services.trajectory.config import load_trajectory_config
from services.trajectory.planner import Planner, Refused

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------- 8. peak speed
def rail_end(kin, q0: np.ndarray, speed_scale: float) -> tuple[np.ndarray, list[str]]:
    """The farthest end point along x (from RAIL_END back, RAIL_SHRINK_M at a time) that the
    service's own planner accepts from q0: ik_pose alone finds another branch far along the rail,
    the path has to stay on the start's. Also the refusals that shrank it (the first and the
    last)."""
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
    drive = np.linalg.norm(
        np.einsum("nij,nj->ni", kin.jacobian(meas["q"])[:, :3], meas["qd"]), axis=1
    )
    jac_cmd = np.linalg.norm(
        np.einsum("nij,nj->ni", kin.jacobian(cmd["q"])[:, :3], cmd["qd"]), axis=1
    )
    out = {
        "duration_s": float(run.reply["duration"]),
        "states": float(len(meas["t"])),
        "cmd_peak_m_s": float(v_c.max()),
        "cmd_jacobian_peak_m_s": float(jac_cmd.max()),
        "meas_peak_m_s": float(v_ms.max()),
        "meas_raw_peak_m_s": float(v_m.max()),
        "meas_drive_velocity_peak_m_s": float(drive.max()),
        "state_dt_ms_p50": float(np.median(np.diff(meas["t"])) * 1e3),
        "state_dt_ms_max": float(np.max(np.diff(meas["t"])) * 1e3),
    }
    return out, {"t_c": t_c, "v_c": v_c, "t_m": t_m, "v_m": v_m}


def peak_speed() -> dict:
    kin = kinematics()
    q0 = kin.ik_pose(RAIL_START, TOOL).joints[0]
    quat = [float(v) for v in matrix_to_quat(TOOL)]
    end, refusals = rail_end(kin, q0, 1.0)
    out: dict = {
        "case": "peak_speed",
        "notes": [],
        "end_x_m": float(end[0]),
        "runs": {},
        "length_m": float(end[0] - RAIL_START[0]),
        "shrunk_because": refusals,
    }
    request_at = lambda s: {
        "type": "linear",
        "position": end.tolist(),
        "orientation": quat,
        "speed_scale": s,
    }
    with giving_up(out), arm_session(out["notes"]) as (session, rec, lines, ep):
        try:
            with giving_up(out):
                measured_runs(
                    session,
                    rec,
                    q0,
                    request_at,
                    (1.0,),
                    lambda run: analyse_speed(kin, rec, run),
                    out["notes"],
                    out["runs"],
                    {},
                )
        finally:
            out.update(stack_summary(rec, lines))
    return out
