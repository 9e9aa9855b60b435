"""armctl status's world line: the obstacle count of the newest arm/world/state and the nearest
clearance of the newest joint state to it (issue 16).

The clearance is computed here, with hybrid_arm.collision's checker on the arm model's
geometry and margins (the `[collision]` table, as the trajectory reads it), from the newest
arm/state/joints, arm/world/state and arm/base/odom (world-frame obstacles stand where the
base's x puts them). One configuration against the world costs tens of microseconds, so it is
computed at every redraw.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from common.messages import BaseOdom, JointState
from common.world_messages import WorldState

log = logging.getLogger("armctl.status")
IDS_SHOWN = 6  # the first few obstacle ids in the text view


@dataclass(frozen=True)
class WorldSummary:
    """What the status shows of the world. `nearest` is None with `why` saying why."""

    version: int
    ids: tuple[str, ...]
    margin_m: float
    nearest_body: str | None = None
    nearest_obstacle: str | None = None
    clearance_m: float | None = None
    why: str = ""

    def to_dict(self) -> dict:
        nearest = (
            None
            if self.clearance_m is None
            else {
                "body": self.nearest_body,
                "obstacle": self.nearest_obstacle,
                "clearance_m": self.clearance_m,
            }
        )
        return {
            "version": self.version,
            "obstacles": len(self.ids),
            "margin_m": self.margin_m,
            "nearest": nearest,
            "why": self.why,
        }

    def text(self) -> str:
        """Two lines: the world, and the nearest clearance (or why there is none)."""
        shown = ", ".join(self.ids[:IDS_SHOWN]) + (", ..." if len(self.ids) > IDS_SHOWN else "")
        count = f"{len(self.ids)} obstacle{'' if len(self.ids) == 1 else 's'}"
        head = f"version {self.version}: {count}" + (f" ({shown})" if self.ids else "")
        if self.clearance_m is None:
            return f"{head}\nnearest: none ({self.why})"
        mm = self.clearance_m * 1e3
        if self.clearance_m < 0:
            near = f"IN COLLISION: {self.nearest_body} {-mm:.1f} mm into {self.nearest_obstacle}"
        else:
            near = f"nearest: {self.nearest_body} {mm:.1f} mm from {self.nearest_obstacle}"
            if self.clearance_m < self.margin_m:
                near += f", inside the {self.margin_m * 1e3:.0f} mm margin"
        return f"{head}\n{near}"


class NearestClearance:
    """The checker, built at the first world with obstacles (the arm model and its geometry
    read once), and the summary of the newest messages."""

    def __init__(self, checker=None):
        self._checker = checker

    def checker(self):
        if self._checker is None:
            from common.config import load_arm_model
            from hybrid_arm.collision.checker import ArmChecker
            from hybrid_arm.collision.world import load_collision_geometry

            model = load_arm_model()
            self._checker = ArmChecker(model, load_collision_geometry(model))
        return self._checker

    def summary(
        self, world: WorldState | None, joints: JointState | None, odom: BaseOdom | None = None
    ) -> WorldSummary | None:
        """None with no world received; else the count and the nearest clearance."""
        if world is None:
            return None
        from hybrid_arm.collision.world import World

        ids = tuple(o.id for o in world.obstacles)
        checker = self.checker()
        margin = float(checker.geometry.margin_m)
        if not ids:
            return WorldSummary(world.version, ids, margin, why="no obstacles")
        if joints is None:
            return WorldSummary(world.version, ids, margin, why="no joint state yet")
        obstacles = World(tuple(world.obstacles), world.version).in_frame_a(
            odom.x if odom is not None else 0.0
        )
        try:
            hit = checker.nearest(np.asarray(joints.position, dtype=float), obstacles)
        except (ValueError, FloatingPointError) as exc:  # joints where the linkage cannot close
            log.debug("no clearance at %s: %s", joints.position, exc)
            hit = None
        if hit is None or not np.isfinite(hit.clearance_m):
            return WorldSummary(world.version, ids, margin, why="the joints have no valid pose")
        return WorldSummary(
            world.version, ids, margin, hit.body, hit.obstacle, float(hit.clearance_m)
        )
