"""The paper's hold_pose experiment on the MuJoCo twin against the `axes` physics (issue 15 item
5), in simulated time (bench/paper_sim.py): the arm at bench/trajectory's B pose (the most rail
ahead of the carriages), the mobile base moving along the rail at 0.2 m/s (odometry into the
executor at 50 Hz, as arm/base/odom), a hold_pose goal keeping the end point fixed in the world
until the carriages run out of rail. The error is the world end point (FK of the encoders, and on
the twin its tool site, plus the base's x) against the point held, after the first 0.3 s. A
constant base speed puts no inertial load on the arm, so the twin's base stays put; what differs
is the carriages' load (gravity, the linkage, the payload: 3 kg).

`python -m bench.paper_hold [--json FILE]`.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from bench._util import cli
from bench.paper_sim import KIN, LockstepBridge, end_point
from bench.paper_twin import _hold, _step
from bench.trajectory.harness import BASE_SPEED_M_S, ODOM_HZ, TRANSIENT_S
from bench.trajectory.hold_pose import hold_start
from common.config import JOINT_NAMES
from common.messages import BaseOdom, MotionGoal
from services.trajectory.config import load_trajectory_config
from services.trajectory.executor import Executor

log = logging.getLogger("bench.paper_hold")
MAX_HOLD_S = 6.0
PAPER_NOTE = "the earlier real-time stack run on axes: 1.2 mm (bench/RESULTS.md)"


def hold_run(physics: str, payload_kg: float = 3.0) -> dict:
    qb = hold_start(KIN)
    config = dataclasses.replace(load_trajectory_config(), supervisor_required=False)
    odom_every = round(1 / ODOM_HZ / 0.002)
    cpu0 = time.process_time()
    with LockstepBridge(physics, payload_kg, dict(zip(JOINT_NAMES, qb.tolist()))) as bridge:
        ex = Executor(KIN, config)
        bridge.enable()
        _hold(bridge, ex, 0.3)
        t0 = bridge.now_ns

        def base_x(now_ns: int) -> float:
            return BASE_SPEED_M_S * (now_ns - t0) / 1e9

        ex.on_odom(BaseOdom(stamp_ns=t0, x=0.0, vx=BASE_SPEED_M_S), t0)
        reply = ex.submit(MotionGoal(type="hold_pose"), t0)
        if not reply.goal_id:
            raise RuntimeError(f"hold_pose refused: {reply.reason} {reply.message}")
        # The point held: the arm's pose with the base where it is when the hold's first
        # setpoint applies (a lead after the request), as bench/trajectory's hold_pose has it.
        at_rest_fk, at_rest_site = end_point(bridge.measured), bridge.tool_point()
        ref_fk = ref_site = None
        err_fk, err_site, t = [], [], []
        for k in range(int(MAX_HOLD_S / bridge.dt_s)):
            now = bridge.now_ns
            if k % odom_every == 0:
                ex.on_odom(BaseOdom(stamp_ns=now, x=base_x(now), vx=BASE_SPEED_M_S), now)
            sp = _step(bridge, ex)
            if sp is not None and ref_fk is None:
                first = np.array([base_x(sp.stamp_ns), 0.0, 0.0])
                ref_fk, ref_site = end_point(sp.position) + first, at_rest_site + first
                log.debug("held point %s (at rest %s)", ref_fk, at_rest_fk)
            if ref_fk is None:
                continue
            shift = np.array([base_x(bridge.now_ns), 0.0, 0.0])
            t.append((bridge.now_ns - t0) / 1e9)
            err_fk.append(np.linalg.norm(end_point(bridge.measured) + shift - ref_fk))
            err_site.append(np.linalg.norm(bridge.tool_point() + shift - ref_site))
            if ex.motion is None:
                break
        statuses = [s for s in ex.drain_statuses() if s.goal_id == reply.goal_id]
        faults = [f.code for f in bridge.faults]
    # The hold's setpoints run up to its end's status plus a lead (bench/trajectory's window);
    # after that the carriages brake while the base goes on.
    lead_s = config.lead_s
    end_s = (statuses[-1].stamp_ns - t0) / 1e9 + lead_s if statuses else t[-1]
    t_a = np.array(t)
    inside = t_a <= end_s
    t_a, err_fk, err_site = t_a[inside], np.array(err_fk)[inside], np.array(err_site)[inside]
    late = t_a > TRANSIENT_S
    out = {"physics": physics, "payload_kg": payload_kg if physics == "twin" else 0.0}
    for name, e in (("fk", err_fk * 1e3), ("site", err_site * 1e3)):
        out[f"{name}_err_mm_p50"] = float(np.median(e[late]))
        out[f"{name}_err_mm_p99"] = float(np.percentile(e[late], 99))
        out[f"{name}_err_mm_max"] = float(e[late].max())
        out[f"{name}_transient_mm_max"] = float(e[~late].max())
    out.update(
        hold_s=float(t_a[-1]),
        end=(statuses[-1].state, statuses[-1].reason) if statuses else ("", ""),
        faults=faults,
        cpu_s=time.process_time() - cpu0,
    )
    return out


def run() -> dict:
    logging.getLogger("canopen").setLevel(logging.WARNING)
    out: dict = {"runs": [], "note": PAPER_NOTE}
    for physics in ("axes", "twin"):
        r = hold_run(physics)
        log.info(
            "hold_pose on %s: error p50 %.3f / p99 %.3f mm (FK), site p99 %.3f mm, held %.1f s, "
            "ended %s, faults %s",
            physics,
            r["fk_err_mm_p50"],
            r["fk_err_mm_p99"],
            r["site_err_mm_p99"],
            r["hold_s"],
            r["end"],
            r["faults"],
        )
        out["runs"].append(r)
    return out


if __name__ == "__main__":
    cli(run, "bench.paper_hold")
