"""Certify that a whole leg keeps the margins, with few samples: pure numpy, no I/O.

`ArmChecker.check_path` samples a path every `resolution_m` of the worst-case sweep, which is
exact but many samples for a planner that tries dozens of legs. Here a leg is certified by
conservative advancement, in batches: every sample's clearance is exact (the signed distances
of `ArmChecker`), and no point of the arm moves farther than `sweep(qa, qb)` between two
samples, so a point between samples k and k+1 keeps the margin when

    slack_k + slack_{k+1} >= sweep_k,        slack = clearance - margin

(a point at sweep u from sample k has at least slack_k - u, and slack_{k+1} - (sweep_k - u)).
Between two bodies both move, so their slack counts half. Intervals not yet certified are
halved until they are, or until one is shorter than `min_step_m` (then the leg is refused as
grazing the margin: conservative), or a sample lies below a margin (a real collision).

The sweep bound of a straight joint line, tighter than `checker.lever_arms` for a planner's
moves: both sliders moving together translate the whole arm 1 m per m; the split (the sliders
moving apart by 2 delta) moves the carriages and bar feet delta and everything above the gear
axes (half / lift) delta vertically, where half / lift is largest at the leg's wider end (the
spacing is linear along the leg); joints 1-4 move points at most their reach out along the arm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid_arm.collision.checker import ArmChecker, ObstacleArrays
from hybrid_arm.collision.geometry import BODIES, SELF_PAIRS

COARSE_STEP_M = 0.03  # the first pass: one sample per 30 mm of sweep
MIN_STEP_M = 2e-4  # an interval this short still not certified is refused (grazing)
MAX_SAMPLES = 4000  # per leg; more means a leg grazing the margin for its whole length


@dataclass(frozen=True)
class LegCheck:
    """A leg's verdict: certified or not, the smallest sampled clearance to an obstacle, and
    where the leg first fails (the body, the obstacle or other body, the parameter t)."""

    ok: bool
    clearance_m: float
    body: str = ""
    other: str = ""
    t: float = 0.0
    self_collision: bool = False
    samples: int = 0

    def describe(self) -> str:
        what = f"the arm's {self.other}" if self.self_collision else f"obstacle {self.other!r}"
        return f"{self.body} within {self.clearance_m * 1000:.1f} mm of {what}"


class LegCertifier:
    """Certifies straight joint legs (and sampled curves) against one world and the arm."""

    def __init__(self, checker: ArmChecker, obstacles: ObstacleArrays, margin_m=None, self_m=None):
        self.checker, self.obs = checker, obstacles
        g, m = checker.geometry, checker.model
        self.margin = g.margin_m if margin_m is None else margin_m
        self.self_margin = g.self_margin_m if self_m is None else self_m
        self.levers = checker.lever_arms[2:]
        self.e2, self.d1 = m.e2_m, m.d1_m
        self.samples = 0  # configurations evaluated, over the certifier's life

    # ------------------------------------------------------------------ clearances
    def slack(self, q: np.ndarray):
        """(slack (N,), obstacle clearance (N,), self clearance (N,)) at configurations q."""
        self.samples += len(q)
        d_self = self.checker.self_distances(q).min(axis=1)
        if self.obs.ids:
            d_obs = self.checker.obstacle_distances(q, self.obs).min(axis=(1, 2))
        else:
            d_obs = np.full(len(q), np.inf)
        slack = np.minimum(d_obs - self.margin, (d_self - self.self_margin) / 2)
        return slack, d_obs, d_self

    def sweep(self, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
        """(N,) bound on how far any capsule point moves along straight lines qa -> qb."""
        dq = qb - qa
        common = np.abs(dq[:, 0] + dq[:, 1]) / 2
        split = np.abs(dq[:, 1] - dq[:, 0]) / 2
        spacing = np.maximum(qa[:, 1] - qa[:, 0], qb[:, 1] - qb[:, 0])
        half = np.abs(spacing - self.e2) / 2
        lift = np.sqrt(np.maximum(self.d1**2 - half**2, 1e-12))
        return common + split * np.maximum(1.0, half / lift) + np.abs(dq[:, 2:]) @ self.levers

    # ------------------------------------------------------------------ legs
    def joint_leg(self, qa: np.ndarray, qb: np.ndarray) -> LegCheck:
        """Certify the straight joint line qa -> qb."""
        qa, qb = np.asarray(qa, float), np.asarray(qb, float)
        return self.curve(lambda t: qa + t[:, None] * (qb - qa), self.sweep(qa[None], qb[None])[0])

    def curve(self, q_of, total_sweep: float, extra=None) -> LegCheck:
        """Certify q_of(t), t in [0, 1] (q_of maps (N,) -> (N, 6)); `extra(qa, qb)` adds to the
        sweep between samples (a curve's stray from its chords)."""
        n0 = int(min(max(np.ceil(total_sweep / COARSE_STEP_M), 1), 256))
        t = np.linspace(0.0, 1.0, n0 + 1)
        q = q_of(t)
        slack, d_obs, d_self = self.slack(q)
        while True:
            bad = np.flatnonzero(slack < 0)
            if len(bad):
                return self._failure(q[bad[0]], t[bad[0]], len(t))
            sw = self.sweep(q[:-1], q[1:])
            if extra is not None:
                sw = sw + extra(q[:-1], q[1:])
            open_ = slack[:-1] + slack[1:] < sw
            if not open_.any():
                return LegCheck(True, float(d_obs.min()), samples=len(t))
            k = np.flatnonzero(open_)
            shortest = (t[k + 1] - t[k]).min() * max(total_sweep, 1e-9)
            if shortest < MIN_STEP_M or len(t) > MAX_SAMPLES:
                j = k[np.argmin(slack[k])]
                return self._failure(q[j], t[j], len(t), grazing=True)
            t_new = (t[k] + t[k + 1]) / 2
            q_new = q_of(t_new)
            s_new, o_new, f_new = self.slack(q_new)
            order = np.argsort(np.concatenate([t, t_new]), kind="stable")
            t = np.concatenate([t, t_new])[order]
            q = np.concatenate([q, q_new])[order]
            slack = np.concatenate([slack, s_new])[order]
            d_obs = np.concatenate([d_obs, o_new])[order]
            d_self = np.concatenate([d_self, f_new])[order]

    def _failure(self, q: np.ndarray, t: float, samples: int, grazing=False) -> LegCheck:
        """The leg's verdict at its worst configuration q: the body and what it comes near."""
        q = q[None]
        d_self = self.checker.self_distances(q)[0]
        p = int(np.argmin(d_self))
        self_slack = (d_self[p] - self.self_margin) / 2
        if self.obs.ids:
            d = self.checker.obstacle_distances(q, self.obs)[0]
            body, j = np.unravel_index(np.argmin(d), d.shape)
            if d[body, j] - self.margin <= self_slack:
                clear = float(d[body, j])
                return LegCheck(
                    False, clear, BODIES[body], self.obs.ids[j], float(t), False, samples
                )
        pair = SELF_PAIRS[p]
        return LegCheck(False, float(d_self[p]), pair[1], pair[0], float(t), True, samples)
