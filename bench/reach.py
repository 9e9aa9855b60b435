"""Benchmark 21: `reach` planning over the greenhouse scenes (issue 16).

The scene set is tests/data/scenes/reach_targets.toml (a fruit beyond and under a table,
under a pipe, beyond a beam and a wall, beside a post, out of reach), each target also moved
by VARIANTS small offsets (+-10 mm along x and y), so every outcome is planned several ways.
Each plan is timed REPEATS times in-process (`plan_reach`, the pure planner; the trajectory
service's streaming is not in it).

- planning time per goal, median and p99, over all of them, and for the solved and the refused
  ones apart; the baseline in the same run is what the trajectory does anyway for an accepted
  plan: `ArmChecker.check_path` of the plan's joint legs at the 500 Hz streaming rate;
- the fraction of the known-solvable scenes solved, and of the refusals with the reason
  expected (on the variants too; a variant may change an outcome, which is then counted);
- the duck's cost: each ducked plan's duration against the straight line's (the start to the
  pre-approach pose in one joint leg, plus the approach, ignoring the obstacles), both as ruckig
  time-optimal, phase-synchronized rest-to-rest profiles per leg at the model's limits (ruckig
  without intermediate waypoints), the linear approach counted as its joint leg.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

import numpy as np

from bench._util import cli, fmt, met
from common.config import JOINT_NAMES, load_arm_model
from hybrid_arm.collision.checker import ArmChecker
from hybrid_arm.collision.reach import ReachPlan, plan_reach
from hybrid_arm.collision.reach_scenes import load_reach_scenes
from hybrid_arm.kinematics.core import ArmKinematics

log = logging.getLogger(__name__)
SCENES = Path(__file__).resolve().parent.parent / "tests" / "data" / "scenes" / "reach_targets.toml"
VARIANTS = ((0.0, 0.0), (0.01, 0.0), (-0.01, 0.0), (0.0, 0.01), (0.0, -0.01))
REPEATS = 5
DT = 0.002
SOLVED = ("straight", "ducked", "solved")


def _ruckig_duration(model, legs_q: list[np.ndarray]) -> float:
    """Sum of ruckig's rest-to-rest, phase-synchronized durations over consecutive joints."""
    from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

    limits = [model.joints[n] for n in JOINT_NAMES]
    total = 0.0
    for qa, qb in zip(legs_q[:-1], legs_q[1:]):
        inp = InputParameter(6)
        inp.current_position, inp.target_position = list(qa), list(qb)
        inp.current_velocity = inp.current_acceleration = [0.0] * 6
        inp.target_velocity = inp.target_acceleration = [0.0] * 6
        inp.max_velocity = [j.max_velocity for j in limits]
        inp.max_acceleration = [j.max_acceleration for j in limits]
        inp.max_jerk = [j.max_jerk for j in limits]
        inp.synchronization = Synchronization.Phase
        traj = Trajectory(6)
        if Ruckig(6).calculate(inp, traj) not in (Result.Working, Result.Finished):
            inp.synchronization = Synchronization.Time
            Ruckig(6).calculate(inp, traj)
        total += traj.duration
    return total


def _scene_set():
    out = []
    for scene in load_reach_scenes(SCENES):
        for k, (dx, dy) in enumerate(VARIANTS):
            target = dataclasses.replace(
                scene.target, position_m=scene.target.position_m + np.array([dx, dy, 0.0])
            )
            out.append((f"{scene.name}#{k}", scene, target))
    return out


def _check_baseline(checker, kin, start, plan: ReachPlan, world) -> float:
    """Seconds for check_path of the plan's joint legs as straight lines sampled at 500 Hz."""
    qs = [start] + [leg.joints for leg in plan.legs]
    v = np.array([kin.model.joints[n].max_velocity for n in JOINT_NAMES])
    parts = []
    for qa, qb in zip(qs[:-1], qs[1:]):
        n = max(int(np.ceil(np.max(np.abs(qb - qa) / v) / DT)), 1)
        parts.append(qa + np.linspace(0, 1, n + 1)[:, None] * (qb - qa))
    path = np.vstack(parts)
    t0 = time.perf_counter()
    checker.check_path(world, path, DT)
    return time.perf_counter() - t0


def run() -> dict:
    model = load_arm_model()
    kin, checker = ArmKinematics(model), ArmChecker(model)
    times, solved_t, refused_t, base, outcomes, duck = [], [], [], [], [], []
    cpu: list[float] = []
    for name, scene, target in _scene_set():
        runs = []
        for _ in range(REPEATS):
            t0, c0 = time.perf_counter(), time.process_time()
            result = plan_reach(scene.start, target, scene.world, kinematics=kin, checker=checker)
            runs.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        times += runs
        ok = isinstance(result, ReachPlan)
        (solved_t if ok else refused_t).extend(runs)
        got = ("ducked" if result.ducked else "solved") if ok else result.reason
        outcomes.append((name, scene.expect, got))
        if ok:
            base.append(_check_baseline(checker, kin, scene.start, result, scene.world))
            if result.ducked:
                last = result.legs[-1]
                approach = getattr(last, "purpose", "") == "approach" and len(result.legs) > 1
                pre = result.legs[-2].joints if approach else result.solution
                planned = _ruckig_duration(model, [scene.start] + [x.joints for x in result.legs])
                straight = _ruckig_duration(model, [scene.start, pre, result.solution])
                duck.append((name, planned, straight))
        log.info("%s: %s (%.1f ms median)", name, got, 1e3 * float(np.median(runs)))
    out = _summary(times, solved_t, refused_t, base, outcomes, duck)
    out["checker_us_per_config"] = _checker_calibration(checker, kin)
    out["cpu_p50_ms"] = 1e3 * float(np.median(cpu))
    out["cpu_p99_ms"] = 1e3 * float(np.percentile(cpu, 99))
    return out


