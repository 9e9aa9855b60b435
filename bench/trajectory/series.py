"""Recorded streams as arrays, and the geometry and statistics the cases compute from them."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import numpy as np

from common.messages import JointCommand, JointState

if TYPE_CHECKING:
    from bench.trajectory.harness import Recorder

log = logging.getLogger(__name__)

SMOOTH = 5  # samples in the moving average of measured speeds


# ---------------------------------------------------------------------------- series and geometry
def state_series(rec: Recorder, window: slice) -> dict[str, np.ndarray]:
    msgs = [JointState.from_bytes(p) for _, p in rec.states[window]]
    return {
        "t": np.array([m.stamp_ns for m in msgs], dtype=float) / 1e9,
        "q": np.array([m.position for m in msgs], dtype=float).reshape(-1, 6),
        "qd": np.array([m.velocity for m in msgs], dtype=float).reshape(-1, 6),
    }


def setpoint_series(rec: Recorder, window: slice) -> dict[str, np.ndarray]:
    raw = rec.setpoints[window]
    msgs = [JointCommand.from_bytes(p) for _, p in raw]
    return {
        "t": np.array([m.stamp_ns for m in msgs], dtype=float) / 1e9,
        "seq": np.array([m.seq for m in msgs], dtype=np.int64),
        "q": np.array([m.position for m in msgs], dtype=float).reshape(-1, 6),
        "qd": np.array([m.velocity for m in msgs], dtype=float).reshape(-1, 6),
        "arrival_ns": np.array([a for a, _ in raw], dtype=np.int64),
    }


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
    return tm[SMOOTH // 2 : SMOOTH // 2 + len(smooth)], smooth


def moving_average(x: np.ndarray, n: int = SMOOTH) -> np.ndarray:
    return np.convolve(x, np.ones(n) / n, mode="valid") if len(x) >= n else x


def distribution(x_m: np.ndarray, prefix: str) -> dict[str, float]:
    """RMS, p50, p99, max of distances in metres, as mm."""
    mm = np.asarray(x_m, float) * 1e3
    if not len(mm):
        return {f"{prefix}_{k}": float("nan") for k in ("rms_mm", "p50_mm", "p99_mm", "max_mm")}
    return {
        f"{prefix}_rms_mm": float(np.sqrt(np.mean(mm**2))),
        f"{prefix}_p50_mm": float(np.median(mm)),
        f"{prefix}_p99_mm": float(np.percentile(mm, 99)),
        f"{prefix}_max_mm": float(mm.max()),
    }


def bridge_numbers(rec: Recorder) -> dict[str, float]:
    """The bridge's own 1 s reports over the case: cycle rate and overruns."""
    rates = [s["rate_hz"] for s in rec.stats] or [float("nan")]
    overruns = [s["overruns"] for s in rec.stats] or [0]
    return {
        "bridge_rate_hz_p50": float(np.median(rates)),
        "bridge_rate_hz_min": float(np.min(rates)),
        "bridge_rate_hz_max": float(np.max(rates)),
        "bridge_reports": float(len(rec.stats)),
        "bridge_overruns": float(overruns[-1] - overruns[0]),
        "bridge_period_max_ms": float(
            max((s["period_max_us"] for s in rec.stats), default=float("nan")) / 1e3
        ),
    }
