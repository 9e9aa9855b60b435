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
SCREEN_POINTS = (0.5, 0.25, 0.75)  # where `screen` looks first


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
    where: np.ndarray | None = None  # the configuration it fails at (a screen's verdict)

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
        d_obs, d_self = self.checker.clearances(q, self.obs)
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

    def screen(self, starts: np.ndarray, ends: np.ndarray) -> list[LegCheck | None]:
        """A cheap first look at many straight legs at once (starts, ends (L, 6)): each leg
        sampled at SCREEN_POINTS in one batch; a sample below a margin is a real collision, so
        such a leg is refused (LegCheck, not ok, `where` its configuration); None: not refused
        (yet to certify)."""
        t = np.asarray(SCREEN_POINTS)
        q = (starts[:, None] + t[None, :, None] * (ends - starts)[:, None]).reshape(-1, 6)
        slack, d_obs, _ = self.slack(q)
        slack, d_obs, q = slack.reshape(len(starts), -1), d_obs.reshape(len(starts), -1), q
        out: list[LegCheck | None] = []
        for k in range(len(starts)):
            bad = np.flatnonzero(slack[k] < 0)
            if not len(bad):
                out.append(None)
                continue
            j = bad[0]
            where = q[k * len(t) + j]
            out.append(LegCheck(False, float(d_obs[k, j]), t=float(t[j]), where=where))
        return out

    def explain(self, check: LegCheck) -> LegCheck:
        """A screen's verdict with the body and what it comes near filled in."""
        if check.body or check.where is None:
            return check
        return self._failure(check.where, check.t, check.samples)

    # ------------------------------------------------------------------ legs
    def joint_leg(self, qa: np.ndarray, qb: np.ndarray) -> LegCheck:
        """Certify the straight joint line qa -> qb."""
        return self.joint_legs([(qa, qb)])[0]

    def joint_legs(self, legs) -> list[LegCheck]:
        """Certify straight joint lines [(qa, qb), ...] together (one batch per pass)."""
        curves = []
        for qa, qb in legs:
            qa, qb = np.asarray(qa, float), np.asarray(qb, float)
            total = float(self.sweep(qa[None], qb[None])[0])
            curves.append(_Curve(lambda t, qa=qa, qb=qb: qa + t[:, None] * (qb - qa), total))
        return self._run(curves)

    def curve(self, q_of, total_sweep: float, extra=None) -> LegCheck:
        """Certify q_of(t), t in [0, 1] (q_of maps (N,) -> (N, 6)); `extra(qa, qb)` adds to the
        sweep between samples (a curve's stray from its chords)."""
        return self._run([_Curve(q_of, total_sweep, extra)])[0]

    def curves(self, specs) -> list[LegCheck]:
        """Certify curves [(q_of, total_sweep, extra), ...] together (see `curve`)."""
        return self._run([_Curve(*spec) for spec in specs])

    def explain_at(self, q: np.ndarray) -> LegCheck:
        """The verdict of one configuration: its nearest obstacle or body, and the clearance."""
        return self._failure(np.asarray(q, float), 0.0, 1)

    def _run(self, curves: list[_Curve]) -> list[LegCheck]:
        """Advance every curve pass by pass, each pass's new samples in one batch."""
        pending = [(c, c.first()) for c in curves]
        while pending:
            qs = [c.q_of(t) for c, t in pending]
            slack, d_obs, _ = self.slack(np.concatenate(qs))
            bounds = np.cumsum([0] + [len(q) for q in qs])
            nxt = []
            for k, ((c, t), q) in enumerate(zip(pending, qs)):
                part = slice(bounds[k], bounds[k + 1])
                t_new = c.absorb(t, q, slack[part], d_obs[part], self)
                if t_new is not None:
                    nxt.append((c, t_new))
            pending = nxt
        return [c.result for c in curves]

    def _failure(self, q: np.ndarray, t: float, samples: int) -> LegCheck:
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


class _Curve:
    """One curve's certification state: its samples so far, sorted by t, and its verdict."""

    def __init__(self, q_of, total_sweep: float, extra=None):
        self.q_of, self.total, self.extra = q_of, total_sweep, extra
        self.t = np.zeros(0)
        self.q = np.zeros((0, 6))
        self.slack = self.d_obs = np.zeros(0)
        self.result = LegCheck(False, 0.0)

    def first(self) -> np.ndarray:
        n0 = int(min(max(np.ceil(self.total / COARSE_STEP_M), 1), 256))
        return np.linspace(0.0, 1.0, n0 + 1)

    def absorb(self, t_new, q_new, s_new, o_new, cert: LegCertifier) -> np.ndarray | None:
        """Take a pass's samples; the next pass's parameters, or None once decided."""
        order = np.argsort(np.concatenate([self.t, t_new]), kind="stable")
        self.t = np.concatenate([self.t, t_new])[order]
        self.q = np.concatenate([self.q, q_new])[order]
        self.slack = np.concatenate([self.slack, s_new])[order]
        self.d_obs = np.concatenate([self.d_obs, o_new])[order]
        t, q, slack = self.t, self.q, self.slack
        bad = np.flatnonzero(~(slack >= 0))  # NaN (a curve off its branch) is a failure too
        if len(bad) and np.isnan(q[bad[0]]).any():
            self.result = LegCheck(False, float("nan"), "the end point", "its IK branch's end")
            return None
        if len(bad):
            self.result = cert._failure(q[bad[0]], t[bad[0]], len(t))
            return None
        sweep = cert.sweep(q[:-1], q[1:])
        if self.extra is not None:
            sweep = sweep + self.extra(q[:-1], q[1:])
        k = np.flatnonzero(slack[:-1] + slack[1:] < sweep)
        if not len(k):
            self.result = LegCheck(True, float(self.d_obs.min()), samples=len(t))
            return None
        shortest = (t[k + 1] - t[k]).min() * max(self.total, 1e-9)
        if shortest < MIN_STEP_M or len(t) > MAX_SAMPLES:
            j = k[np.argmin(slack[k])]
            self.result = cert._failure(q[j], t[j], len(t))
            return None
        return (t[k] + t[k + 1]) / 2
