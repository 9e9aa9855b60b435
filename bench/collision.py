"""Benchmark 18: collision checks per second, the vectorized checker against python-fcl on the
same geometry in the same run (issue 16).

The arm's nine capsules (hybrid_arm.collision.geometry) against a greenhouse scene: the table
(a box), the heating pipe (a cylinder) and a post (a thin box) of config/world.toml's kind, at
N random valid configurations. Ours: `ArmChecker.obstacle_distances` over batches of BATCH
configurations (time per configuration = batch time / BATCH). python-fcl: the same capsules as
fcl objects made once, their transforms set per configuration, one `fcl.distance` per body and
obstacle (its default GJK settings; python-fcl exposes no tolerance). The self-collision pairs
the same way (capsule-capsule: fcl's closed form). A check is one (configuration, body,
obstacle) distance. The half-space (floor) is ours only: python-fcl's half-space distance
crashes the process.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from bench._util import SEED, cli, fmt, kinematics, met, random_joints
from common.config import load_arm_model
from hybrid_arm.collision.checker import ArmChecker
from hybrid_arm.collision.geometry import BODIES, SELF_PAIRS
from hybrid_arm.collision.messages import obstacle_from_dict

log = logging.getLogger(__name__)
N = 2000
N_FCL = 300
BATCH = 200
REPEATS = 5
SCENE = (
    {"id": "table", "shape": "box", "center": [1.0, 0.0, 0.5], "size": [0.3, 0.8, 0.06]},
    {
        "id": "pipe",
        "shape": "cylinder",
        "center": [0.4, 0.0, 0.75],
        "axis": [0, 1, 0],
        "radius": 0.03,
        "length": 2.0,
    },
    {
        "id": "post",
        "shape": "box",
        "center": [0.6, 0.45, 0.3],
        "size": [0.05, 0.05, 0.6],
        "rotation": [0, 0, 0.3826834, 0.9238795],
    },
)
FLOOR = {"id": "floor", "shape": "halfspace", "point": [0, 0, -0.05], "normal": [0, 0, 1]}


def _rot_to(v):
    """A rotation taking z (fcl's capsule and cylinder axis) to the unit vector v."""
    z = np.array([0.0, 0.0, 1.0])
    c, cos = np.cross(z, v), float(z @ v)
    s = np.linalg.norm(c)
    if s < 1e-12:
        return np.eye(3) if cos > 0 else np.diag([1.0, -1.0, -1.0])
    k = c / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - cos) * kx @ kx


class FclScene:
    """The arm's capsules and the scene as fcl objects, made once."""

    def __init__(self, checker: ArmChecker, obstacles, q0):
        import fcl

        from hybrid_arm.kinematics.rotations import quat_to_matrix

        self.fcl, self.checker = fcl, checker
        a, b = (v[0] for v in checker.arm.segments(q0))
        self.bodies = [
            fcl.CollisionObject(fcl.Capsule(r, float(np.linalg.norm(b[k] - a[k]))))
            for k, r in enumerate(checker.radii)
        ]
        ra, rb, rr = checker.arm.rail
        self.rail = fcl.CollisionObject(
            fcl.Capsule(rr, float(np.linalg.norm(rb - ra))),
            fcl.Transform(_rot_to((rb - ra) / np.linalg.norm(rb - ra)), (ra + rb) / 2),
        )
        self.obstacles = []
        for ob in obstacles:
            if ob.shape == "box":
                rot = np.eye(3) if ob.rotation is None else quat_to_matrix(np.array(ob.rotation))
                geom, tf = fcl.Box(*ob.size), fcl.Transform(rot, np.array(ob.center))
            else:
                geom = fcl.Cylinder(ob.radius, ob.length)
                tf = fcl.Transform(_rot_to(np.array(ob.axis)), np.array(ob.center))
            self.obstacles.append(fcl.CollisionObject(geom, tf))
        self.request, self.result = fcl.DistanceRequest(), fcl.DistanceResult()

    def place(self, q) -> None:
        a, b = (v[0] for v in self.checker.arm.segments(q))
        for k, body in enumerate(self.bodies):
            axis = b[k] - a[k]
            body.setTransform(
                self.fcl.Transform(_rot_to(axis / np.linalg.norm(axis)), (a[k] + b[k]) / 2)
            )

    def distances(self, q) -> np.ndarray:
        self.place(q)
        return np.array(
            [
                [self.fcl.distance(body, ob, self.request, self.result) for ob in self.obstacles]
                for body in self.bodies
            ]
        )

    def self_distances(self, q) -> np.ndarray:
        self.place(q)
        out = []
        for first, second in SELF_PAIRS:
            one = self.rail if first == "rail" else self.bodies[BODIES.index(first)]
            out.append(
                self.fcl.distance(one, self.bodies[BODIES.index(second)], self.request, self.result)
            )
        return np.array(out)


def _timed_batches(fn, q) -> list[float]:
    """Seconds per configuration of fn over batches of BATCH, REPEATS times."""
    per_config = []
    for _ in range(REPEATS):
        for lo in range(0, len(q), BATCH):
            t0 = time.perf_counter()
            fn(q[lo : lo + BATCH])
            per_config.append((time.perf_counter() - t0) / len(q[lo : lo + BATCH]))
    return per_config


def _timed_each(fn, q) -> list[float]:
    per_config = []
    for row in q:
        t0 = time.perf_counter()
        fn(row)
        per_config.append(time.perf_counter() - t0)
    return per_config


