"""Monte Carlo workspace of the hybrid arm, a UR3 and an ABB IRB 360-1/800: pure numpy, no I/O.

The method is the paper's ("Kinematic simulation", Table II): sample each arm's joint space
uniformly within its limits, map the samples to end points with forward kinematics, and
measure the point cloud. Samplers yield point chunks (N, 3) so a caller can show progress.

Metrics (all SI; see `workspace_metrics`):

* volume: occupied voxels of edge `voxel_m` times voxel_m^3. A voxel count, not a convex hull,
  so holes and concave parts of the workspace are not filled in. With finitely many samples it
  under-counts sparsely visited voxels and over-counts partly filled boundary voxels; both
  shrink as samples grow and the voxel shrinks.
* envelope: min and max of x, y, z.
* maximum horizontal working radius: the largest horizontal distance of the end point from the
  vertical axis of the arm's base. The hybrid arm's base (the platform carrying joint 1) rides
  along the rail, so its axis sweeps the vertical plane y = e4 and the distance is measured
  perpendicular to the rail, |y - e4|; how far the rail carries it along x is the envelope's
  business. For the fixed-base UR3 and IRB 360 the axis is the world z axis: hypot(x, y).
* maximum vertical cross-section: the largest area of occupied voxels in one vertical slice
  one voxel thick, over the xz-slices (fixed y) and the yz-slices (fixed x): count * voxel_m^2.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from hybrid_arm.kinematics.core import ArmKinematics

DEFAULT_CHUNK = 100_000

# UR3, standard DH (Universal Robots' published parameters), m and rad.
UR3_D = (0.1519, 0.0, 0.0, 0.11235, 0.08535, 0.0819)
UR3_A = (0.0, -0.24365, -0.21325, 0.0, 0.0, 0.0)
UR3_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
UR3_JOINT_LIMIT_RAD = 2 * np.pi  # every joint +-360 deg

# ABB IRB 360-1/800 working range, modelled as a solid upright cylinder below the robot.
# Diameter 800 mm: ABB's working diameter for this variant (the "/800"; the family spans
# 800, 1130 and 1600 mm per ABB's IRB 360 data sheet ROB0082EN and product specification
# 3HAC079010-001, as quoted in public robot-selection notes we searched).
# Height 200 mm: the /800 variant's working-range height as we recall it from that data
# sheet's figure; the reference text we could search quotes the diameter but not the height,
# so re-check this one number against the PDF. This cylinder holds 1.005e8 mm^3, which
# matches the paper's 1e8 mm^3 for the IRB. A delta's reachable set also has a narrower dome
# below the cylinder; we leave it out.
IRB360_800_DIAMETER_M = 0.800
IRB360_800_HEIGHT_M = 0.200


@dataclass(frozen=True)
class TableRow:
    """One arm's column of Table II, SI units."""

    max_horizontal_radius_m: float
    max_vertical_cross_section_m2: float
    volume_m3: float


#: Table II of the paper (574 mm, 6e5 mm^2, 1.4e9 mm^3; UR3 500, 4e5, 5e8; IRB 480, 1e5, 1e8).
PAPER_TABLE_II = {
    "ours": TableRow(0.574, 6e5 * 1e-6, 1.4e9 * 1e-9),
    "ur3": TableRow(0.500, 4e5 * 1e-6, 5e8 * 1e-9),
    "irb360": TableRow(0.480, 1e5 * 1e-6, 1e8 * 1e-9),
}

#: The paper's envelope of its own arm, in the axes of its (missing) figure, m.
PAPER_ENVELOPE_LOWER_M = (-0.812, -1.673, -0.6117)
PAPER_ENVELOPE_UPPER_M = (0.535, 0.600, 0.1171)


@dataclass(frozen=True)
class WorkspaceMetrics:
    """What `workspace_metrics` measures of one point cloud, SI units."""

    n_points: int
    voxel_m: float
    volume_m3: float
    max_horizontal_radius_m: float
    max_vertical_cross_section_m2: float
    lower_m: tuple[float, float, float]  # min x, y, z
    upper_m: tuple[float, float, float]  # max x, y, z

    def as_row(self) -> TableRow:
        return TableRow(
            self.max_horizontal_radius_m, self.max_vertical_cross_section_m2, self.volume_m3
        )


# ---------------------------------------------------------------------- sampling


