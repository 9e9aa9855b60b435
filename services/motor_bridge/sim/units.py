"""The drive's user units: the factor group (0x608F, 0x6091, 0x6092) and what it stands for.

Position user units = increments / (encoder increments per motor revolution x motor revolutions
per shaft revolution / feed per shaft revolution); velocity in position units per second,
acceleration per second squared (CiA 402 ed. 4, factor group). The simulated mechanism stays
the same; only the scale of every position, velocity and acceleration object changes.
"""

from __future__ import annotations

from services.motor_bridge.sim.comm_objects import ERROR_HISTORY, ERROR_HISTORY_DEPTH
from services.motor_bridge.sim.dictionary import (
    FEED_CONSTANT,
    GEAR_RATIO,
    POSITION_ENCODER_RESOLUTION,
    SI_UNIT_POSITION,
    SI_UNIT_VELOCITY,
)

FACTOR_OBJECTS = (POSITION_ENCODER_RESOLUTION, GEAR_RATIO, FEED_CONSTANT)
ABORT_VALUE_TOO_LOW = 0x0609_0032
__all__ = [
    "FACTOR_OBJECTS",
    "ABORT_VALUE_TOO_LOW",
    "SI_UNIT_POSITION",
    "SI_UNIT_VELOCITY",
    "user_per_unit",
    "si_codes",
    "push_history",
    "clear_history",
]


def increments_per_user_unit(values: dict) -> float:
    enc, gear, feed = ((values[(i, 1)], values[(i, 2)]) for i in FACTOR_OBJECTS)
    return enc[0] / enc[1] * gear[0] / gear[1] / (feed[0] / feed[1])


def user_per_unit(values: dict, counts_per_unit: float) -> float:
    """User units per m or rad of the joint, for a mechanism of `counts_per_unit` increments."""
    return counts_per_unit / increments_per_user_unit(values)


def si_codes(values: dict, defaults: dict) -> tuple[int, int]:
    """0x60A8/0x60A9 after a factor group write: the power-up units while the factor is the
    power-up one, else 0 (not an SI unit: whatever the master made it)."""
    same = abs(increments_per_user_unit(values) / increments_per_user_unit(defaults) - 1) < 1e-12
    if same:
        return defaults[(SI_UNIT_POSITION, 0)], defaults[(SI_UNIT_VELOCITY, 0)]
    return 0, 0


def push_history(values: dict, code: int) -> None:
    """0x1003: the newest error in sub 1, older ones shifted down, at most ERROR_HISTORY_DEPTH."""
    count = min(values[(ERROR_HISTORY, 0)] + 1, ERROR_HISTORY_DEPTH)
    for sub in range(count, 1, -1):
        values[(ERROR_HISTORY, sub)] = values[(ERROR_HISTORY, sub - 1)]
    values[(ERROR_HISTORY, 1)] = code & 0xFFFF
    values[(ERROR_HISTORY, 0)] = count


def clear_history(values: dict) -> None:
    for sub in range(0, ERROR_HISTORY_DEPTH + 1):
        values[(ERROR_HISTORY, sub)] = 0
