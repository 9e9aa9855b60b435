"""What the trajectory service's Zenoh callbacks hand its owner (the stream's thread,
service.py): the events posted to its inbox, the one-slot mailbox for arm/state/joints, and
the publishers only the owner puts on."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from common.messages import MotionGoal


@dataclass(frozen=True)
class InputArrived:
    handle: Callable[[object, int], object]  # the executor's on_mode, on_odom or on_jog
    message: object
    at_ns: int


@dataclass(frozen=True)
class GoalArrived:
    query: zenoh.Query
    goal: MotionGoal
    arrived_ns: int  # perf_counter_ns in the callback: the first setpoint's latency from it


@dataclass(frozen=True)
class CancelArrived:
    query: zenoh.Query


class LatestPayload:
    """The newest payload and its arrival time: put by a Zenoh callback (one reference
    assignment, no lock), taken by the owner once, when it needs it."""

    def __init__(self) -> None:
        self._latest: tuple[bytes, int] | None = None
        self._taken: tuple[bytes, int] | None = None

    def put(self, payload: bytes, at_ns: int) -> None:
        self._latest = (payload, at_ns)

    def take(self) -> tuple[bytes, int] | None:
        """The newest one if it was not taken yet, else None."""
        latest = self._latest
        if latest is None or latest is self._taken:
            return None
        self._taken = latest
        return latest


@dataclass(frozen=True)
class Publishers:
    cmd: object
    status: object
    log: object = None  # arm/log/trajectory: what a replay of this service needs
    stats: object = None
    fault: object = None  # arm/fault: warnings (pose_in_collision)
