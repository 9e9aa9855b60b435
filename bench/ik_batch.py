"""Benchmark 1: in-process batch IK, 100k full poses and 100k poses in the paper's mode.

Poses are FK of random valid joint vectors. Each repeat solves them in chunks of CHUNK poses
(the paper's mode returns ~1000 solutions a pose at the 1 mm step, so chunks bound memory);
throughput is poses / summed chunk time, median over repeats; p99 is over chunk times. The
first repeat also checks every solution (untimed): FK of it must reproduce the target within
TOL (m, rad), and it must satisfy the joint limits and the carriage constraints.
Baseline: the vectorized `ArmKinematics.fk` of the same 100k joint vectors.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from bench._util import (
    angle_diff,
    approach_pitch_roll,
    cli,
    closed_form_fk,
    fmt,
    full_poses,
    kinematics,
    met,
    paper_targets,
    progress,
)
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.rotations import rotation_angle

log = logging.getLogger(__name__)

N_POSES = 100_000
CHUNK = 1000
REPEATS_FULL = 5
REPEATS_PAPER = 3
TOL = 1e-9


def _chunked(n: int, label: str, repeats: int, solve, check) -> dict:
    """Time `solve(lo, hi)` over chunks; `check(lo, hi, result)` on the first repeat."""
    chunk_ns, totals, n_solutions = [], [], 0
    with progress() as bar:
        task = bar.add_task(label, total=repeats * (n // CHUNK))
        for rep in range(repeats):
            total = 0
            for lo in range(0, n, CHUNK):
                t0 = time.perf_counter_ns()
                res = solve(lo, lo + CHUNK)
                dt = time.perf_counter_ns() - t0
                total += dt
                chunk_ns.append(dt)
                if rep == 0:
                    n_solutions += len(res.joints)
                    check(lo, lo + CHUNK, res)
                del res
                bar.advance(task)
            totals.append(total)
    per_pose_us = np.asarray(chunk_ns) / CHUNK / 1e3
    t_med = float(np.median(totals)) / 1e9
    return {
        "poses_per_s": n / t_med,
        "solutions_per_s": n_solutions / t_med,
        "solutions_per_pose": n_solutions / n,
        "chunk_us_per_pose_p50": float(np.median(per_pose_us)),
        "chunk_us_per_pose_p99": float(np.percentile(per_pose_us, 99)),
    }


def bench_full(kin: ArmKinematics) -> dict:
    q_true, p, r = full_poses(kin, N_POSES)
    worst = {"pos": 0.0, "rot": 0.0, "invalid": 0, "unsolved": 0, "recovered": 0}

    def check(lo, hi, res):
        pos, rot = kin.fk(res.joints)
        i = res.pose_index + lo
        worst["pos"] = max(worst["pos"], float(np.linalg.norm(pos - p[i], axis=1).max()))
        worst["rot"] = max(worst["rot"], float(rotation_angle(rot, r[i]).max()))
        worst["invalid"] += int((~kin.within_limits(res.joints)).sum())
        worst["unsolved"] += int((res.reasons != "").sum())
        # the generating joint vector should be among the solutions
        d = angle_diff(res.joints, q_true[i]).max(axis=1)
        best = np.full(hi - lo, np.inf)
        np.minimum.at(best, res.pose_index, d)
        worst["recovered"] += int((best < 1e-6).sum())

    log.info(
        "full poses: %d targets from FK of random valid joints; %d repeats in %d-pose chunks",
        N_POSES,
        REPEATS_FULL,
        CHUNK,
    )
    out = _chunked(
        N_POSES, "full poses", REPEATS_FULL, lambda lo, hi: kin.ik_pose(p[lo:hi], r[lo:hi]), check
    )
    whole = []
    for _ in range(REPEATS_FULL):
        t0 = time.perf_counter_ns()
        kin.ik_pose(p, r)
        whole.append(time.perf_counter_ns() - t0)
    fk_ns = []
    for _ in range(REPEATS_FULL):
        t0 = time.perf_counter_ns()
        kin.fk(q_true)
        fk_ns.append(time.perf_counter_ns() - t0)
    out.update(
        whole_batch_poses_per_s=N_POSES / (np.median(whole) / 1e9),
        whole_batch_us_per_pose=float(np.median(whole)) / N_POSES / 1e3,
        fk_poses_per_s=N_POSES / (np.median(fk_ns) / 1e9),
        max_pos_err_m=worst["pos"],
        max_rot_err_rad=worst["rot"],
        invalid=worst["invalid"],
        unsolved=worst["unsolved"],
        recovered_frac=worst["recovered"] / N_POSES,
    )
    out["ik_over_fk_time"] = out["fk_poses_per_s"] / out["whole_batch_poses_per_s"]
    return out


def bench_paper(kin: ArmKinematics) -> dict:
    p, pitch, roll = paper_targets(kin, N_POSES)
    # trust the fast closed-form FK only after it matches ArmKinematics.fk on a sample
    sample = kin.ik_pitch(p[:20], pitch[:20], roll[:20]).joints
    (pa, ra), (pb, rb) = closed_form_fk(kin.model, sample), kin.fk(sample)
    fk_gap = max(float(np.abs(pa - pb).max()), float(np.abs(ra - rb).max()))
    log.info(
        "closed-form FK agrees with ArmKinematics.fk to %.1e on %d solutions", fk_gap, len(sample)
    )
    worst = {"pos": 0.0, "pitch": 0.0, "roll": 0.0, "invalid": 0, "unsolved": 0}

    def check(lo, hi, res):
        pos, rot = closed_form_fk(kin.model, res.joints)
        i = res.pose_index + lo
        got_pitch, got_roll = approach_pitch_roll(rot)
        worst["pos"] = max(worst["pos"], float(np.linalg.norm(pos - p[i], axis=1).max()))
        worst["pitch"] = max(worst["pitch"], float(angle_diff(got_pitch, pitch[i]).max()))
        worst["roll"] = max(worst["roll"], float(angle_diff(got_roll, roll[i]).max()))
        worst["invalid"] += int((~kin.within_limits(res.joints)).sum())
        worst["unsolved"] += int((res.reasons != "").sum())

    out = _chunked(
        N_POSES,
        "paper mode (1 mm)",
        REPEATS_PAPER,
        lambda lo, hi: kin.ik_pitch(p[lo:hi], pitch[lo:hi], roll[lo:hi]),
        check,
    )
    out.update(
        max_pos_err_m=worst["pos"],
        max_rot_err_rad=max(worst["pitch"], worst["roll"]),
        invalid=worst["invalid"],
        unsolved=worst["unsolved"],
        closed_form_fk_gap=fk_gap,
    )
    return out


def run() -> dict:
    kin = kinematics()
    result = {f"full_{k}": v for k, v in bench_full(kin).items()}
    result.update({f"paper_{k}": v for k, v in bench_paper(kin).items()})
    f, pp = "full_", "paper_"
    print(
        f"[ik_batch] full pose: {result[f + 'whole_batch_poses_per_s']:,.0f} poses/s in one 100k "
        "call, "
        f"{result[f + 'poses_per_s']:,.0f} poses/s in 1k chunks, "
        f"{result[f + 'solutions_per_s']:,.0f} solutions/s; "
        f"max err {result[f + 'max_pos_err_m']:.1e} m / {result[f + 'max_rot_err_rad']:.1e} rad"
    )
    print(
        f"[ik_batch] paper mode: {result[pp + 'poses_per_s']:,.0f} poses/s, "
        f"{result[pp + 'solutions_per_s']:,.0f} solutions/s "
        f"({result[pp + 'solutions_per_pose']:.0f}/pose); "
        f"max err {result[pp + 'max_pos_err_m']:.1e} m / {result[pp + 'max_rot_err_rad']:.1e} rad"
    )
    return {k: float(v) for k, v in result.items()}


def rows(r: dict) -> list[tuple[str, ...]]:
    """(metric, median, p99, baseline / ratio, target, status) rows for the results table."""
    exact_full = r["full_max_pos_err_m"] <= TOL and r["full_max_rot_err_rad"] <= TOL
    exact_paper = r["paper_max_pos_err_m"] <= TOL and r["paper_max_rot_err_rad"] <= TOL
    return [
        (
            "full pose, one 100k call: poses/s",
            fmt(r["full_whole_batch_poses_per_s"]),
            "",
            f"FK of the same 100k: {fmt(r['full_fk_poses_per_s'])}/s; IK/FK time "
            f"{fmt(r['full_ik_over_fk_time'])}x",
            "",
            "",
        ),
        ("full pose, 1k chunks: poses/s", fmt(r["full_poses_per_s"]), "", "", "", ""),
        (
            "full pose, 1k chunks: solutions/s",
            fmt(r["full_solutions_per_s"]),
            "",
            f"{r['full_solutions_per_pose']:.2f} solutions/pose",
            "",
            "",
        ),
        (
            "full pose, 1k chunks: µs/pose",
            fmt(r["full_chunk_us_per_pose_p50"]),
            fmt(r["full_chunk_us_per_pose_p99"]),
            "",
            "",
            "",
        ),
        (
            "full pose: max position / rotation error",
            f"{r['full_max_pos_err_m']:.1e} m / {r['full_max_rot_err_rad']:.1e} rad",
            "",
            f"{r['full_unsolved']:.0f} unsolved, {r['full_invalid']:.0f} out of limits, "
            f"{100 * r['full_recovered_frac']:.2f}% recover the generating joints",
            "<= 1e-9",
            met(exact_full),
        ),
        ("paper mode (1 mm), 1k chunks: poses/s", fmt(r["paper_poses_per_s"]), "", "", "", ""),
        (
            "paper mode, 1k chunks: solutions/s",
            fmt(r["paper_solutions_per_s"]),
            "",
            f"{r['paper_solutions_per_pose']:.0f} solutions/pose",
            "",
            "",
        ),
        (
            "paper mode, 1k chunks: µs/pose",
            fmt(r["paper_chunk_us_per_pose_p50"]),
            fmt(r["paper_chunk_us_per_pose_p99"]),
            "",
            "",
            "",
        ),
        (
            "paper mode: max position / pitch-roll error",
            f"{r['paper_max_pos_err_m']:.1e} m / {r['paper_max_rot_err_rad']:.1e} rad",
            "",
            f"{r['paper_unsolved']:.0f} unsolved, {r['paper_invalid']:.0f} out of limits; "
            "closed-form FK "
            f"vs `fk` {r['paper_closed_form_fk_gap']:.1e}",
            "<= 1e-9",
            met(exact_paper),
        ),
    ]


if __name__ == "__main__":
    cli(run, __spec__.name)