def _checker_calibration(checker: ArmChecker, kin: ArmKinematics) -> float:
    """This run's cost of one configuration in `ArmChecker.obstacle_distances` + self distances
    against the three obstacles of benchmark 18's scene, batches of 200, median us: the same
    work measured 51 us (40 + 11) on a quiet day, so it tells how loaded the machine is now."""
    from bench._util import random_joints
    from bench.collision import SCENE
    from hybrid_arm.collision.messages import obstacle_from_dict

    obstacles = tuple(obstacle_from_dict(o) for o in SCENE)
    q = random_joints(kin, 1000, np.random.default_rng(1))
    per = []
    for lo in range(0, len(q), 200):
        t0 = time.process_time()
        checker.obstacle_distances(q[lo : lo + 200], obstacles)
        checker.self_distances(q[lo : lo + 200])
        per.append((time.process_time() - t0) / 200)
    return 1e6 * float(np.median(per))


def _summary(times, solved_t, refused_t, base, outcomes, duck) -> dict:
    def ms(xs, q):
        return 1e3 * float(np.percentile(xs, q)) if xs else float("nan")

    solvable = [o for o in outcomes if o[1] in SOLVED]
    refusals = [o for o in outcomes if o[1] not in SOLVED]
    return {
        "plans": len(outcomes),
        "runs": len(times),
        "p50_ms": ms(times, 50),
        "p99_ms": ms(times, 99),
        "solved_p50_ms": ms(solved_t, 50),
        "solved_p99_ms": ms(solved_t, 99),
        "refused_p50_ms": ms(refused_t, 50),
        "refused_p99_ms": ms(refused_t, 99),
        "check_p50_ms": ms(base, 50),
        "solvable": len(solvable),
        "solved": sum(o[2] in ("solved", "ducked") for o in solvable),
        "refusals": len(refusals),
        "refusals_right": sum(o[1] == o[2] for o in refusals),
        "misses": [o for o in outcomes if (o[1] in SOLVED) != (o[2] in ("solved", "ducked"))],
        "ducked": len(duck),
        "duck_ratio_median": float(np.median([p / s for _, p, s in duck])) if duck else 1.0,
        "duck_ratio_max": float(max(p / s for _, p, s in duck)) if duck else 1.0,
        "duck_s_median": float(np.median([p for _, p, _ in duck])) if duck else 0.0,
        "straight_s_median": float(np.median([s for _, _, s in duck])) if duck else 0.0,
    }


def rows(r: dict) -> list[tuple[str, ...]]:
    """(metric, median, p99, baseline / ratio, target, status) rows for the results table."""
    ratio = r["p50_ms"] / r["check_p50_ms"] if r["check_p50_ms"] > 0 else float("nan")
    return [
        (
            f"planning time per goal, {r['plans']} goals x {REPEATS}, ms",
            fmt(r["p50_ms"]),
            fmt(r["p99_ms"]),
            f"check_path of the plan at 500 Hz {fmt(r['check_p50_ms'])} ms: {ratio:.1f}x",
            "p99 <= 20 ms",
            met(r["p99_ms"] <= 20),
        ),
        (
            "  the same, CPU time of the planning process, ms",
            fmt(r.get("cpu_p50_ms", float("nan"))),
            fmt(r.get("cpu_p99_ms", float("nan"))),
            f"one configuration's clearances cost {fmt(r.get('checker_us_per_config', 0))} us "
            "CPU in this run (51 us quiet, bench 18); wall time includes waiting for a core",
            "",
            "",
        ),
        ("  solved goals, ms", fmt(r["solved_p50_ms"]), fmt(r["solved_p99_ms"]), "", "", ""),
        ("  refused goals, ms", fmt(r["refused_p50_ms"]), fmt(r["refused_p99_ms"]), "", "", ""),
        (
            "solvable scenes solved",
            f"{r['solved']} / {r['solvable']}",
            "",
            f"refusals with the expected reason: {r['refusals_right']} / {r['refusals']}",
            "100 %",
            met(r["solved"] == r["solvable"]),
        ),
        (
            "the duck's cost: ducked plan / straight line, ruckig durations",
            f"{r['duck_ratio_median']:.2f}x",
            f"max {r['duck_ratio_max']:.2f}x",
            f"{r['ducked']} ducked plans; {r['duck_s_median']:.2f} s against "
            f"{r['straight_s_median']:.2f} s (medians)",
            "",
            "",
        ),
    ]


if __name__ == "__main__":
    cli(run, "bench.reach")
