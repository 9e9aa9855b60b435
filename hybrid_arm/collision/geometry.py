"""The arm as capsules, vectorized over configurations: pure numpy, no I/O.

Every moving body is a capsule (a segment and a radius), placed from the kinematics' own
frames (`hybrid_arm.kinematics.core`), so the geometry and the FK cannot disagree:

    carriage1/2  along the rail at each carriage centre, width carriage.width_m, resting on z = 0
    bar1/2       the parallel links, from the pivot (slider, 0, h) to the gear axis at height
                 h + sqrt(d1^2 - half^2), x = mid -/+ e2/2
    platform     from the midpoint of the gear axes up to point C (the joint-1 base)
    link2        C -> joint 2 (d2)          link3   joint 2 -> joint 3 (d3)
    link4        joint 3 -> P (d4, the roll axis)
    tool         the last tool_length_m before P, the gripper
The rail is fixed: a capsule along x at z = -rail_radius (its top at z = 0), checked only
against the arm itself. Radii and margins come from `CollisionGeometry` (defaults below; a
`[collision]` table in the arm model file overrides them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from common.config import ArmModel
from common.errors import ConfigError
from hybrid_arm.kinematics.core import ArmKinematics

BODIES = ("carriage1", "carriage2", "bar1", "bar2", "platform", "link2", "link3", "link4", "tool")
RAIL = "rail"
#: The self-collision pairs that matter (bodies not joined to each other): the linkage and the
#: wrist against the rail, the wrist and tool against the carriages, link 4 and the tool against
#: the linkage and the platform, and the tool folded back onto link 2.
SELF_PAIRS = (
    (RAIL, "bar1"),
    (RAIL, "bar2"),
    (RAIL, "platform"),
    (RAIL, "link3"),
    (RAIL, "link4"),
    (RAIL, "tool"),
    ("carriage1", "link3"),
    ("carriage1", "link4"),
    ("carriage1", "tool"),
    ("carriage2", "link3"),
    ("carriage2", "link4"),
    ("carriage2", "tool"),
    ("bar1", "link4"),
    ("bar1", "tool"),
    ("bar2", "link4"),
    ("bar2", "tool"),
    ("platform", "link4"),
    ("platform", "tool"),
    ("link2", "link4"),
    ("link2", "tool"),
)


@dataclass(frozen=True)
class CollisionGeometry:
    """Capsule radii (m), the tool's length (m) and the clearances a path must keep (m)."""

    carriage_radius_m: float = 0.030
    bar_radius_m: float = 0.015
    platform_radius_m: float = 0.040
    link2_radius_m: float = 0.030
    link3_radius_m: float = 0.030
    link4_radius_m: float = 0.025
    tool_radius_m: float = 0.035
    tool_length_m: float = 0.050
    rail_radius_m: float = 0.020
    margin_m: float = 0.020  # to every obstacle
    self_margin_m: float = 0.005  # between the arm's own bodies

    def radii(self) -> np.ndarray:
        """(len(BODIES),) radius of each body in BODIES order."""
        by_name = {
            "carriage1": self.carriage_radius_m,
            "carriage2": self.carriage_radius_m,
            "bar1": self.bar_radius_m,
            "bar2": self.bar_radius_m,
            "platform": self.platform_radius_m,
            "link2": self.link2_radius_m,
            "link3": self.link3_radius_m,
            "link4": self.link4_radius_m,
            "tool": self.tool_radius_m,
        }
        return np.array([by_name[b] for b in BODIES])


def collision_geometry_from_dict(
    table: dict, model: ArmModel, where: str = "collision"
) -> CollisionGeometry:
    """A CollisionGeometry from a `[collision]` table (missing keys keep their defaults)."""
    names = {f.name for f in fields(CollisionGeometry)}
    for key, value in table.items():
        if key not in names:
            raise ConfigError(
                f"{where}.{key}", f"unknown key; expected one of {', '.join(sorted(names))}"
            )
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
        ):
            raise ConfigError(f"{where}.{key}", f"expected a finite number, got {value!r}")
        if value < 0 or (value == 0 and key.endswith("radius_m")) or value > 1.0:
            raise ConfigError(f"{where}.{key}", f"expected a length in (0, 1] m, got {value!r}")
    geo = CollisionGeometry(**{k: float(v) for k, v in table.items()})
    if geo.tool_length_m > model.d4_m:
        raise ConfigError(f"{where}.tool_length_m", f"must be at most d4 ({model.d4_m:g} m)")
    if geo.carriage_radius_m > model.carriage_width_m / 2:
        raise ConfigError(f"{where}.carriage_radius_m", "must be at most half the carriage width")
    return geo


class ArmGeometry:
    """Capsules of the arm at many configurations at once; arrays in, arrays out."""

    def __init__(self, model: ArmModel, geometry: CollisionGeometry | None = None):
        self.model = model
        self.geometry = geometry or CollisionGeometry()
        self.kinematics = ArmKinematics(model)
        self.radii = self.geometry.radii()
        g = self.geometry
        self.rail = (
            np.array([0.0, 0.0, -g.rail_radius_m]),
            np.array([model.rail_length_m, 0.0, -g.rail_radius_m]),
            g.rail_radius_m,
        )

    def segments(self, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Segment ends (a, b), each (N, len(BODIES), 3), at joints (N, 6) or (6,)."""
        q = np.atleast_2d(np.asarray(joints, dtype=float))
        m, g = self.model, self.geometry
        n = len(q)
        frames = self.kinematics.frames(q)
        c = frames[0][:, :3, 3]
        o2 = frames[2][:, :3, 3]
        o3 = frames[3][:, :3, 3]
        p = frames[4][:, :3, 3]
        approach = frames[4][:, :3, 2]
        mid = (q[:, 0] + q[:, 1]) / 2
        gear_z = c[:, 2] - m.e1_m
        a = np.empty((n, len(BODIES), 3))
        b = np.empty((n, len(BODIES), 3))
        inset = m.carriage_width_m / 2 - g.carriage_radius_m
        for k, s in enumerate((q[:, 0], q[:, 1])):
            a[:, k] = np.stack([s - inset, np.zeros(n), np.full(n, g.carriage_radius_m)], axis=-1)
            b[:, k] = np.stack([s + inset, np.zeros(n), np.full(n, g.carriage_radius_m)], axis=-1)
        for k, (s, side) in enumerate(((q[:, 0], -1.0), (q[:, 1], 1.0)), start=2):
            a[:, k] = np.stack([s, np.zeros(n), np.full(n, m.h_m)], axis=-1)
            b[:, k] = np.stack([mid + side * m.e2_m / 2, np.zeros(n), gear_z], axis=-1)
        a[:, 4] = np.stack([mid, np.zeros(n), gear_z], axis=-1)
        b[:, 4] = c
        a[:, 5], b[:, 5] = c, o2
        a[:, 6], b[:, 6] = o2, o3
        a[:, 7], b[:, 7] = o3, p
        a[:, 8], b[:, 8] = p - g.tool_length_m * approach, p
        return a, b

    def body_index(self, name: str) -> int:
        return BODIES.index(name)
