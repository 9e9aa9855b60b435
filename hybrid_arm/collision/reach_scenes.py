"""Reach scenes: a world file and fruit targets with the outcome expected (tests, benchmarks).

A targets file (tests/data/scenes/reach_targets.toml) holds `[[targets]]` tables: `name`,
`scene` (a world file `<scene>.toml` beside it), `start` (6 joints), `position` (m),
`pitch_deg` or `orientation` ([x, y, z, w]), `approach_m`, and `expect`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.errors import ConfigError, MessageError
from hybrid_arm.collision.reach_types import REASONS, ReachTarget
from hybrid_arm.collision.world import World, load_world_file

EXPECTS = ("straight", "ducked", "solved", *REASONS)


@dataclass(frozen=True)
class ReachScene:
    name: str
    scene: str
    world: World
    start: np.ndarray
    target: ReachTarget
    expect: str


def load_reach_scenes(path: str | Path) -> list[ReachScene]:
    """Every target of a targets file, with its world; a bad entry names the file and field."""
    path = Path(path)
    data = tomllib.loads(path.read_text())
    out = []
    for k, entry in enumerate(data.get("targets", [])):
        where = f"{path.name}: targets[{k}]"
        try:
            out.append(_scene(path.parent, entry))
        except MessageError as exc:
            raise ConfigError(f"{where}.{exc.field}", exc.message) from None
        except KeyError as exc:
            raise ConfigError(f"{where}.{exc.args[0]}", "missing") from None
    return out


def _scene(folder: Path, entry: dict) -> ReachScene:
    expect = entry["expect"]
    if expect not in EXPECTS:
        raise MessageError("expect", f"expected one of {', '.join(EXPECTS)}, got {expect!r}")
    pitch = entry.get("pitch_deg")
    target = ReachTarget(
        position_m=np.array(entry["position"], dtype=float),
        orientation=None if "orientation" not in entry else np.array(entry["orientation"], float),
        pitch_rad=None if pitch is None else math.radians(pitch),
        approach_m=float(entry.get("approach_m", 0.0)),
    )
    return ReachScene(
        entry["name"],
        entry["scene"],
        load_world_file(folder / f"{entry['scene']}.toml"),
        np.array(entry["start"], dtype=float),
        target,
        expect,
    )
