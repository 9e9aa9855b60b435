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
from hybrid_arm.collision.world import World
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
