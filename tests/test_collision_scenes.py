"""Greenhouse scenes (tests/data/scenes/, world files): travelling along the rail at full
height and at the deepest split, checked by the path checker at the streaming rate. A start on
issue 16's scenes; the `reach` planner that chooses between such routes is not written yet."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.config import load_arm_model
from hybrid_arm.collision.checker import ArmChecker
from hybrid_arm.collision.world import load_world_file

SCENES = Path(__file__).resolve().parent / "data" / "scenes"
MODEL = load_arm_model()
CHECKER = ArmChecker(MODEL)
DT = 0.002
HEIGHT = MODEL.min_carriage_spacing_m + 0.4 * (
    MODEL.max_carriage_spacing_m - MODEL.min_carriage_spacing_m
)
UPRIGHT = np.array([0.05, 0.05 + HEIGHT, 0.0, 0.0, 0.0, 0.0])  # joints 1-4 at zero, wrist down
SPLIT = np.array([0.05, 0.05 + MODEL.max_carriage_spacing_m - 1e-3, 0.0, 0.0, np.pi / 2, 0.0])


def along_rail(start: np.ndarray, travel_m: float) -> np.ndarray:
    """Both carriages by travel_m at 0.5 m/s, sampled at the streaming rate."""
    n = int(np.ceil(travel_m / (0.5 * DT)))
    return start + np.linspace(0, travel_m, n + 1)[:, None] * np.array([1, 1, 0, 0, 0, 0])


@pytest.mark.parametrize(
    "scene, upright_passes, split_passes",
    [
        ("table_between", False, True),
        ("pipe_overhead", True, True),
        ("beam_across", False, True),
        ("low_beam", False, False),
    ],
)
def test_travelling_through_a_scene(scene, upright_passes, split_passes):
    world = load_world_file(SCENES / f"{scene}.toml")
    end = MODEL.joints["slider2"].max_position - 0.005  # the front carriage near the far end
    upright = CHECKER.check_path(world, along_rail(UPRIGHT, end - UPRIGHT[1]), DT)
    split = CHECKER.check_path(world, along_rail(SPLIT, end - SPLIT[1]), DT)
    assert (upright is None) == upright_passes, upright and upright.message()
    assert (split is None) == split_passes, split and split.message()
    for hit in (upright, split):
        if hit is not None:
            assert hit.obstacle in world.ids() and not hit.self_collision
            assert hit.index > 0  # clear at the start: blocked on the way
