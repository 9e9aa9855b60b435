"""Clearances of the arm at many configurations, and the path checker: pure numpy, no I/O.

`ArmChecker.obstacle_distances(q, obstacles)` is the signed distance (N, bodies, obstacles)
from every body's capsule to every obstacle; `self_distances(q)` the same for SELF_PAIRS.
`check_path` finds the first sample of a path that comes closer than the margin, with the
body, the obstacle (or the other body), the sample and its time, and the clearance.

Why samples are enough (docs/world.md): every point of the arm's capsule cores moves at most
sum_i lever_i |dq_i| for a joint step dq (`lever_arms`, from the linkage's steepest slope and
the wrist's reach), and a jerk-limited path with accelerations |q''_i| <= A_i strays at most
A_i dt^2 / 8 from the straight joint-space chord between samples dt apart. `check_path` cuts
each chord into steps of at most `resolution_m` of sweep (default: half the smaller margin),
so along the true path the clearance to an obstacle is at least the checked one minus
(resolution_m / 2 + deviation), and between two bodies minus (resolution_m + 2 deviation), as
both move (`guaranteed_clearance`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.config import JOINT_NAMES, ArmModel
from hybrid_arm.collision import distance as dist
from hybrid_arm.collision.geometry import BODIES, RAIL, SELF_PAIRS, ArmGeometry, CollisionGeometry
from hybrid_arm.collision.messages import BoxObstacle, CylinderObstacle, HalfspaceObstacle, Obstacle
from hybrid_arm.collision.world import World
from hybrid_arm.kinematics.rotations import quat_to_matrix

#: Pairs (configurations x bodies x obstacles) per numpy pass. Temporaries stay under glibc's
#: 128 KiB mmap threshold: above it every temporary is a fresh mapping, page-faulted in, and
#: a pass over 9216 pairs took 10x longer per pair than one over 2048 (measured).
PAIRS_PER_PASS = 4096


@dataclass(frozen=True)
class Collision:
    """The first sample of a path closer than the margin."""

    body: str  # the arm's body (BODIES)
    obstacle: str  # the obstacle's id, or the other body for a self-collision
    index: int  # the sample at or before the collision
    time_s: float  # time along the path
    clearance_m: float  # signed: negative is penetration
    self_collision: bool = False

    def message(self) -> str:
        what = (
            f"the arm's {self.obstacle}" if self.self_collision else f"obstacle {self.obstacle!r}"
        )
        return (
            f"{self.body} comes within {self.clearance_m * 1000:.1f} mm of {what} "
            f"at t = {self.time_s:.3f} s (sample {self.index})"
        )


@dataclass(frozen=True)
class ObstacleArrays:
    """A tuple of obstacles (frame A) as arrays by shape, and each column's id."""

    ids: tuple[str, ...]
    box: tuple  # (index (Mb,), centre (Mb, 3), rotation (Mb, 3, 3), half (Mb, 3))
    cylinder: tuple  # (index, centre, axis, radius (Mc,), half length (Mc,))
    halfspace: tuple  # (index, point, normal)

    @classmethod
    def of(cls, obstacles: tuple[Obstacle, ...]) -> ObstacleArrays:
        """Coordinates first, as `distance` takes them: centres (3, M), rotations (3, 3, M)."""

        def pick(kind):
            return [(i, o) for i, o in enumerate(obstacles) if isinstance(o, kind)]

        def cols(values):
            return np.array(values, dtype=float).reshape(-1, 3).T

        boxes, cyls, halves = pick(BoxObstacle), pick(CylinderObstacle), pick(HalfspaceObstacle)
        rot = [
            np.eye(3) if o.rotation is None else quat_to_matrix(np.array(o.rotation))
            for _, o in boxes
        ]
        box = (
            np.array([i for i, _ in boxes], dtype=int),
            cols([o.center for _, o in boxes]),
            np.array(rot).reshape(-1, 3, 3).transpose(1, 2, 0),
            cols([o.size for _, o in boxes]) / 2,
        )
        cyl = (
            np.array([i for i, _ in cyls], dtype=int),
            cols([o.center for _, o in cyls]),
            cols([o.axis for _, o in cyls]),
            np.array([o.radius for _, o in cyls]),
            np.array([o.length for _, o in cyls]) / 2,
        )
        half = (
            np.array([i for i, _ in halves], dtype=int),
            cols([o.point for _, o in halves]),
            cols([o.normal for _, o in halves]),
        )
        return cls(tuple(o.id for o in obstacles), box, cyl, half)


