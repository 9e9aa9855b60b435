"""Pose repeatability after ISO 9283 (7.2.1) on the MuJoCo twin against the `axes` physics
(issue 15 item 5), in simulated time (bench/paper_sim.py).

Five poses on a plane of a cube around the paper's tracking line (P1 its centre, P2-P5 at 80 %
of its half diagonals on the line's vertical plane y = 200 mm: the cube's diagonal planes that ISO
names leave the workspace at this tool orientation), the tool approaching along +y as in the
tracking test;
`--cycles` cycles P1 -> P2 -> ... -> P5 by linear goals (the paper moved its end point at
150 mm/s: speed_scale 0.15 reaches about that here; and full speed), each pose held 0.3 s
before it is read. Per pose, ISO's RP = mean(l) + 3 s(l), l the distance of each attained
point from their barycentre; reported for the end point (FK of the encoders, and on the twin
its tool site) and per carriage (its position), the worst pose of each. Paper (20 trials at
150 mm/s): end point 0.109 mm, slider 1 0.017 mm, slider 2 0.03 mm.

ISO asks for 30 cycles; the default here is 10 (each cycle costs ~10 s of CPU on the twin on
this machine). `python -m bench.paper_repeat [--cycles 10] [--json FILE]`.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time

import numpy as np

from bench._util import cli
from bench.paper_sim import KIN, LockstepBridge, end_point
from bench.paper_twin import _hold, _step
from bench.trajectory.harness import TOOL, A, B
from common.config import JOINT_NAMES
from common.errors import NotReadyError
from common.messages import MotionGoal
from hybrid_arm.kinematics.rotations import matrix_to_quat
from services.trajectory.config import load_trajectory_config
from services.trajectory.executor import Executor

log = logging.getLogger("bench.paper_repeat")
CENTRE = (A + B) / 2
HALF_SIDE_M = 0.08
POSES = [CENTRE] + [
    CENTRE + 0.8 * HALF_SIDE_M * np.array(d)
    for d in ((-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1))
]
SPEEDS = (0.15, 1.0)
HOLD_S = 0.3
MAX_GOAL_S = 5.0
PAPER_RP_MM = {"end": 0.109, "slider1": 0.017, "slider2": 0.03}


def iso_rp(points: np.ndarray) -> float:
    """ISO 9283 pose repeatability of attained points (n, k): mean(l) + 3 s(l)."""
    points = np.asarray(points, dtype=float).reshape(len(points), -1)
    lengths = np.linalg.norm(points - points.mean(axis=0), axis=1)
    return float(lengths.mean() + 3 * lengths.std(ddof=1))


def _go(bridge: LockstepBridge, ex: Executor, position, speed: float) -> None:
    quat = [float(v) for v in matrix_to_quat(TOOL)]
    goal = MotionGoal(
        type="linear", position=list(map(float, position)), orientation=quat, speed_scale=speed
    )
    ex.on_joint_state(bridge.joint_state(), bridge.now_ns)
    reply = ex.submit(goal, bridge.now_ns)
    if not reply.goal_id:
        raise RuntimeError(f"goal to {position} refused: {reply.reason} {reply.message}")
    for _ in range(int(MAX_GOAL_S / bridge.dt_s)):
        _step(bridge, ex)
        if ex.motion is None:
            break
    _hold(bridge, ex, HOLD_S)


def repeat_run(physics: str, speed: float, cycles: int, payload_kg: float = 3.0) -> dict:
    q1 = KIN.ik_pose(POSES[0], TOOL).joints[0]
    config = dataclasses.replace(load_trajectory_config(), supervisor_required=False)
    cpu0 = time.process_time()
    fk = np.zeros((cycles, len(POSES), 3))
    site = np.zeros_like(fk)
    carriages = np.zeros((cycles, len(POSES), 2))
    with LockstepBridge(physics, payload_kg, dict(zip(JOINT_NAMES, q1.tolist()))) as bridge:
        ex = Executor(KIN, config)
        bridge.enable()
        _hold(bridge, ex, HOLD_S)
        _go(bridge, ex, POSES[-1], speed)  # every visit of P1 comes from P5, as in the cycles
        done = 0
        try:
            for c in range(cycles):
                for k, pose in enumerate(POSES):
                    _go(bridge, ex, pose, speed)
                    fk[c, k] = end_point(bridge.measured)
                    site[c, k] = bridge.tool_point()
                    carriages[c, k] = bridge.measured[:2]
                done = c + 1
        except NotReadyError as exc:  # a fault stopped the arm: what it was, and the cycles done
            log.warning("%s s=%g stopped in cycle %d: %s", physics, speed, done + 1, exc)
        faults = [f"{f.code}: {f.message}" for f in bridge.faults]
    cycles = done
    fk, site, carriages = fk[:done], site[:done], carriages[:done]
    if done < 2:
        return {"physics": physics, "speed_scale": speed, "cycles": done, "faults": faults}
    rp = {
        "end_fk": [iso_rp(fk[:, k]) for k in range(len(POSES))],
        "end_site": [iso_rp(site[:, k]) for k in range(len(POSES))],
        "slider1": [iso_rp(carriages[:, k, 0]) for k in range(len(POSES))],
        "slider2": [iso_rp(carriages[:, k, 1]) for k in range(len(POSES))],
    }
    accuracy = [np.linalg.norm(fk[:, k].mean(axis=0) - POSES[k]) for k in range(len(POSES))]
    return {
        "physics": physics,
        "speed_scale": speed,
        "payload_kg": payload_kg if physics == "twin" else 0.0,
        "cycles": cycles,
        "faults": faults,
        "cpu_s": time.process_time() - cpu0,
        **{f"rp_{k}_mm": [v * 1e3 for v in vals] for k, vals in rp.items()},
        **{f"rp_{k}_worst_mm": max(vals) * 1e3 for k, vals in rp.items()},
        "ap_worst_mm": float(max(accuracy) * 1e3),  # ISO's pose accuracy (barycentre to pose)
    }


def run(cycles: int = 10) -> dict:
    logging.getLogger("canopen").setLevel(logging.WARNING)
    out: dict = {"runs": [], "poses_m": [p.tolist() for p in POSES], "paper_rp_mm": PAPER_RP_MM}
    for physics in ("axes", "twin"):
        for speed in SPEEDS:
            r = repeat_run(physics, speed, cycles)
            if "rp_end_fk_worst_mm" not in r:
                log.warning(
                    "%s s=%g: stopped after %d cycles: %s",
                    physics,
                    speed,
                    r["cycles"],
                    r["faults"][:3],
                )
                out["runs"].append(r)
                continue
            log.info(
                "%s s=%g: RP end %.4f mm (site %.4f), slider1 %.4f, slider2 %.4f; faults %s; "
                "%.0f s CPU",
                physics,
                speed,
                r["rp_end_fk_worst_mm"],
                r["rp_end_site_worst_mm"],
                r["rp_slider1_worst_mm"],
                r["rp_slider2_worst_mm"],
                r["faults"],
                r["cpu_s"],
            )
            out["runs"].append(r)
    return out


if __name__ == "__main__":
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--cycles", type=int, default=10, help="ISO 9283 asks for 30")
    known, sys.argv[1:] = pre.parse_known_args()
    cli(lambda: run(known.cycles), __spec__.name)
