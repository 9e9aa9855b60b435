"""Benchmark 2: the same chain in roboticstoolbox-python, its C++ `ik_LM` against our IK.

The RTB model is an ETS: the parallel part as a prismatic joint along the rail (tx = C_x) and a
vertical one (tz = C_z), then Table I in modified DH. The carriage pair (slider1, slider2)
maps one to one to (C_x, C_z); RTB gets box limits on C_x, C_z that contain every valid
carriage configuration, and its solutions are mapped back and checked against the real
constraints. In RTB 1.x `ik_LM` is the C++ Levenberg-Marquardt solver (`IK_LM_c` in
`_fknm_c`); `ikine_LM` is the Python one. It starts at a fixed q0 (the middle of the limits)
and makes up to `slimit` = 100 random restarts itself.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import roboticstoolbox as rtb
from roboticstoolbox import ET

from bench._util import cli, fmt, full_poses, kinematics, met, progress, random_joints, stats_us
from common.config import ArmModel
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.rotations import rotation_angle

log = logging.getLogger(__name__)

N_POSES = 100_000  # our batch
N_RTB = 3000  # poses solved one by one, by RTB and by our single-pose call
N_FK_CHECK = 2000
REPEATS = 5
TARGET_RATIO = 100.0


def _lift(m: ArmModel, spacing: float) -> float:
    return m.h_m + m.e1_m + math.sqrt(m.d1_m**2 - ((spacing - m.e2_m) / 2) ** 2)


def build_robot(kin: ArmKinematics) -> rtb.Robot:
    m, lo, hi = kin.model, kin.lower, kin.upper
    cx = [
        m.e3_m + lo[0] + m.min_carriage_spacing_m / 2,
        m.e3_m + hi[1] - m.min_carriage_spacing_m / 2,
    ]
    cz = [_lift(m, m.max_carriage_spacing_m), _lift(m, m.min_carriage_spacing_m)]
    rz = [[lo[k], hi[k]] for k in range(2, 6)]
    ets = (
        ET.tx(qlim=cx)
        * ET.ty(m.e4_m)
        * ET.tz(qlim=cz)  # platform C
        * ET.Rz(qlim=rz[0])  # link1 Rz(q1)
        * ET.tx(m.d2_m)
        * ET.Rz(qlim=rz[1])  # link2 tx(d2) Rz(q2)
        * ET.Rx(math.pi / 2)
        * ET.tx(m.d3_m)
        * ET.Rz(qlim=rz[2])  # link3
        * ET.Rx(math.pi / 2)
        * ET.Rz(qlim=rz[3])
        * ET.tz(m.d4_m)
    )  # link4, P
    return rtb.Robot(ets, name="hybrid_arm")


def to_rtb(kin: ArmKinematics, q: np.ndarray) -> np.ndarray:
    c = kin.platform(q[:, 0], q[:, 1])
    return np.column_stack([c[:, 0], c[:, 2], q[:, 2:]])


def from_rtb(m: ArmModel, qr: np.ndarray) -> np.ndarray:
    vert = qr[:, 1] - m.h_m - m.e1_m
    spacing = m.e2_m + 2 * np.sqrt(np.maximum(m.d1_m**2 - vert**2, 0.0))
    s1 = qr[:, 0] - m.e3_m - spacing / 2
    return np.column_stack([s1, s1 + spacing, qr[:, 2:]])


def _solve_rtb(kin, solve, targets, label, bar) -> dict:
    task = bar.add_task(label, total=len(targets))
    times, sols = [], []
    for tep in targets:
        t0 = time.perf_counter_ns()
        sol = solve(tep)
        times.append(time.perf_counter_ns() - t0)
        sols.append(sol)
        bar.advance(task)
    ok = np.array([s.success for s in sols])
    q = from_rtb(kin.model, np.array([s.q for s in sols]))
    pos, rot = kin.fk(q)
    pos_err = np.linalg.norm(pos - targets[:, :3, 3], axis=1)
    rot_err = rotation_angle(rot, targets[:, :3, :3])
    med, p99 = stats_us(times)
    return {
        "us_p50": med,
        "us_p99": p99,
        "us_mean": float(np.mean(times)) / 1e3,
        "success": float(ok.mean()),
        "valid_for_arm": float((ok & kin.within_limits(q)).mean()),
        "residual_p50": float(np.median([s.residual for s in sols])),
        "pos_err_max_m": float(pos_err[ok].max()),
        "rot_err_max_rad": float(rot_err[ok].max()),
        "searches_mean": float(np.mean([s.searches for s in sols])),
    }


def run() -> dict:
    kin = kinematics()
    robot = build_robot(kin)
    out: dict[str, float] = {}

    # the model: RTB fkine must equal our FK
    q = random_joints(kin, N_FK_CHECK, np.random.default_rng(7))
    t = np.array(robot.fkine(to_rtb(kin, q)).A)
    p, r = kin.fk(q)
    out["fk_gap"] = float(max(np.abs(t[:, :3, 3] - p).max(), np.abs(t[:, :3, :3] - r).max()))
    log.info("RTB model %s: fkine matches our FK to %.1e", robot.ets(), out["fk_gap"])

    _, p, r = full_poses(kin, N_POSES)
    targets = np.zeros((N_RTB, 4, 4))
    targets[:, :3, :3], targets[:, :3, 3], targets[:, 3, 3] = r[:N_RTB], p[:N_RTB], 1.0
    q0 = robot.qlim.mean(axis=0)
    ets = robot.ets()
    variants = {
        "rtb": lambda tep: robot.ik_LM(tep, q0=q0),
        "rtb_tight": lambda tep: robot.ik_LM(tep, q0=q0, tol=1e-12),
        "rtb_ets": lambda tep: ets.ik_LM(tep, q0=q0),
    }
    with progress() as bar:
        for name, solve in variants.items():
            for k, v in _solve_rtb(kin, solve, targets, f"RTB {name}", bar).items():
                out[f"{name}_{k}"] = v

        # ours, one pose per call on the same poses
        task = bar.add_task("ours, single pose", total=N_RTB)
        times, worst = [], 0.0
        for i in range(N_RTB):
            t0 = time.perf_counter_ns()
            res = kin.ik_pose(p[i : i + 1], r[i : i + 1])
            times.append(time.perf_counter_ns() - t0)
            pos, rot = kin.fk(res.joints)
            worst = max(
                worst,
                float(np.linalg.norm(pos - p[i], axis=1).max()),
                float(rotation_angle(rot, r[i]).max()),
            )
            bar.advance(task)
    out["ours_single_us_p50"], out["ours_single_us_p99"] = stats_us(times)
    out["ours_single_max_err"] = worst

    # ours, batch: one call on 100k poses, and 1k-pose chunks for a distribution
    whole, chunks = [], []
    for _ in range(REPEATS):
        t0 = time.perf_counter_ns()
        res = kin.ik_pose(p, r)
        whole.append(time.perf_counter_ns() - t0)
    out["ours_solutions_per_pose"] = len(res.joints) / N_POSES
    for lo in range(0, N_POSES, 1000):
        t0 = time.perf_counter_ns()
        kin.ik_pose(p[lo : lo + 1000], r[lo : lo + 1000])
        chunks.append((time.perf_counter_ns() - t0) / 1000)
    out["ours_batch_us"] = float(np.median(whole)) / N_POSES / 1e3
    out["ours_chunk_us_p50"], out["ours_chunk_us_p99"] = stats_us(chunks)
    out["ratio_batch"] = out["rtb_us_p50"] / out["ours_batch_us"]
    out["ratio_chunk"] = out["rtb_us_p50"] / out["ours_chunk_us_p50"]
    out["ratio_chunk_p99"] = out["rtb_us_p99"] / out["ours_chunk_us_p99"]
    out["ratio_single"] = out["rtb_us_p50"] / out["ours_single_us_p50"]
    out["ratio_batch_mean"] = out["rtb_us_mean"] / out["ours_batch_us"]
    print(
        f"[rtb_compare] RTB ik_LM {out['rtb_us_p50']:.1f} µs/solve (p99 {out['rtb_us_p99']:.0f}), "
        f"success {100 * out['rtb_success']:.1f}%; ours {out['ours_batch_us']:.2f} µs/pose in a "
        "100k batch "
        f"({out['ratio_batch']:.0f}x), {out['ours_single_us_p50']:.0f} µs single "
        f"({out['ratio_single']:.2f}x)"
    )
    return out


def rows(r: dict) -> list[tuple[str, ...]]:
    def rtb_row(name, label):
        return (
            label,
            fmt(r[f"{name}_us_p50"]) + " µs",
            fmt(r[f"{name}_us_p99"]) + " µs",
            f"mean {fmt(r[f'{name}_us_mean'])} µs; success {100 * r[f'{name}_success']:.1f}%, "
            f"valid for the arm {100 * r[f'{name}_valid_for_arm']:.1f}%, "
            f"residual p50 {r[f'{name}_residual_p50']:.1e}, max err "
            f"{r[f'{name}_pos_err_max_m']:.1e} m / "
            f"{r[f'{name}_rot_err_max_rad']:.1e} rad, {r[f'{name}_searches_mean']:.2f} searches",
            "",
            "",
        )

    return [
        (
            "RTB fkine vs our FK (2000 random joints)",
            f"{r['fk_gap']:.1e}",
            "",
            "max abs difference",
            "equal",
            met(r["fk_gap"] < 1e-12),
        ),
        rtb_row("rtb", "RTB `robot.ik_LM` (C++, tol 1e-6), per solve [baseline]"),
        rtb_row("rtb_tight", "RTB `robot.ik_LM`, tol 1e-12, per solve"),
        rtb_row("rtb_ets", "RTB `robot.ets().ik_LM` (no SE3 wrapper), per solve"),
        (
            "ours, 100k batch: time / poses",
            fmt(r["ours_batch_us"]) + " µs",
            "",
            f"**{fmt(r['ratio_batch'])}x** faster than RTB p50 ({fmt(r['ratio_batch_mean'])}x vs "
            "RTB mean); "
            f"and every solution ({r['ours_solutions_per_pose']:.2f}/pose) where RTB gives one",
            f">= {TARGET_RATIO:.0f}x",
            met(r["ratio_batch"] >= TARGET_RATIO),
        ),
        (
            "ours, 1k-pose batches: time / poses",
            fmt(r["ours_chunk_us_p50"]) + " µs",
            fmt(r["ours_chunk_us_p99"]) + " µs",
            f"{fmt(r['ratio_chunk'])}x (p50), {fmt(r['ratio_chunk_p99'])}x (p99)",
            f">= {TARGET_RATIO:.0f}x",
            met(r["ratio_chunk"] >= TARGET_RATIO),
        ),
        (
            "ours, one pose per call",
            fmt(r["ours_single_us_p50"]) + " µs",
            fmt(r["ours_single_us_p99"]) + " µs",
            f"{fmt(r['ratio_single'])}x; max err {r['ours_single_max_err']:.1e} (all solutions "
            "exact)",
            "(info)",
            "",
        ),
    ]


if __name__ == "__main__":
    cli(run, __spec__.name)
