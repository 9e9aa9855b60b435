"""Online motions, recomputed every cycle from live inputs: holding the end pose while the
mobile base moves, and teleop jogging. Pure: the inputs come in through callables that the
executor feeds from arm/base/odom and arm/teleop/jog.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from services.kinematics.core import ArmKinematics
from services.trajectory import profiles
from services.trajectory.config import TrajectoryConfig
from services.trajectory.motions import Motion
from services.trajectory.profiles import Limits, State

#: (x, vx) of the base extrapolated to the given wall time, or None when odometry is stale
OdomFn = Callable[[float], "tuple[float, float] | None"]
#: (frame, velocity[6]) of the newest jog, or None once the deadman has expired
JogFn = Callable[[float], "tuple[str, np.ndarray] | None"]


def braking_distance(v: np.ndarray, a_max: np.ndarray, j_max: np.ndarray) -> np.ndarray:
    """A bound on the jerk-limited stopping distance from speed |v| at zero acceleration."""
    v = np.abs(v)
    return v * v / (2 * a_max) + v * a_max / j_max


class _Online(Motion):
    duration = None

    def __init__(self, start: State):
        self.last = start
        self.t_last = 0.0
        self.t0_abs = 0.0

    def anchor(self, t0_abs: float) -> None:
        self.t0_abs = t0_abs


class HoldPoseMotion(_Online):
    """Both carriages move opposite to the base, so the whole arm above them, and with it the
    end pose, stays put in the world. Aborts with `rail_limit` while it can still stop before a
    carriage reaches its limit, and with `odometry_lost` when odometry goes stale."""

    def __init__(self, start: State, odom: OdomFn, limits: Limits, lower: np.ndarray, upper: np.ndarray,
                 config: TrajectoryConfig):
        super().__init__(start)
        self.odom, self.config = odom, config
        self.limits = Limits(limits.velocity[:2], limits.acceleration[:2], limits.jerk[:2])
        self.lower, self.upper = lower[:2] + config.rail_margin_m, upper[:2] - config.rail_margin_m
        self.x0: float | None = None
        self.time_left_s: float | None = None

    def sample(self, t: float) -> State:
        if self.abort_reason:
            return self.last
        odom = self.odom(self.t0_abs + t)
        if odom is None:
            self.abort_reason = "odometry_lost"
            return self.last
        x, vx = odom
        if self.x0 is None:
            self.x0, self.s0 = x, self.last.position[:2].copy()
        target = State(self.s0 - (x - self.x0), np.full(2, -vx), np.zeros(2))
        now = State(self.last.position[:2], self.last.velocity[:2], self.last.acceleration[:2])
        step = profiles.toward_state(now, target, self.limits, t - self.t_last) if t > self.t_last else now
        if not self._room_to_stop(step, vx):
            self.abort_reason = "rail_limit"
            return self.last
        position, velocity, acceleration = (x.copy() for x in (self.last.position, self.last.velocity, self.last.acceleration))
        position[:2], velocity[:2], acceleration[:2] = step.position, step.velocity, step.acceleration
        velocity[2:] = acceleration[2:] = 0.0
        self.last, self.t_last = State(position, velocity, acceleration), t
        return self.last

    def _room_to_stop(self, step: State, vx: float) -> bool:
        """Time left at the base's speed, and whether a stop begun next cycle still ends inside."""
        v = step.velocity
        room = np.where(v < 0, step.position - self.lower, self.upper - step.position)
        heading = step.position - self.lower if vx > 0 else self.upper - step.position   # carriages go -vx
        self.time_left_s = float(max(np.min(heading), 0.0) / abs(vx)) if abs(vx) > 1e-9 else None
        reach = braking_distance(v, self.limits.acceleration, self.limits.jerk) + np.abs(v) * self.config.period_s
        return bool(np.all((room > reach) | (np.abs(v) < 1e-9)) and np.all(step.position >= self.lower - 1e-9)
                    and np.all(step.position <= self.upper + 1e-9))


class JogMotion(_Online):
    """Teleop: joint or tool-frame velocities through ruckig's velocity interface. Stops
    (jerk-limited) before a joint limit or a carriage constraint, and when the deadman
    expires; finished once at rest without a live jog."""

    DAMPING = 0.01    # damped least squares near singular poses, in the Jacobian's units

    def __init__(self, kin: ArmKinematics, start: State, jog: JogFn, limits: Limits, config: TrajectoryConfig):
        super().__init__(start)
        self.kin, self.jog, self.limits, self.config = kin, jog, limits, config
        self._done = False

    def finished(self, t: float) -> bool:
        return self._done

    def _target_velocity(self, frame: str, velocity: np.ndarray) -> np.ndarray:
        q = self.last.position
        if frame == "joint":
            qd = velocity.copy()
        else:
            rot = self.kin.fk(q)[1][0]
            twist = np.concatenate([rot @ velocity[:3], rot @ velocity[3:]])
            jac = self.kin.jacobian(q)[0]
            qd = jac.T @ np.linalg.solve(jac @ jac.T + self.DAMPING ** 2 * np.eye(6), twist)
        over = np.max(np.abs(qd) / self.limits.velocity)
        return qd / over if over > 1 else qd

    def _blocked(self, target: np.ndarray) -> bool:
        """Whether going on toward `target` would pass a limit before a stop could end."""
        q, v = self.last.position, self.last.velocity
        reach = braking_distance(np.maximum(np.abs(v), np.abs(target)), self.limits.acceleration, self.limits.jerk)
        reach = reach + np.abs(target) * self.config.period_s
        m = self.kin.model
        toward_upper = (target > 0) & (q + reach >= self.kin.upper)
        toward_lower = (target < 0) & (q - reach <= self.kin.lower)
        spacing, rate = q[1] - q[0], target[1] - target[0]
        spacing_reach = reach[0] + reach[1]
        squeeze = rate < 0 and spacing - spacing_reach <= m.min_carriage_spacing_m
        stretch = rate > 0 and spacing + spacing_reach >= m.max_carriage_spacing_m
        return bool(toward_upper.any() or toward_lower.any() or squeeze or stretch)

    def sample(self, t: float) -> State:
        jog = self.jog(self.t0_abs + t)
        target = np.zeros(6) if jog is None else self._target_velocity(*jog)
        if jog is not None and self._blocked(target):
            target = np.zeros(6)
        dt = t - self.t_last
        if dt > 0:
            self.last = profiles.velocity_step(self.last, target, self.limits, dt)
            self.t_last = t
        if jog is None and not np.any(np.abs(self.last.velocity) > 1e-9):
            self._done = True
        return self.last
