"""The reach planner's search: rank (solution, route) pairs by an estimated duration and
certify them in that order; the first whose legs all keep the margins wins. Pure numpy.

Duration model (`leg_duration`): every leg is rest to rest and phase-synchronized, so it lasts
as long as its slowest joint: d / v + v / a for a joint that reaches its velocity limit, else
2 sqrt(d / a) (the jerk limit adds a little to both, the same for every route).
"""

from __future__ import annotations

import heapq
import itertools

import numpy as np

from hybrid_arm.collision.certify import LegCertifier, LegCheck
from hybrid_arm.collision.reach_routes import Route, routes
from hybrid_arm.collision.reach_targets import Approach, Solutions, approach_of
from hybrid_arm.collision.reach_types import JointLeg, LinearLeg, NoPath, ReachPlan
from hybrid_arm.kinematics.core import ArmKinematics

MAX_CANDIDATES = 4  # solutions whose routes are tried (the cheapest, spread along the rail)
BUCKET_M = 0.1  # the family is thinned to one solution per 100 mm of slider1 and branch
SCREEN_AFTER = 4  # the cheapest routes are certified at once; the rest screened first, by
SCREEN_BATCH = 24  # batches of this many routes
MAX_FAMILY = 120  # the family's solutions screened at the target, at most (subsampled)
MAX_APPROACHES = 24  # candidates whose approach is certified, at most
MAX_LEG_CHECKS = 160  # legs certified per plan, at most: a refusal's cost is bounded


def leg_duration(qa: np.ndarray, qb: np.ndarray, lim) -> np.ndarray:
    """(N,) estimated rest-to-rest duration of straight joint legs qa -> qb (N, 6)."""
    d = np.abs(np.asarray(qb) - np.asarray(qa))
    v, a = lim.velocity, lim.acceleration
    cruise = d >= v * v / a
    t = np.where(cruise, d / v + v / a, 2 * np.sqrt(d / a))
    return t.max(axis=-1)


def pick_candidates(found: Solutions, q0: np.ndarray, lim) -> np.ndarray:
    """The solutions in the order to try them: the family subsampled to at most MAX_FAMILY,
    then spread out: the cheapest of every bucket (100 mm of slider1, IK branch) first, then the
    second cheapest of every bucket, and so on; each round cheapest first by the straight
    move's estimated duration. A full pose's few solutions: cheapest first."""
    q = found.joints
    if len(q) > MAX_FAMILY:
        q = q[:: int(np.ceil(len(q) / MAX_FAMILY))]
    cost = leg_duration(q0[None], q, lim)
    if not found.family:
        return q[np.argsort(cost, kind="stable")]
    key = np.stack(
        [np.floor(q[:, 0] / BUCKET_M), np.sign(q[:, 4]), np.sign(np.sin(q[:, 3]))], axis=1
    )
    order = np.lexsort((cost, *key.T[::-1]))
    new_bucket = np.ones(len(order), dtype=bool)
    new_bucket[1:] = (np.diff(key[order], axis=0) != 0).any(axis=1)
    starts = np.flatnonzero(new_bucket)
    rank = np.arange(len(order)) - starts[np.cumsum(new_bucket) - 1]
    final = order[np.lexsort((cost[order], rank))]
    return q[final]


