"""Paths against the world (issue 16), the parts the planner and the executor share. Pure.

- `path_problem`: the check of one sampled path, with the rule for a start already inside a
  margin (a world that puts the arm's pose in collision is the truth): such a path is taken
  only when it moves out, its clearance never shrinking until it is clear by the margins, and
  clear from there on, and ending clearer than it began.
- `positions_at`: the joints of an accepted (offline) motion at given times, to check what
  is left of it against a newer world.
- `Recheck`: what the owner hands the thread that re-checks the rest of the active motion
  when the world changes (`WorldMixin` in world_motion.py applies the outcome on the owner).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid_arm.collision.checker import (
    ArmChecker,
    Collision,
    as_arrays,
    default_resolution,
    densify,
)
from hybrid_arm.collision.geometry import BODIES, SELF_PAIRS
from hybrid_arm.collision.world import World, shift
from services.trajectory.motions import (
    CartesianMotion,
    JointMotion,
    Motion,
    SequenceMotion,
    Window,
)

#: Clearance that "never shrinks" may lose this much between two checked points (rounding).
GROW_TOL_M = 1e-9
ROWS_PER_PASS = 2048  # configurations per distance pass (memory stays small for long paths)


@dataclass(frozen=True)
class WorldProblem:
    hit: Collision
    starts_inside: str = ""  # the start's own clearance, when the path starts inside a margin

    def message(self) -> str:
        if not self.starts_inside:
            return self.hit.message()
        return (
            f"the arm starts inside the margin ({self.starts_inside}) and this path does not "
            f"move out of it: {self.hit.message()}"
        )


def excess(
    checker: ArmChecker, world: World, q: np.ndarray, base_x_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per configuration: the smallest clearance minus its margin (negative: inside a margin),
    the body of it and what it is near (an obstacle id, or "self:" and the other body)."""
    g = checker.geometry
    obs = as_arrays(world, base_x_m)
    out = np.empty(len(q))
    body = np.empty(len(q), dtype=object)
    other = np.empty(len(q), dtype=object)
    for s in range(0, len(q), ROWS_PER_PASS):
        part = q[s : s + ROWS_PER_PASS]
        d_self = checker.self_distances(part) - g.self_margin_m
        p = np.argmin(d_self, axis=1)
        best = d_self[np.arange(len(part)), p]
        b = np.array([SELF_PAIRS[k][1] for k in p], dtype=object)
        o = np.array(["self:" + SELF_PAIRS[k][0] for k in p], dtype=object)
        if obs.ids:
            d = checker.obstacle_distances(part, obs) - g.margin_m
            flat = d.reshape(len(part), -1)
            k = np.argmin(flat, axis=1)
            d_min = flat[np.arange(len(part)), k]
            nearer = d_min < best
            bi, oi = np.unravel_index(k, d.shape[1:])
            best = np.where(nearer, d_min, best)
            b = np.where(nearer, np.array(BODIES, dtype=object)[bi], b)
            o = np.where(nearer, np.array(obs.ids, dtype=object)[oi], o)
        out[s : s + len(part)], body[s : s + len(part)], other[s : s + len(part)] = best, b, o
    return out, body, other


def clearance_text(c: Collision) -> str:
    """ "tool is 12.3 mm from obstacle 'crate'": one configuration's clearance, for a person."""
    what = f"the arm's {c.obstacle}" if c.self_collision else f"obstacle {c.obstacle!r}"
    return f"{c.body} is {c.clearance_m * 1000:.1f} mm from {what}"


def _collision(checker, excess_m, body, other, index, time_s) -> Collision:
    is_self = str(other).startswith("self:")
    g = checker.geometry
    margin = g.self_margin_m if is_self else g.margin_m
    name = str(other)[5:] if is_self else str(other)
    return Collision(str(body), name, int(index), float(time_s), excess_m + margin, is_self)