def run() -> dict:
    model = load_arm_model()
    checker = ArmChecker(model)
    q = random_joints(kinematics(), N, np.random.default_rng(SEED))
    obstacles = tuple(obstacle_from_dict(o) for o in SCENE)
    fcl_scene = FclScene(checker, obstacles, q[0])
    checker.obstacle_distances(q[:BATCH], obstacles)  # warm-up
    ours = _timed_batches(lambda part: checker.obstacle_distances(part, obstacles), q)
    ours_self = _timed_batches(checker.self_distances, q)
    with_floor = obstacles + (obstacle_from_dict(FLOOR),)
    ours_floor = _timed_batches(lambda part: checker.obstacle_distances(part, with_floor), q)
    sample = q[:N_FCL]
    theirs = _timed_each(fcl_scene.distances, sample)
    theirs_self = _timed_each(fcl_scene.self_distances, sample)
    mine = checker.obstacle_distances(sample, obstacles)
    ref = np.array([fcl_scene.distances(row) for row in sample])
    apart = mine > 1e-3  # fcl's unsigned distance is only meaningful apart
    gap = (ref - mine)[apart]
    self_gap = np.abs(
        np.array([fcl_scene.self_distances(row) for row in sample]) - checker.self_distances(sample)
    )
    checks = len(BODIES) * len(obstacles)
    r = {
        "ours_us_p50": 1e6 * float(np.median(ours)),
        "ours_us_p99": 1e6 * float(np.percentile(ours, 99)),
        "fcl_us_p50": 1e6 * float(np.median(theirs)),
        "fcl_us_p99": 1e6 * float(np.percentile(theirs, 99)),
        "ours_self_us_p50": 1e6 * float(np.median(ours_self)),
        "ours_self_us_p99": 1e6 * float(np.percentile(ours_self, 99)),
        "fcl_self_us_p50": 1e6 * float(np.median(theirs_self)),
        "fcl_self_us_p99": 1e6 * float(np.percentile(theirs_self, 99)),
        "ours_floor_us_p50": 1e6 * float(np.median(ours_floor)),
        "checks_per_config": checks,
        "gap_min_m": float(gap.min()),
        "gap_median_m": float(np.median(gap)),
        "gap_max_m": float(gap.max()),
        "gap_within_1e9": float(np.mean(np.abs(gap) <= 1e-9)),
        "self_gap_max_m": float(self_gap.max()),
        "pairs_compared": int(apart.sum()),
    }
    r["ratio"] = r["fcl_us_p50"] / r["ours_us_p50"]
    r["self_ratio"] = r["fcl_self_us_p50"] / r["ours_self_us_p50"]
    r["ours_checks_per_s"] = checks / (r["ours_us_p50"] * 1e-6)
    r["fcl_checks_per_s"] = checks / (r["fcl_us_p50"] * 1e-6)
    log.info(
        "ours %.1f us/config (%s checks/s), fcl %.1f us/config: %.1fx; self %.1fx",
        r["ours_us_p50"],
        fmt(r["ours_checks_per_s"]),
        r["fcl_us_p50"],
        r["ratio"],
        r["self_ratio"],
    )
    log.info(
        "fcl - ours in [%.1e, %.1e] m; capsule pairs max %.1e m",
        r["gap_min_m"],
        r["gap_max_m"],
        r["self_gap_max_m"],
    )
    return r


def rows(r: dict) -> list[tuple[str, ...]]:
    """(metric, median, p99, baseline / ratio, target, status) rows for the results table."""
    n = int(r["checks_per_config"])
    return [
        (
            f"ours: one configuration against 3 obstacles ({n} checks), us",
            fmt(r["ours_us_p50"]),
            fmt(r["ours_us_p99"]),
            f"{fmt(r['ours_checks_per_s'])} checks/s",
            "",
            "",
        ),
        (
            "python-fcl, same geometry [baseline], us",
            fmt(r["fcl_us_p50"]),
            fmt(r["fcl_us_p99"]),
            f"{fmt(r['fcl_checks_per_s'])} checks/s",
            "",
            "",
        ),
        (
            "speed-up per configuration",
            f"{r['ratio']:.1f}x",
            "",
            "",
            ">= 10x",
            met(r["ratio"] >= 10),
        ),
        (
            "self-collision, 20 capsule pairs: ours / fcl, us",
            fmt(r["ours_self_us_p50"]),
            fmt(r["ours_self_us_p99"]),
            f"fcl {fmt(r['fcl_self_us_p50'])} us: {r['self_ratio']:.1f}x",
            ">= 10x",
            met(r["self_ratio"] >= 10),
        ),
        (
            "capsule-capsule distances, max \\|fcl - ours\\|",
            f"{r['self_gap_max_m']:.1e} m",
            "",
            "fcl's closed form",
            "<= 1e-9 m",
            met(r["self_gap_max_m"] <= 1e-9),
        ),
        (
            "capsule-box/cylinder: fcl - ours",
            f"{r['gap_median_m']:.1e} m",
            "",
            f"min {r['gap_min_m']:.1e}, max {r['gap_max_m']:.1e} m over {r['pairs_compared']} "
            f"pairs; {100 * r['gap_within_1e9']:.0f} % within 1e-9 (fcl's GJK, an upper bound)",
            "<= 1e-9 m",
            met(r["gap_max_m"] <= 1e-9 and r["gap_min_m"] >= -1e-9),
        ),
        (
            "ours with the floor (a half-space) too, us",
            fmt(r["ours_floor_us_p50"]),
            "",
            "fcl: crashes",
            "",
            "",
        ),
    ]


if __name__ == "__main__":
    cli(run, __spec__.name)