class Search:
    """One plan's state: the certifier, memoized leg verdicts, and the best failure seen."""

    def __init__(self, kin: ArmKinematics, cert: LegCertifier, q0: np.ndarray, lim):
        self.kin, self.cert, self.q0, self.lim = kin, cert, q0, lim
        self.memo: dict[bytes, LegCheck] = {}
        self.checked = 0
        self.blocked_by: LegCheck | None = None

    def screen(self, batch: list[Route]) -> None:
        """Refuse at once, in one batch, the legs of these routes that collide at a few points
        (a real collision, so the refusal is exact), before any is certified."""
        legs: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        for route in batch:
            q = self.q0
            for waypoint in route.waypoints:
                key = q.tobytes() + waypoint.tobytes()
                if key not in self.memo:
                    legs[key] = (q, waypoint)
                q = waypoint
        if not legs:
            return
        starts = np.array([a for a, _ in legs.values()])
        ends = np.array([b for _, b in legs.values()])
        for key, verdict in zip(legs, self.cert.screen(starts, ends)):
            if verdict is not None:
                self.memo[key] = verdict

    def route_ok(self, route: Route) -> tuple[bool, float]:
        """(certified, smallest clearance) of a route's joint legs: a leg already refused ends
        it at once; the others are certified together."""
        qs = [self.q0, *route.waypoints]
        keys = [a.tobytes() + b.tobytes() for a, b in zip(qs[:-1], qs[1:])]
        for key in keys:
            known = self.memo.get(key)
            if known is not None and not known.ok:
                return self._refused(known)
        todo = [k for k, key in enumerate(keys) if key not in self.memo]
        if todo:
            self.checked += len(todo)
            checks = self.cert.joint_legs([(qs[k], qs[k + 1]) for k in todo])
            for k, check in zip(todo, checks):
                self.memo[keys[k]] = check
        for key in keys:
            if not self.memo[key].ok:
                return self._refused(self.memo[key])
        return True, min(self.memo[key].clearance_m for key in keys)

    def _refused(self, check: LegCheck) -> tuple[bool, float]:
        if self.blocked_by is None or check.t > 0:
            self.blocked_by = check
        return False, check.clearance_m

    def approach_curve(self, app: Approach):
        """(q_of, total sweep, extra) of a candidate's approach, for LegCertifier.curves; a
        linear approach's joints bend between samples: a tenth of the chord's sweep is added."""
        if app.pre is app.solution:
            return lambda t: np.repeat(app.solution[None], len(t), 0), 0.0, None
        start, _ = self.kin.fk(app.pre)
        total = float(self.cert.sweep(app.pre[None], app.solution[None])[0]) * 1.2
        extra = (lambda qa, qb: 0.1 * self.cert.sweep(qa, qb)) if app.linear else None
        return app.q_of(self.kin, start[0]), total, extra


def search(kin, cert: LegCertifier, q0, target, found: Solutions, lim) -> ReachPlan | NoPath:
    """The cheapest certified plan over the picked candidates and their routes."""
    s = Search(kin, cert, q0, lim)
    start = s.cert.curve(lambda t: np.repeat(q0[None], len(t), 0), 0.0)
    if not start.ok:
        return NoPath(
            "blocked", f"the current pose is too close: {start.describe()} (move out of it first)"
        )
    apps, approach_fail = _approaches(s, pick_candidates(found, q0, lim), target.approach_m)
    if not apps:
        return NoPath("approach_collides", approach_fail)
    # Best first. A candidate's other routes are made only once its straight route failed:
    # none is cheaper (every leg's estimate is subadditive), so the order stays exact.
    heap = _ranked(kin, q0, apps, lim, lambda app: [Route("straight", (app.pre,), ("move",))])
    heapq.heapify(heap)
    popped, tiebreak = 0, itertools.count(len(heap))
    while heap and s.checked < MAX_LEG_CHECKS:
        if popped >= SCREEN_AFTER and (popped - SCREEN_AFTER) % SCREEN_BATCH == 0:
            s.screen([entry[3] for entry in heapq.nsmallest(SCREEN_BATCH, heap)])
        cost, k, _, route = heapq.heappop(heap)
        popped += 1
        ok, clear = s.route_ok(route)
        if ok:
            app, check = apps[k]
            return _plan(app, route, min(clear, check.clearance_m), cost, len(found.joints), s)
        if route.name == "straight":
            more = _ranked(kin, q0, [apps[k]], lim, lambda app: routes(kin, q0, app.pre)[1:])
            for entry in more:
                heapq.heappush(heap, (entry[0], k, next(tiebreak), entry[3]))
    return NoPath("blocked", _blocked_message(s, target, len(apps)))