def path_problem(
    checker: ArmChecker, world: World, q: np.ndarray, dt_s: float, base_x_m: float
) -> WorldProblem | None:
    """None when the path (rows of q, dt_s apart) may run in this world, else why not."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    start, body, other = excess(checker, world, q[:1], base_x_m)
    if start[0] >= 0:
        hit = checker.check_path(world, q, dt_s, base_x_m=base_x_m)
        return None if hit is None else WorldProblem(hit)
    what = clearance_text(_collision(checker, start[0], body[0], other[0], 0, 0.0))
    g = checker.geometry
    dense, times, owner = densify(
        q, dt_s, checker.sweep, default_resolution(g.margin_m, g.self_margin_m)
    )
    e, body, other = excess(checker, world, dense, base_x_m)
    clear = np.flatnonzero(e >= 0)
    k = int(clear[0]) if len(clear) else len(e)
    deeper = np.flatnonzero(np.diff(e[: k + 1]) < -GROW_TOL_M)
    back = np.flatnonzero(e[k:] < 0)
    if len(deeper):
        r = int(deeper[0]) + 1
    elif len(back):
        r = k + int(back[0])
    elif k == len(e) and not e[-1] > e[0] + GROW_TOL_M:
        r = len(e) - 1  # stays where it is: it does not move out
    else:
        return None
    return WorldProblem(_collision(checker, e[r], body[r], other[r], owner[r], times[r]), what)


def positions_at(motion: Motion, times: np.ndarray) -> np.ndarray:
    """(len(times), 6) joints of an offline motion at motion times `times`."""
    times = np.asarray(times, dtype=float)
    if isinstance(motion, JointMotion):
        return motion.profile.positions(np.clip(times, 0.0, motion.duration))
    if isinstance(motion, Window):
        return positions_at(motion.motion, times + motion.offset)
    if isinstance(motion, SequenceMotion):
        out = np.empty((len(times), 6))
        index = np.maximum(np.searchsorted(motion.starts, times, side="right") - 1, 0)
        for i, part in enumerate(motion.parts):
            chosen = index == i
            if chosen.any():
                out[chosen] = positions_at(part, times[chosen] - motion.starts[i])
        return out
    if isinstance(motion, CartesianMotion):
        return np.array([motion.joints_at(float(t))[0] for t in times]).reshape(-1, 6)
    return np.array([motion.state_at(float(t)).position for t in times]).reshape(-1, 6)


@dataclass(frozen=True)
class Recheck:
    """The rest of the active motion, from motion time `t_from_s`, against `world`."""

    motion: Motion
    generation: int
    goal_id: str
    t_from_s: float
    world: World
    base_x_m: float


def run_recheck(checker: ArmChecker, ticket: Recheck, dt_s: float) -> WorldProblem | None:
    """The long part (any thread): reads only the ticket. The problem's time is motion time."""
    duration = ticket.motion.duration
    assert duration is not None  # only offline motions are re-checked
    times = np.arange(ticket.t_from_s, duration + dt_s, dt_s)
    times[-1] = min(times[-1], duration)
    q = positions_at(ticket.motion, times)
    problem = path_problem(checker, ticket.world, q, dt_s, ticket.base_x_m)
    if problem is None:
        return None
    hit = problem.hit
    shifted = Collision(
        hit.body,
        hit.obstacle,
        hit.index,
        ticket.t_from_s + hit.time_s,
        hit.clearance_m,
        hit.self_collision,
    )
    return WorldProblem(shifted, problem.starts_inside)


#: Configurations of a stop that the online checks compute clearances at; the rest are covered
#: by the sweep bound from the nearest of them (docs/trajectory.md, "Jogs and hold_pose").
GUARD_PICKS = 3


