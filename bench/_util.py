"""Shared pieces: pose generation, statistics, progress bars, an independent closed-form FK."""

from __future__ import annotations

import argparse
import cProfile
import gc
import json
import logging
import pstats
from collections.abc import Callable

import numpy as np
from rich.console import Console
from rich.logging import RichHandler
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from common.config import ArmModel, load_arm_model
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.testing import free_port  # noqa: F401 (the benchmarks' free port is the tests')

SEED = 20240601
console = Console(stderr=True)


def setup_logging() -> None:
    logging.basicConfig(
        level=logging.INFO, format="%(message)s", handlers=[RichHandler(console=console)]
    )


def cli(run: Callable[[], dict], prog: str) -> None:
    """`python -m bench.<name> [--json FILE]`: run one benchmark, optionally save its numbers."""
    parser = argparse.ArgumentParser(prog=f"python -m {prog}")
    parser.add_argument("--json", metavar="FILE", help="write the result dict to FILE")
    args = parser.parse_args()
    setup_logging()
    result = run()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f)


def kinematics() -> ArmKinematics:
    return ArmKinematics(load_arm_model())


def progress() -> Progress:
    """A rich progress bar on stderr that disappears when done."""
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    )


def stats_us(samples_ns) -> tuple[float, float]:
    """(median, p99) in microseconds of durations in nanoseconds."""
    a = np.asarray(samples_ns, dtype=float) / 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


# ---------------------------------------------------------------------------- targets
def random_joints(kin: ArmKinematics, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 6) joint vectors uniform within the joint limits that satisfy the carriage constraints.

    slider2 is drawn as slider1 plus a spacing uniform in the allowed range, then rows outside
    any limit are rejected, so every row is a valid configuration of the real arm.
    """
    m = kin.model
    out, have = [], 0
    while have < n:
        q = rng.uniform(kin.lower, kin.upper, size=(2 * n, 6))
        q[:, 1] = q[:, 0] + rng.uniform(m.min_carriage_spacing_m, m.max_carriage_spacing_m, 2 * n)
        q = q[kin.within_limits(q)]
        out.append(q)
        have += len(q)
    return np.concatenate(out)[:n]


def full_poses(kin: ArmKinematics, n: int, seed: int = SEED):
    """(joints, positions, rotations) of n reachable full poses: FK of random valid joints."""
    q = random_joints(kin, n, np.random.default_rng(seed))
    p, r = kin.fk(q)
    return q, p, r


def paper_targets(kin: ArmKinematics, n: int, seed: int = SEED + 1):
    """(positions, pitch, roll) of n reachable targets in the paper's mode.

    Position and approach pitch come from FK of random valid joints; the tool roll is drawn
    uniformly (joint 4 turns the tool about the approach axis without moving P).
    """
    rng = np.random.default_rng(seed)
    q = random_joints(kin, n, rng)
    p, r = kin.fk(q)
    pitch, _ = approach_pitch_roll(r)
    return p, pitch, rng.uniform(-np.pi, np.pi, n)


# ---------------------------------------------------------------------------- checks
def closed_form_fk(model: ArmModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tool position (N, 3) and rotation (N, 3, 3), elementwise (about 10x faster than `fk`).

    Written out from Table I: R = Rz(phi) Rx90 Rz(t3) Rx90 Rz(t4) with phi = t1 + t2, and
    P = C + d2 (c1, s1, 0) + d3 (c_phi, s_phi, 0) + d4 (s3 c_phi, s3 s_phi, -c3).
    `ik_batch` checks it against `ArmKinematics.fk` on a sample before trusting it.
    """
    m = model
    s1, s2, t1, t2, t3, t4 = q.T
    half = (s2 - s1 - m.e2_m) / 2
    cz = m.h_m + m.e1_m + np.sqrt(m.d1_m**2 - half**2)
    cx = m.e3_m + (s1 + s2) / 2
    phi = t1 + t2
    cp, sp, c3, sn3, c4, sn4 = (
        np.cos(phi),
        np.sin(phi),
        np.cos(t3),
        np.sin(t3),
        np.cos(t4),
        np.sin(t4),
    )
    reach = m.d3_m + m.d4_m * sn3
    p = np.stack(
        [
            cx + m.d2_m * np.cos(t1) + reach * cp,
            m.e4_m + m.d2_m * np.sin(t1) + reach * sp,
            cz - m.d4_m * c3,
        ],
        axis=1,
    )
    row0 = np.stack([c3 * c4, -c3 * sn4, sn3], axis=1)  # rows of Rx90 Rz(t3) Rx90 Rz(t4)
    row1 = np.stack([-sn4, -c4, np.zeros_like(c4)], axis=1)
    row2 = np.stack([sn3 * c4, -sn3 * sn4, -c3], axis=1)
    r = np.stack(
        [cp[:, None] * row0 - sp[:, None] * row1, sp[:, None] * row0 + cp[:, None] * row1, row2],
        axis=1,
    )
    return p, r


