"""The drive's homing procedure (CiA 402 mode 6), one cycle at a time.

Methods 17/18: run towards the negative/positive limit switch at the switch-search speed, back
off it at the zero-search speed, and take the switch edge as home. Methods 35/37: the current
position is home. Speeds in joint units per second; the drive converts from counts.
"""

from __future__ import annotations

from enum import Enum

from services.motor_bridge.protocol import cia402

LIMIT_SWITCH_METHODS = {17: -1, 18: +1}  # method -> search direction
CURRENT_POSITION_METHODS = (35, 37)
SUPPORTED_METHODS = frozenset((*LIMIT_SWITCH_METHODS, *CURRENT_POSITION_METHODS))


class Phase(Enum):
    IDLE = "not started"
    SEARCH = "searching the switch"
    LEAVE = "backing off the switch"
    STOP = "stopping"
    DONE = "attained"
    INTERRUPTED = "interrupted"
    ERROR = "error"


class Homing:
    """One homing run. `step()` returns the velocity command and whether home is set this cycle."""

    def __init__(self, cycle_s: float, timeout_s: float = 60.0):
        self.cycle_s, self.timeout_s = cycle_s, timeout_s
        self.phase = Phase.IDLE
        self.velocity = 0.0
        self.elapsed = 0.0
        self.method = 0
        self._switch_speed = self._zero_speed = self._accel = 0.0
        self._home_pending = False

    def start(
        self,
        method: int,
        switch_speed: float,
        zero_speed: float,
        acceleration: float,
        velocity: float,
    ) -> None:
        self.method, self.elapsed, self.velocity = method, 0.0, velocity
        self._switch_speed, self._zero_speed, self._accel = switch_speed, zero_speed, acceleration
        self._home_pending = method in CURRENT_POSITION_METHODS
        if self._home_pending:
            self.phase = Phase.STOP  # home is set on the first step
        elif method in LIMIT_SWITCH_METHODS:
            self.phase = Phase.SEARCH
        else:
            self.phase = Phase.ERROR

    def interrupt(self) -> None:
        if self.phase in (Phase.SEARCH, Phase.LEAVE, Phase.STOP):
            self.phase = Phase.INTERRUPTED

    @property
    def active(self) -> bool:
        return self.phase in (Phase.SEARCH, Phase.LEAVE, Phase.STOP)

    def _ramp(self, goal: float) -> None:
        step = self._accel * self.cycle_s
        delta = goal - self.velocity
        self.velocity = (
            goal if abs(delta) <= step else self.velocity + (step if delta > 0 else -step)
        )

    def step(self, switch_active: bool, stopped: bool) -> tuple[float, bool]:
        home_now = False
        self.elapsed += self.cycle_s
        if self.active and self.elapsed > self.timeout_s:
            self.phase = Phase.ERROR
        direction = LIMIT_SWITCH_METHODS.get(self.method, 0)
        if self.phase == Phase.SEARCH:
            if switch_active:
                self.phase = Phase.LEAVE
            else:
                self._ramp(direction * self._switch_speed)
        if self.phase == Phase.LEAVE:
            if not switch_active and (self.velocity * direction) < 0:
                self.phase, home_now = Phase.STOP, True  # the switch edge
            else:
                self._ramp(-direction * self._zero_speed)
        elif self.phase == Phase.STOP:
            home_now, self._home_pending = self._home_pending, False
            self._ramp(0.0)
            if self.velocity == 0.0 and stopped:
                self.phase = Phase.DONE
        elif self.phase in (Phase.INTERRUPTED, Phase.ERROR, Phase.IDLE, Phase.DONE):
            self._ramp(0.0)
        return self.velocity, home_now

    def status_bits(self, stopped: bool) -> int:
        """Statusword bits 10 (target reached), 12 (attained) and 13 (error) for this phase."""
        if self.phase == Phase.DONE:
            return cia402.SW_TARGET_REACHED | cia402.SW_MODE_12
        if self.phase == Phase.ERROR:
            return cia402.SW_MODE_13 | (cia402.SW_TARGET_REACHED if stopped else 0)
        if self.phase in (Phase.IDLE, Phase.INTERRUPTED):
            return cia402.SW_TARGET_REACHED
        return 0
