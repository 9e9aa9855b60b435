"""The reach planner's routes from the current pose to a pre-approach pose: pure numpy.

A route is a list of waypoints joined by straight joint legs (rest to rest). Besides the
straight leg, every route passes two waypoints W1 (at the start's rail position) and W2 (at
the goal's), both at one split and one wrist pose:

* the split: the deepest one the carriages allow (under tables and beams), full height
  (over low obstacles), or the goal's own;
* the wrist: as at the start, as at the goal, or stowed (joint3 horizontal, the arm along the
  rail towards the goal, or turned aside to +y or -y: around an obstacle);

and the route is W1, W2 (lower in place, travel, rise on the far side), or just one of them
(change the split in place and then go, or go and then change it). Waypoints whose carriages
would leave the rail are moved along it to fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hybrid_arm.kinematics.core import ArmKinematics


@dataclass(frozen=True)
class Route:
    name: str  # "straight", "under", "over", "around", "via"
    waypoints: tuple[np.ndarray, ...]  # the last one is the goal
    purposes: tuple[str, ...]
    ducked: bool = False

    def duration(self, q0: np.ndarray, lim, leg_duration) -> float:
        qs = np.vstack([q0, *self.waypoints])
        return float(leg_duration(qs[:-1], qs[1:], lim).sum())


def _c_z(kin: ArmKinematics, q: np.ndarray) -> float:
    """Point C's height (scalar math: the planner makes many of these)."""
    m = kin.model
    half = (q[1] - q[0] - m.e2_m) / 2
    return m.h_m + m.e1_m + math.sqrt(max(m.d1_m**2 - half * half, 0.0))


def _at(kin: ArmKinematics, mid: float, spacing: float, serial: np.ndarray) -> np.ndarray:
    """The configuration with the carriages' midpoint at `mid` (moved to fit the rail)."""
    lo = kin.lower[0] + spacing / 2
    hi = kin.upper[1] - spacing / 2
    mid = min(max(mid, lo), hi)
    return np.array([mid - spacing / 2, mid + spacing / 2, *serial])


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return (
        a.tobytes() == b.tobytes() or max(abs(x - y) for x, y in zip(a.tolist(), b.tolist())) < 1e-9
    )


def _purpose(kin: ArmKinematics, qa: np.ndarray, qb: np.ndarray) -> str:
    if _same(qa[:2], qb[:2]):
        return "stow"
    dz = _c_z(kin, qb) - _c_z(kin, qa)
    if abs(dz) > 1e-6:
        return "lower" if dz < 0 else "rise"
    if abs((qb[0] + qb[1]) - (qa[0] + qa[1])) / 2 > 1e-6:
        return "travel"
    return "move"


def splits(kin: ArmKinematics, goal: np.ndarray) -> list[tuple[str, float]]:
    m = kin.model
    deep, high = m.max_carriage_spacing_m, m.min_carriage_spacing_m
    return [
        ("under", deep),
        ("over", high),
        ("goal", float(goal[1] - goal[0])),
    ]


def wrists(q0: np.ndarray, goal: np.ndarray) -> list[tuple[str, np.ndarray]]:
    j4 = q0[5]
    forward = np.array([0.0, 0.0, np.pi / 2, j4])
    backward = np.array([2.8, np.pi - 2.8, np.pi / 2, j4])
    along, back = (forward, backward) if goal[0] + goal[1] >= q0[0] + q0[1] else (backward, forward)
    return [
        ("start", q0[2:]),
        ("goal", goal[2:]),
        ("along", along),
        ("back", back),
        ("left", np.array([np.pi / 2, 0.0, np.pi / 2, j4])),
        ("right", np.array([-np.pi / 2, 0.0, np.pi / 2, j4])),
    ]


def routes(kin: ArmKinematics, q0: np.ndarray, goal: np.ndarray) -> list[Route]:
    """Every route to try, the straight one first; waypoints within the limits only."""
    out = [Route("straight", (goal,), ("move",), False)]
    mid0, mid1 = (q0[0] + q0[1]) / 2, (goal[0] + goal[1]) / 2
    z_ends = (_c_z(kin, q0), _c_z(kin, goal))
    m = kin.model
    seen: set[bytes] = set()
    for _, spacing in splits(kin, goal):
        if not m.min_carriage_spacing_m - 1e-9 <= spacing <= m.max_carriage_spacing_m + 1e-9:
            continue
        z_way = _c_z(kin, np.array([0.0, spacing]))
        for wrist_name, serial in wrists(q0, goal):
            w1, w2 = _at(kin, mid0, spacing, serial), _at(kin, mid1, spacing, serial)
            ways = [(w1, w2, goal), (w1, goal), (w2, goal)]
            if wrist_name != "start":  # stow the wrist in place first, then change the split
                s0 = np.concatenate([q0[:2], serial])
                ways += [(s0, w1, w2, goal), (s0, w1, goal)]
            for way in ways:
                pts = [w for k, w in enumerate(way) if k == 0 or not _same(w, way[k - 1])]
                if _same(pts[0], q0):
                    pts = pts[1:]
                key = np.concatenate(pts).tobytes()
                if len(pts) < 2 or key in seen:
                    continue
                seen.add(key)
                prev = [q0, *pts[:-1]]
                purposes = tuple(_purpose(kin, a, b) for a, b in zip(prev, pts))
                out.append(_named(purposes, pts, z_way, z_ends, wrist_name))
    return out


def _named(purposes, pts, z_way: float, z_ends, wrist_name: str) -> Route:
    """The route with its name: "under" when it lowers the linkage below both ends (or lowers
    it in place before travelling), "over" above both, "around" with the arm turned aside."""
    lowered = "lower" in purposes and "travel" in purposes[purposes.index("lower") :]
    if z_way < min(z_ends) - 1e-6 or lowered:
        return Route("under", tuple(pts), purposes, True)
    if z_way > max(z_ends) + 1e-6:
        return Route("over", tuple(pts), purposes, False)
    name = "around" if wrist_name in ("left", "right") else "via"
    return Route(name, tuple(pts), purposes, False)