class WorldGuard:
    """The world check of the online motions (jogs, hold_pose), every cycle: whether a stop's
    configurations (rows, sampled along it) keep the margins. Clearances are computed at
    GUARD_PICKS of them; every other row is within the sweep bound (docs/world.md) of its
    nearest pick, so its clearance is at least the pick's less that bound (twice it between two
    bodies, both of which move). The planner's newest world (None: nothing to check) and the
    base's newest x (world-frame obstacles) are the ones used."""

    def __init__(self, planner):
        self.planner = planner
        self._cache: tuple[object, float, str, object] | None = None
        self._refs: dict[str, tuple] = {}  # frames: (world, q, x, obstacle and self excess)
        self._last: tuple | None = None  # (world, the question, the answer) of the last call

    @property
    def checker(self) -> ArmChecker:
        return self.planner.checker

    def world_of(self) -> World | None:
        return self.planner.world

    def base_x(self) -> float:
        return self.planner.base_x_m

    def nearest_text(self, q: np.ndarray, base_x_m: float | None = None) -> str:
        """ "tool is 12.3 mm from obstacle 'crate'": the nearest of one configuration."""
        world = self.world_of() or World()
        x = self.base_x() if base_x_m is None else base_x_m
        e, body, other = excess(self.checker, world, np.atleast_2d(q)[:1], x)
        return clearance_text(_collision(self.checker, e[0], body[0], other[0], 0, 0.0))

    def _arrays(self, world: World, x: float, frames: str):
        key = self._cache
        if key is not None and key[0] is world and key[1] == x and key[2] == frames:
            return key[3]
        chosen = tuple(
            shift(o, -x) if o.frame == "world" else o
            for o in world.obstacles
            if frames == "all" or (frames == "A") == (o.frame != "world")
        )
        arrays = as_arrays(chosen)
        self._cache = (world, x, frames, arrays)
        return arrays

    def excess(
        self, q: np.ndarray, frames: str = "all", base_x_m: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(obstacle excess, self excess), each (N,): clearance less its margin; inf if none."""
        world = self.world_of()
        q = np.atleast_2d(q)
        if world is None:
            return np.full(len(q), np.inf), np.full(len(q), np.inf)
        g, c = self.checker.geometry, self.checker
        x = self.base_x() if base_x_m is None else base_x_m
        obs = self._arrays(world, 0.0 if frames == "A" else x, frames)
        d_obs = (
            c.obstacle_distances(q, obs).min(axis=(1, 2)) - g.margin_m
            if obs.ids
            else np.full(len(q), np.inf)
        )
        if frames == "world":
            return d_obs, np.full(len(q), np.inf)
        return d_obs, c.self_distances(q).min(axis=1) - g.self_margin_m

    def _sweep(self, dq: np.ndarray) -> np.ndarray:
        """How far any body can move for joint steps dq (..., 6): the carriages' common motion
        translates the whole arm along the rail (every point moves that much, not the linkage's
        lever arm of 2.88 m/m per slider), the rest by the checker's lever arms."""
        dq = np.asarray(dq, dtype=float)
        common = (dq[..., 0] + dq[..., 1]) / 2
        rest = dq.copy()
        rest[..., 0] -= common
        rest[..., 1] -= common
        return np.abs(common) + self.checker.sweep(rest)

    def _clear_by_budget(self, frames: str, x: float, q: np.ndarray, step: float) -> bool:
        """Whether the last full check's clearance, less how far any body can have come since
        (the sweep from its configuration, and the base's travel for world-frame obstacles),
        still keeps both margins: then no distance needs computing this cycle."""
        ref = self._refs.get(frames)
        if ref is None or ref[0] is not self.world_of():
            return False
        _, q_ref, x_ref, e_obs, e_self = ref
        bound = float(self._sweep(q - q_ref).max()) + step
        bound += abs(x - x_ref) if frames != "A" else 0.0
        return bool(e_obs - bound >= 0 and e_self - 2 * bound >= 0)

    def blocks(
        self,
        q: np.ndarray,
        origin: np.ndarray,
        frames: str = "all",
        base_x_m: float | None = None,
    ) -> bool:
        """Whether the stop along rows q (from near `origin`, where the arm is) may come inside
        a margin. From inside one already, it may only move out: the picks' clearance never
        shrinking below the origin's. `frames`: "all", "A" (obstacles that move with the rail,
        and the arm itself) or "world" (the world-frame obstacles only)."""
        world = self.world_of()
        if world is None:
            return False
        x = self.base_x() if base_x_m is None else base_x_m
        q = np.atleast_2d(q)
        key = (frames, x, q.tobytes(), np.asarray(origin, dtype=float).tobytes())
        last = self._last
        if last is not None and last[0] is world and last[1] == key:
            return last[2]  # at rest (held at the margin): the same question as last cycle
        blocked = self._blocks(world, q, origin, frames, x)
        self._last = (world, key, blocked)
        return blocked

    def _blocks(self, world, q, origin, frames: str, x: float) -> bool:
        n = len(q)
        step = float(self._sweep(np.diff(q, axis=0)).max()) if n > 1 else 0.0
        if self._clear_by_budget(frames, x, q, step):
            return False
        picks = np.unique(np.round(np.linspace(0, n - 1, min(GUARD_PICKS, n))).astype(int))
        nearest = picks[np.argmin(np.abs(np.arange(n)[:, None] - picks[None, :]), axis=1)]
        sweep = self._sweep(q - q[nearest]) + step  # each row from its pick, and between
        bound = np.array([sweep[nearest == p].max() for p in picks])
        origin = np.asarray(origin, dtype=float)
        d_obs, d_self = self.excess(np.vstack([origin[None], q[picks]]), frames, x)
        self._refs[frames] = (world, origin.copy(), x, float(d_obs[0]), float(d_self[0]))
        here_obs, here_self, d_obs, d_self = d_obs[0], d_self[0], d_obs[1:], d_self[1:]
        if here_obs >= 0 and here_self >= 0:
            return bool(np.any(d_obs - bound < 0) or np.any(d_self - 2 * bound < 0))
        # inside a margin: only further out, never closer than now
        lowest = np.minimum(d_obs, d_self)
        return bool(
            np.any(np.diff(np.concatenate([[min(here_obs, here_self)], lowest])) < -GROW_TOL_M)
        )
