"""The data the bridge's core takes and gives, with no can/canopen import: what a SYNC brought
back, events from the bus, faults, and one cycle's output."""

from __future__ import annotations

import time
from dataclasses import dataclass, field


@dataclass
class Feedback:
    """What one SYNC brought back, per axis in joint order."""

    statusword: list[int]
    position: list[int]  # counts
    torque: list[int]  # per mille
    velocity: list[int | None]  # counts/s, when TPDO2 is mapped
    received: list[bool]


@dataclass(frozen=True)
class BusEvent:
    kind: str  # "emcy", "bus_error", "rebooted", "reconfigured", "reconfigure_failed"
    axis: str | None
    code: int
    message: str
    stamp: float = field(default_factory=time.monotonic)


@dataclass(frozen=True)
class FaultEvent:
    code: str
    axis: str | None
    message: str
    severity: str = "error"


@dataclass(frozen=True)
class CycleOutput:
    controlwords: list[int]
    targets: list[int]  # counts (CSP) or counts/s (CSV)
    velocity_offsets: list[int | None]  # counts/s for RPDO2 (CSP axes with cycle.velocity_offset)
    position: list[float]  # measured, SI
    velocity: list[float]
    effort: list[float]  # N m at the motor
    drive_state: list[str]
    faults: list[FaultEvent]
    latched: FaultEvent | None = None  # the fault latched after this cycle, until a reset