def chunk_sizes(n: int, chunk: int = DEFAULT_CHUNK) -> list[int]:
    """Split n samples into chunks of at most `chunk`."""
    if n < 1 or chunk < 1:
        raise ValueError("sample and chunk counts must be positive")
    return [chunk] * (n // chunk) + ([n % chunk] if n % chunk else [])


def sample_hybrid_joints(kin: ArmKinematics, n: int, rng: np.random.Generator) -> np.ndarray:
    """n joint vectors (n, 6) uniform over the feasible joint set of the hybrid arm.

    Revolute joints are uniform within their limits. The sliders are drawn uniformly in their
    box and kept only where the carriage constraints hold (rejection), so (slider1, slider2)
    is uniform over the feasible region rather than biased towards the narrow spacings.
    """
    sliders = np.empty((0, 2))
    while len(sliders) < n:
        draw = rng.uniform(kin.lower[:2], kin.upper[:2], size=(3 * (n - len(sliders)) + 16, 2))
        spacing = draw[:, 1] - draw[:, 0]
        ok = (spacing >= kin.model.min_carriage_spacing_m) & (
            spacing <= kin.model.max_carriage_spacing_m
        )
        sliders = np.concatenate([sliders, draw[ok]])
    revolute = rng.uniform(kin.lower[2:], kin.upper[2:], size=(n, 4))
    return np.concatenate([sliders[:n], revolute], axis=1)


def hybrid_point_chunks(
    kin: ArmKinematics, n: int, rng: np.random.Generator, chunk: int = DEFAULT_CHUNK
) -> Iterator[np.ndarray]:
    """End points P of n uniform joint samples of the hybrid arm, in chunks (frame A, m)."""
    for size in chunk_sizes(n, chunk):
        positions, _ = kin.fk(sample_hybrid_joints(kin, size, rng))
        yield positions


def _standard_dh(theta: np.ndarray, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard-DH link transforms Rz(theta) Tz(d) Tx(a) Rx(alpha), shape (N, 4, 4)."""
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    t = np.zeros(theta.shape + (4, 4))
    t[:, 0, 0], t[:, 0, 1], t[:, 0, 2], t[:, 0, 3] = ct, -st * ca, st * sa, a * ct
    t[:, 1, 0], t[:, 1, 1], t[:, 1, 2], t[:, 1, 3] = st, ct * ca, -ct * sa, a * st
    t[:, 2, 1], t[:, 2, 2], t[:, 2, 3] = sa, ca, d
    t[:, 3, 3] = 1.0
    return t


def ur3_flange_positions(joints: np.ndarray) -> np.ndarray:
    """UR3 flange centre (N, 3) in its base frame (z up the joint-1 axis) for joints (N, 6)."""
    q = np.atleast_2d(np.asarray(joints, dtype=float))
    t = np.broadcast_to(np.eye(4), (len(q), 4, 4))
    for k in range(6):
        t = t @ _standard_dh(q[:, k], UR3_D[k], UR3_A[k], UR3_ALPHA[k])
    return t[:, :3, 3]


def ur3_point_chunks(
    n: int, rng: np.random.Generator, chunk: int = DEFAULT_CHUNK
) -> Iterator[np.ndarray]:
    """UR3 flange points of n joint samples uniform in +-360 deg, in chunks (m)."""
    for size in chunk_sizes(n, chunk):
        yield ur3_flange_positions(
            rng.uniform(-UR3_JOINT_LIMIT_RAD, UR3_JOINT_LIMIT_RAD, size=(size, 6))
        )


def irb360_point_chunks(
    n: int, rng: np.random.Generator, chunk: int = DEFAULT_CHUNK
) -> Iterator[np.ndarray]:
    """Points uniform in the IRB 360-1/800 working cylinder, in chunks (m).

    Axis = world z; top face at z = 0 (where the working range begins below the base),
    bottom at z = -IRB360_800_HEIGHT_M. Uniform in area: r = R sqrt(u).
    """
    radius = IRB360_800_DIAMETER_M / 2
    for size in chunk_sizes(n, chunk):
        r = radius * np.sqrt(rng.uniform(0.0, 1.0, size))
        phi = rng.uniform(-np.pi, np.pi, size)
        z = rng.uniform(-IRB360_800_HEIGHT_M, 0.0, size)
        yield np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


# ---------------------------------------------------------------------- metrics


def occupied_voxels(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Integer indices (M, 3) of the distinct voxels of edge voxel_m that hold a point.

    The grid is anchored at the origin: voxel (i, j, k) covers [i, i+1) * voxel_m in x, etc.
    """
    if voxel_m <= 0:
        raise ValueError("voxel edge must be positive")
    idx = np.floor(np.asarray(points, dtype=float) / voxel_m).astype(np.int64)
    return np.unique(idx, axis=0) if len(idx) else idx.reshape(0, 3)


def voxel_volume(points: np.ndarray, voxel_m: float) -> float:
    """Occupied voxel count times voxel_m^3 (m^3)."""
    return len(occupied_voxels(points, voxel_m)) * voxel_m**3


def _largest_slice_count(voxels: np.ndarray, axis: int) -> int:
    """Most voxels sharing one index along `axis`, i.e. in one slice normal to that axis."""
    if not len(voxels):
        return 0
    return int(np.unique(voxels[:, axis], return_counts=True)[1].max())


def max_vertical_cross_section(points: np.ndarray, voxel_m: float) -> float:
    """Largest occupied area (m^2) of one-voxel-thick xz- (fixed y) and yz-slices (fixed x)."""
    voxels = occupied_voxels(points, voxel_m)
    return max(_largest_slice_count(voxels, 0), _largest_slice_count(voxels, 1)) * voxel_m**2


def max_horizontal_radius(points: np.ndarray, rail_y: float | None = None) -> float:
    """Largest horizontal distance from the base's vertical axis (m).

    rail_y None: the base axis is the world z axis, distance hypot(x, y).
    rail_y given: the base rides a rail along x, its axis sweeping the plane y = rail_y,
    and the distance is taken perpendicular to the rail, |y - rail_y|.
    """
    p = np.asarray(points, dtype=float)
    if rail_y is None:
        return float(np.hypot(p[:, 0], p[:, 1]).max())
    return float(np.abs(p[:, 1] - rail_y).max())


def workspace_metrics(
    points: np.ndarray, voxel_m: float, rail_y: float | None = None
) -> WorkspaceMetrics:
    """All of Table II's measures, and the envelope, of one point cloud (N, 3) in m."""
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or not len(p):
        raise ValueError("points must be a non-empty (N, 3) array")
    voxels = occupied_voxels(p, voxel_m)
    slice_count = max(_largest_slice_count(voxels, 0), _largest_slice_count(voxels, 1))
    return WorkspaceMetrics(
        n_points=len(p),
        voxel_m=voxel_m,
        volume_m3=len(voxels) * voxel_m**3,
        max_horizontal_radius_m=max_horizontal_radius(p, rail_y),
        max_vertical_cross_section_m2=slice_count * voxel_m**2,
        lower_m=_point(p.min(axis=0)),
        upper_m=_point(p.max(axis=0)),
    )


def _point(v: np.ndarray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])