def approach_pitch_roll(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pitch and roll as `ik_pitch` defines them, measured from rotations (N, 3, 3).

    pitch: elevation of the approach axis (tool z) above the horizontal plane.
    roll: angle of tool x from the upward unit vector perpendicular to the approach axis in
    its vertical plane, positive about the approach axis.
    """
    a, x = r[:, :, 2], r[:, :, 0]
    pitch = np.arctan2(a[:, 2], np.hypot(a[:, 0], a[:, 1]))
    up = np.array([0.0, 0.0, 1.0]) - a[:, 2:3] * a
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    roll = np.arctan2(np.einsum("ij,ij->i", np.cross(up, x), a), np.einsum("ij,ij->i", up, x))
    return pitch, roll


def angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| wrapped into [0, pi]."""
    return np.abs(np.remainder(a - b + np.pi, 2 * np.pi) - np.pi)


def fmt(value: float, digits: int = 3) -> str:
    """A number for the table: 3 significant digits, thousands separators for big ones."""
    if value != value:  # NaN
        return "n/a"
    if abs(value) >= 100:
        return f"{value:,.0f}"
    if value != 0 and abs(value) < 1e-3:
        return f"{value:.1e}"
    return f"{value:.{digits}g}"


def met(ok: bool) -> str:
    return "met" if ok else "**not met**"


# ---------------------------------------------------------------------------- profiles
def profile_top(
    fn: Callable[[], object], top: int, calls: int = 1
) -> list[tuple[str, float, float, int]]:
    """cProfile of `calls` runs of fn() with the GC off: (function, own ms, cumulative ms, calls),
    the `top` functions by own time, times per run of fn."""
    prof = cProfile.Profile()
    gc.collect()
    gc.disable()
    try:
        for _ in range(calls):
            prof.runcall(fn)
    finally:
        gc.enable()
    rows = []
    for (file, line, func), (_, ncalls, tottime, cumtime, _) in pstats.Stats(prof).stats.items():
        short = file.split("/main/")[-1] if "/main/" in file else file.rsplit("/", 1)[-1]
        rows.append(
            (
                f"{short}:{line}({func})",
                tottime * 1e3 / calls,
                cumtime * 1e3 / calls,
                ncalls // calls,
            )
        )
    rows.sort(key=lambda r: -r[1])
    return rows[:top]


def profile_entries(top) -> dict[str, float]:
    """Profile rows as result-dict numbers: `profile <function> own_ms|cum_ms|calls`."""
    out = {}
    for name, own, cum, calls in top:
        (
            out[f"profile {name} own_ms"],
            out[f"profile {name} cum_ms"],
            out[f"profile {name} calls"],
        ) = own, cum, calls
    return out


def profile_rows(r: dict) -> list[tuple[str, str, str, str]]:
    """(function, own ms, cumulative ms, calls) back from a result dict, for a markdown table."""
    names = [
        k[len("profile ") : -len(" own_ms")]
        for k in r
        if k.startswith("profile ") and k.endswith(" own_ms")
    ]
    return [
        (
            f"`{n}`",
            f"{r[f'profile {n} own_ms']:.3g}",
            f"{r[f'profile {n} cum_ms']:.3g}",
            f"{r[f'profile {n} calls']:.0f}",
        )
        for n in names
    ]