class ArmChecker:
    """Clearances of one arm model with its collision geometry."""

    def __init__(self, model: ArmModel, geometry: CollisionGeometry | None = None):
        self.arm = ArmGeometry(model, geometry)
        self.model, self.geometry = model, self.arm.geometry
        self.radii = self.arm.radii
        self._pairs = np.array(
            [(-1 if a == RAIL else BODIES.index(a), BODIES.index(b)) for a, b in SELF_PAIRS]
        )
        self.lever_arms = lever_arms(model)
        self.max_acceleration = np.array([model.joints[n].max_acceleration for n in JOINT_NAMES])

    def obstacle_distances(self, joints: np.ndarray, obstacles) -> np.ndarray:
        """(N, len(BODIES), M) signed distance of each body to each obstacle (a World at base
        displacement 0, a tuple of obstacles in frame A, or ObstacleArrays)."""
        obs = as_arrays(obstacles)
        q = np.atleast_2d(np.asarray(joints, dtype=float))
        out = np.empty((len(q), len(BODIES), len(obs.ids)))
        chunk = max(1, PAIRS_PER_PASS // (len(BODIES) * max(1, len(obs.ids))))
        for start in range(0, len(q), chunk):
            a, b = self.arm.segments(q[start : start + chunk])
            out[start : start + chunk] = self._distances(a, b, obs)
        return out

    def clearances(self, joints: np.ndarray, obstacles) -> tuple[np.ndarray, np.ndarray]:
        """(smallest obstacle distance (N,), smallest self distance (N,)) at each configuration,
        the segments computed once for both (a planner's inner loop); inf without obstacles."""
        obs = as_arrays(obstacles)
        q = np.atleast_2d(np.asarray(joints, dtype=float))
        d_obs, d_self = np.full(len(q), np.inf), np.empty(len(q))
        chunk = max(1, PAIRS_PER_PASS // max(len(BODIES) * len(obs.ids), len(SELF_PAIRS)))
        for start in range(0, len(q), chunk):
            a, b = self.arm.segments(q[start : start + chunk])
            d_self[start : start + chunk] = self.self_distances_of(a, b).min(axis=1)
            if obs.ids:
                d_obs[start : start + chunk] = self._distances(a, b, obs).min(axis=(1, 2))
        return d_obs, d_self

    def _distances(self, a, b, obs: ObstacleArrays) -> np.ndarray:
        a = np.ascontiguousarray(np.moveaxis(a, -1, 0))[..., None]  # (3, N, B, 1)
        b = np.ascontiguousarray(np.moveaxis(b, -1, 0))[..., None]
        out = np.empty(a.shape[1:3] + (len(obs.ids),))
        r = self.radii[None, :, None]
        idx, c, rot, half = obs.box
        if len(idx):
            out[:, :, idx] = (
                dist.segment_box(a, b, c[:, None, None], rot[:, :, None, None], half[:, None, None])
                - r
            )
        idx, c, axis, radius, hl = obs.cylinder
        if len(idx):
            out[:, :, idx] = (
                dist.segment_cylinder(a, b, c[:, None, None], axis[:, None, None], radius, hl) - r
            )
        idx, p, n = obs.halfspace
        if len(idx):
            out[:, :, idx] = dist.segment_halfspace(a, b, p[:, None, None], n[:, None, None]) - r
        return out

    def self_distances(self, joints: np.ndarray) -> np.ndarray:
        """(N, len(SELF_PAIRS)) signed distance between the capsules of each pair."""
        q = np.atleast_2d(np.asarray(joints, dtype=float))
        chunk = max(1, PAIRS_PER_PASS // len(SELF_PAIRS))
        if len(q) > chunk:
            return np.concatenate(
                [self.self_distances(q[k : k + chunk]) for k in range(0, len(q), chunk)]
            )
        return self.self_distances_of(*self.arm.segments(q))

    def self_distances_of(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """self_distances from the capsules' segment ends (N, len(BODIES), 3) (`segments`)."""
        a, b = np.moveaxis(a, -1, 0), np.moveaxis(b, -1, 0)  # (3, N, B)
        rail_a, rail_b, rail_r = self.arm.rail
        first, second = self._pairs[:, 0], self._pairs[:, 1]
        on_rail = first < 0
        pa = np.where(on_rail, rail_a[:, None, None], a[:, :, np.maximum(first, 0)])
        pb = np.where(on_rail, rail_b[:, None, None], b[:, :, np.maximum(first, 0)])
        r1 = np.where(on_rail, rail_r, self.radii[np.maximum(first, 0)])
        return (
            dist.segment_segment(pa, pb, a[:, :, second], b[:, :, second]) - r1 - self.radii[second]
        )

    # ------------------------------------------------------------------ paths
    def sweep(self, dq: np.ndarray) -> np.ndarray:
        """Bound on how far any capsule core point moves for joint steps dq (..., 6), in m."""
        return np.abs(dq) @ self.lever_arms

    def deviation(self, dt_s: float) -> float:
        """Bound on how far (m) a body strays from the straight joint-space chord between
        samples dt_s apart, for accelerations within the joint limits."""
        return float(self.lever_arms @ self.max_acceleration) * dt_s * dt_s / 8

    def guaranteed_clearance(
        self, margin_m: float, self_margin_m: float, resolution_m: float, dt_s: float
    ) -> tuple[float, float]:
        """(to obstacles, between bodies) along the whole path when check_path found none."""
        dev = self.deviation(dt_s)
        return margin_m - resolution_m / 2 - dev, self_margin_m - resolution_m - 2 * dev

    def check_path(
        self,
        obstacles,
        q_samples: np.ndarray,
        dt_s: float,
        margin_m: float | None = None,
        self_margin_m: float | None = None,
        resolution_m: float | None = None,
        base_x_m: float = 0.0,
    ) -> Collision | None:
        """The first sample (or chord point) of the path closer than a margin, or None.

        `obstacles`: a World (its world-frame obstacles at base displacement `base_x_m`), a tuple
        of obstacles in frame A, or ObstacleArrays. Samples are dt_s apart.
        """
        margin = self.geometry.margin_m if margin_m is None else margin_m
        self_margin = self.geometry.self_margin_m if self_margin_m is None else self_margin_m
        resolution = (
            default_resolution(margin, self_margin) if resolution_m is None else resolution_m
        )
        if resolution <= 0:
            raise ValueError("resolution_m: must be > 0 (set a positive margin or resolution)")
        obs = as_arrays(obstacles, base_x_m)
        q, times, owner = densify(
            np.atleast_2d(np.asarray(q_samples, dtype=float)), dt_s, self.sweep, resolution
        )
        chunk = max(1, PAIRS_PER_PASS // (len(BODIES) * max(1, len(obs.ids))))
        for start in range(0, len(q), chunk):
            part = q[start : start + chunk]
            hit = self._first_hit(part, obs, margin, self_margin)
            if hit is not None:
                k, body, other, clearance, is_self = hit
                return Collision(
                    body, other, int(owner[start + k]), float(times[start + k]), clearance, is_self
                )
        return None

    def free(
        self,
        joints: np.ndarray,
        obstacles,
        margin_m: float | None = None,
        self_margin_m: float | None = None,
    ) -> np.ndarray:
        """(N,) whether each configuration keeps both margins: what a planner asks of its
        candidates (IK solutions, waypoints), many at once."""
        margin = self.geometry.margin_m if margin_m is None else margin_m
        self_margin = self.geometry.self_margin_m if self_margin_m is None else self_margin_m
        obs = as_arrays(obstacles)
        ok = (self.self_distances(joints) >= self_margin).all(axis=1)
        if obs.ids:
            ok &= (self.obstacle_distances(joints, obs) >= margin).all(axis=(1, 2))
        return ok

    def nearest(self, joint: np.ndarray, obstacles) -> Collision | None:
        """The smallest clearance of one configuration to the world (body, obstacle id,
        clearance; index 0, time 0), None in an empty world: for a status line, or to tell
        that the world puts the arm's current pose in collision."""
        obs = as_arrays(obstacles)
        if not obs.ids:
            return None
        d = self.obstacle_distances(np.atleast_2d(joint)[:1], obs)[0]
        body, j = np.unravel_index(np.argmin(d), d.shape)
        return Collision(BODIES[body], obs.ids[j], 0, 0.0, float(d[body, j]))

    def _first_hit(self, q, obs, margin, self_margin):
        """(row, body, obstacle or body, clearance, self) of the first row below a margin."""
        d_obs = (
            self.obstacle_distances(q, obs)
            if obs.ids
            else np.full((len(q), len(BODIES), 0), np.inf)
        )
        d_self = self.self_distances(q)
        bad_obs = (d_obs < margin).any(axis=(1, 2))
        bad_self = (d_self < self_margin).any(axis=1)
        rows = np.flatnonzero(bad_obs | bad_self)
        if not len(rows):
            return None
        k = rows[0]
        if bad_obs[k]:
            body, j = np.unravel_index(np.argmin(d_obs[k]), d_obs[k].shape)
            return k, BODIES[body], obs.ids[j], float(d_obs[k, body, j]), False
        p = int(np.argmin(d_self[k]))
        return k, SELF_PAIRS[p][1], SELF_PAIRS[p][0], float(d_self[k, p]), True


def default_resolution(margin_m: float, self_margin_m: float) -> float:
    """Half the smaller margin: what is checked then leaves at least half of each margin clear
    along the whole path (less the chord's stray, 0.02 mm at 500 Hz)."""
    return min(margin_m, self_margin_m) / 2


def as_arrays(obstacles, base_x_m: float = 0.0) -> ObstacleArrays:
    """ObstacleArrays of a World (in frame A at base displacement base_x_m) or of obstacles."""
    if isinstance(obstacles, ObstacleArrays):
        return obstacles
    if isinstance(obstacles, World):
        return ObstacleArrays.of(obstacles.in_frame_a(base_x_m))
    return ObstacleArrays.of(tuple(obstacles))


def check_path(
    checker: ArmChecker,
    world,
    q_samples: np.ndarray,
    dt_s: float,
    margin_m: float | None = None,
    base_x_m: float = 0.0,
) -> Collision | None:
    """None when the sampled path keeps the margins to the world and to itself, else the first
    Collision (body, obstacle, sample, time, clearance): `ArmChecker.check_path`."""
    return checker.check_path(world, q_samples, dt_s, margin_m, base_x_m=base_x_m)


def densify(q: np.ndarray, dt_s: float, sweep, resolution_m: float):
    """The samples with straight joint-space points inserted where one step sweeps more than
    resolution_m: (configurations, times, the sample each one follows)."""
    if len(q) < 2:
        return q, np.zeros(len(q)), np.zeros(len(q), dtype=int)
    steps = np.maximum(np.ceil(sweep(np.diff(q, axis=0)) / resolution_m), 1).astype(int)
    owner = np.repeat(np.arange(len(q) - 1), steps)
    starts = np.cumsum(steps) - steps
    frac = (np.arange(len(owner)) - starts[owner]) / steps[owner]
    dense = q[owner] + frac[:, None] * (q[owner + 1] - q[owner])
    times = (owner + frac) * dt_s
    return (
        np.vstack([dense, q[-1:]]),
        np.append(times, (len(q) - 1) * dt_s),
        np.append(owner, len(q) - 1),
    )


def lever_arms(model: ArmModel) -> np.ndarray:
    """(6,) m per unit of each joint: how far a capsule core point can move per m of a slider
    or per rad of a joint. A slider moves point C by (1/2, 0, half / (2 lift)) per m, steepest
    at the flattest linkage allowed (half / lift = cot(min_link_angle)); the carriages and bar
    feet move 1 m per m; joint k moves points at most its reach out along the arm."""
    slope = 1.0 / math.tan(max(model.min_link_angle_rad, 1e-3))
    slider = max(1.0, 0.5 * math.hypot(1.0, slope))
    return np.array(
        [
            slider,
            slider,
            model.d2_m + model.d3_m + model.d4_m,
            model.d3_m + model.d4_m,
            model.d4_m,
            0.0,
        ]
    )  # joint4 turns the tool about its own core segment
