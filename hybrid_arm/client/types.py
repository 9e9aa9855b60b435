"""The client's value types (typed, numpy arrays in and out), argument checks and the jogger."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from common.errors import MessageError
from hybrid_arm.client import errors

if TYPE_CHECKING:
    from hybrid_arm.client.arm import Arm

JOG_REFRESH_S = 0.05  # well inside the trajectory's 0.25 s deadman


class IKResult(NamedTuple):  # a tuple, not a frozen dataclass: a 10k batch builds 10k of them
    solutions: np.ndarray  # (n, 6), best first; empty when unreachable
    reason: str  # empty when solutions exist, else why not


@dataclass(frozen=True)
class Pose:
    position: np.ndarray  # (3,) m in frame A
    orientation: np.ndarray  # (4,) unit quaternion [x, y, z, w]
    within_limits: bool = True


@dataclass(frozen=True)
class Joints:
    position: np.ndarray  # (6,) m, m, rad x4
    velocity: np.ndarray
    effort: np.ndarray
    drive_state: tuple[str, ...]
    stamp_ns: int
    age_s: float  # on this host's clock when it was read
    fault: str | None = None


def _argument(build: Callable[[], Any]) -> Any:
    try:
        return build()
    except MessageError as exc:
        raise errors.ArgumentError(exc.field or "payload", exc.message) from None


def _floats(value, name: str, shape: tuple[int, ...]) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise errors.ArgumentError(name, f"expected numbers of shape {shape}") from None
    if array.shape[-len(shape) :] != shape:
        raise errors.ArgumentError(
            name, f"expected shape {shape} (or a batch of it), got {array.shape}"
        )
    if not np.isfinite(array).all():
        raise errors.ArgumentError(name, "expected finite numbers")
    return array


class Jogger:
    """`with arm.jogging("tool") as jog: jog.velocity = [...]`: refreshed until the block ends."""

    def __init__(self, arm: Arm, frame: str):
        self.arm, self.frame = arm, frame
        self.velocity = np.zeros(6)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="arm-jog", daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(JOG_REFRESH_S):
            try:
                self.arm.jog(self.velocity, self.frame)
            except (
                errors.ArmClientError
            ):  # closed, or a bad velocity set: the deadman stops the arm
                return

    def __enter__(self) -> Jogger:
        self.arm.jog(self.velocity, self.frame)  # checks the arguments at once
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.arm.jog(np.zeros(6), self.frame)