def _ranked(kin, q0, apps, lim, routes_of) -> list[tuple[float, int, int, Route]]:
    """(estimated duration, candidate, a tie-break, route) of every route of the candidates
    (`routes_of(app)`); the durations of all their legs at once (one vectorized pass)."""
    entries, starts, ends, bounds = [], [], [], [0]
    for k, (app, _) in enumerate(apps):
        for route in routes_of(app):
            qs = [q0, *route.waypoints, app.solution]
            starts.extend(qs[:-1])
            ends.extend(qs[1:])
            bounds.append(bounds[-1] + len(qs) - 1)
            entries.append((k, route))
    if not entries:
        return []
    cost = np.add.reduceat(leg_duration(np.array(starts), np.array(ends), lim), bounds[:-1])
    return [(float(c), k, i, route) for i, (c, (k, route)) in enumerate(zip(cost, entries))]


def _approaches(s: Search, candidates: np.ndarray, approach_m: float):
    """[(Approach, its LegCheck)] of the first candidates (at most MAX_CANDIDATES) whose target
    pose and approach are clear, and why the first candidate is not, when none is. The target
    poses are screened in one batch, then the approaches certified MAX_CANDIDATES at a time
    (at most MAX_APPROACHES)."""
    fails: list[str] = []
    slack, _, _ = s.cert.slack(candidates) if len(candidates) else (np.zeros(0), None, None)
    clear = candidates[slack >= 0]
    if len(clear) < len(candidates):
        first_bad = candidates[int(np.argmax(~(slack >= 0)))]
        where = np.round(s.kin.fk(first_bad)[0][0] * 1000, 1).tolist()
        fails.append(f"at the target {where} mm: {s.cert.explain_at(first_bad).describe()}")
    out: list = []
    for k in range(0, min(len(clear), MAX_APPROACHES), MAX_CANDIDATES):
        group = []
        for q in clear[k : k + MAX_CANDIDATES]:
            app = approach_of(s.kin, q, approach_m, s.lim)
            if isinstance(app, str):
                fails.append(app)
            else:
                group.append(app)
        for app, check in zip(group, s.cert.curves([s.approach_curve(a) for a in group])):
            if check.ok:
                out.append((app, check))
            else:
                fails.append(_at_target(s, app, check, "its approach: "))
        if len(out) >= MAX_CANDIDATES:
            break
    why = fails[0] if fails else "no solution of the target can be approached"  # the cheapest's
    return out[:MAX_CANDIDATES], (
        f"every solution of the target collides or cannot be approached; {why}"
    )


def _at_target(s: Search, app: Approach, check: LegCheck, what: str = "") -> str:
    where = np.round(app.position_m * 1000, 1).tolist()
    return f"at the target {where} mm: {what}{check.describe()}"


def _plan(app: Approach, route: Route, clearance, cost, n_candidates, s: Search) -> ReachPlan:
    legs: list = [JointLeg(w, p) for w, p in zip(route.waypoints, route.purposes)]
    if app.linear:
        legs.append(LinearLeg(app.position_m, app.orientation, app.solution))
    elif app.pre is not app.solution:
        legs.append(JointLeg(app.solution, "approach"))
    return ReachPlan(
        legs=tuple(legs),
        solution=app.solution,
        ducked=route.ducked,
        clearance_m=float(clearance),
        route=route.name,
        estimated_duration_s=float(cost),
        candidates=n_candidates,
        legs_checked=s.checked,
    )


def _blocked_message(s: Search, target, n_apps: int) -> str:
    where = np.round(target.position_m * 1000, 1).tolist()
    hit = None if s.blocked_by is None else s.cert.explain(s.blocked_by)
    why = f": {hit.describe()}" if hit is not None else ""
    return (
        f"no route from the current pose to any of {n_apps} clear solutions of the target "
        f"{where} mm ({s.checked} legs checked){why}"
    )
