"""Online motions, recomputed every cycle from live inputs: holding the end pose while the
mobile base moves, and teleop jogging. Pure: each sample gets the tick's `Inputs` (the base's
odometry and the live jog, resolved for the setpoint's time from arm/base/odom and
arm/teleop/jog) and reports a give-up in its `Sample`, never through the executor.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from common.config import JOINT_NAMES
from common.inputs import short
from hybrid_arm.kinematics.core import ArmKinematics
from services.trajectory import profiles
from services.trajectory.config import TrajectoryConfig
from services.trajectory.motions import Motion, Sample
from services.trajectory.profiles import Limits, State

if TYPE_CHECKING:
    from services.trajectory.inputs import Inputs
    from services.trajectory.world_check import WorldGuard


def can_stop_within(
    state: State,
    limits: Limits,
    lower: np.ndarray,
    upper: np.ndarray,
    origin: np.ndarray | None = None,
) -> bool:
    """Whether a jerk-limited stop begun at `state` stays inside [lower, upper] all the way
    (ruckig's exact position extrema of that stop). An axis already past a bound at `origin`
    (default: the state's own position; a quick stop can coast past a limit) may stay there
    or move back, never further out."""
    origin = state.position if origin is None else origin
    lower, upper = np.minimum(lower, origin), np.maximum(upper, origin)
    if not np.any(state.velocity) and not np.any(state.acceleration):
        return bool(np.all(state.position >= lower) and np.all(state.position <= upper))
    low, high = profiles.to_velocity(state, np.zeros_like(state.position), limits).extrema()
    return bool(np.all(low >= lower) and np.all(high <= upper))


#: A jog's stop is sampled this often (the check runs every cycle: one ruckig call and ~70
#: samples, not a stop per constraint). Between two samples an extremum (where a velocity, or
#: the carriages' relative velocity, is zero) is missed by at most a dt^2 / 8: 0.05 mm of
#: spacing (a1 + a2 = 10 m/s^2), 0.1 mrad of a joint.
STOP_SAMPLE_S = 0.006


def stop_positions(stop: profiles.Profile) -> np.ndarray:
    """(N, dofs) positions along a stop every STOP_SAMPLE_S, its start and end included."""
    times = np.append(np.arange(0.0, stop.duration, STOP_SAMPLE_S), stop.duration)
    return stop.positions(times)


def jog_problem(frame: str, v: np.ndarray, limits: Limits, config: TrajectoryConfig) -> str | None:
    """Why a jog is refused, or None: one faster than the arm may go is refused, not scaled
    down to full speed: joint velocities beyond their limits; tool speeds beyond the
    Cartesian ones (the tool frame's joint velocities are scaled down, near a singularity)."""
    if frame == "joint":
        over = np.flatnonzero(np.abs(v) > limits.velocity * (1 + 1e-9))
        if len(over):
            j = int(over[0])
            return (
                f"velocity[{j}]: {short(float(v[j]))} beyond {JOINT_NAMES[j]}'s limit"
                f" {limits.velocity[j]:g}"
            )
        return None
    for part, name, limit in (
        (v[:3], "linear", config.max_speed_m_s),
        (v[3:], "angular", config.max_angular_speed_rad_s),
    ):
        speed = float(np.linalg.norm(part)) if np.all(np.abs(part) < 1e150) else float("inf")
        if speed > limit * (1 + 1e-9):
            return f"velocity: {name} speed {short(speed)} beyond the tool's limit {limit:g}"
    return None


class _Online(Motion):
    duration = None

    def __init__(self, start: State):
        self.last = start
        self.t_last = 0.0

    def state_at(self, t: float) -> State:
        return self.last  # not known ahead: the newest state


class HoldPoseMotion(_Online):
    """Both carriages move opposite to the base, so the whole arm above them, and with it the
    end pose, stays put in the world: the pose the arm has when the hold's first setpoint
    applies (a lead after the request; from rest the base moves on meanwhile, and a catch-up
    to the request's pose would be a burst at full carriage speed). Aborts with `rail_limit`
    while it can still stop before a carriage reaches its limit, and with `odometry_lost` when
    odometry goes stale."""

    def __init__(
        self,
        start: State,
        limits: Limits,
        lower: np.ndarray,
        upper: np.ndarray,
        config: TrajectoryConfig,
        guard: WorldGuard | None = None,
    ):
        super().__init__(start)
        self.config, self.guard = config, guard
        self.limits = Limits(limits.velocity[:2], limits.acceleration[:2], limits.jerk[:2])
        self.lower, self.upper = lower[:2] + config.rail_margin_m, upper[:2] - config.rail_margin_m
        self.x0: float | None = None
        self._time_left_s: float | None = None
        self._gave_up: str | None = None  # once given up, it stays given up

    def time_left_s(self) -> float | None:
        return self._time_left_s

    def sample(self, t: float, inputs: Inputs) -> Sample:
        if self._gave_up is None:
            self._gave_up = self._advance(t, inputs.odom)
        return Sample(self.last, self._gave_up)

    def _advance(self, t: float, odom: tuple[float, float] | None) -> str | None:
        if odom is None:
            return "odometry_lost"
        x, vx = odom
        if self.x0 is None:
            self.x0, self.s0 = x, self.last.position[:2].copy()
        step = self._track(self.s0 - (x - self.x0), -vx, t - self.t_last)
        if not self._room_to_stop(step, vx):
            return "rail_limit"
        hit = self._collision(step, x)
        if hit:
            return hit
        last = self.last
        position, velocity, acceleration = (
            a.copy() for a in (last.position, last.velocity, last.acceleration)
        )
        position[:2], velocity[:2], acceleration[:2] = (
            step.position,
            step.velocity,
            step.acceleration,
        )
        velocity[2:] = acceleration[2:] = 0.0
        self.last, self.t_last = State(position, velocity, acceleration), t
        return None

    def _track(self, target: np.ndarray, target_velocity: float, dt: float) -> State:
        """The carriages' state after dt, closing on a target that moves at target_velocity.
        Planned in the target's frame, where it stands still (a fixed goal for ruckig); a
        plan toward where the target is now would lag it for as long as it moves."""
        last = self.last
        now = State(last.position[:2], last.velocity[:2], last.acceleration[:2])
        if dt <= 0:
            return now
        target_then = target - target_velocity * dt  # where it was at the last sample
        relative = State(
            now.position - target_then, now.velocity - target_velocity, now.acceleration
        )
        room = np.maximum(self.limits.velocity - abs(target_velocity), 1e-3)
        limits = Limits(room, self.limits.acceleration, self.limits.jerk)
        step = profiles.to_position(relative, np.zeros(2), limits).at(dt)
        return State(target + step.position, target_velocity + step.velocity, step.acceleration)

    def _collision(self, step: State, x: float) -> str | None:
        """`collision: ...` when the world says stop: a stop begun next cycle would come inside
        a margin of an obstacle in frame A (it moves with the rail, the arm along it) or of the
        arm itself, or where the arm goes next is inside the margin of a world-frame obstacle
        (the hold keeps their clearance; a new world may not; from inside, it holds on)."""
        guard = self.guard
        if guard is None or guard.world_of() is None:
            return None
        q_next = self.last.position.copy()
        q_next[:2] = step.position
        ahead = State(
            step.position + step.velocity * self.config.period_s, step.velocity, step.acceleration
        )
        rows = stop_positions(profiles.to_velocity(ahead, np.zeros(2), self.limits))
        q = np.tile(q_next, (len(rows), 1))
        q[:, :2] = rows
        if guard.blocks(q, self.last.position, "A") or guard.blocks(q_next, q_next, "world", x):
            return f"collision: hold_pose: {guard.nearest_text(q[-1], x)}"
        return None

    def _room_to_stop(self, step: State, vx: float) -> bool:
        """Time left at the base's speed, and whether a stop begun next cycle still ends inside."""
        # the carriages go -vx
        heading = step.position - self.lower if vx > 0 else self.upper - step.position
        self._time_left_s = float(max(np.min(heading), 0.0) / abs(vx)) if abs(vx) > 1e-9 else None
        ahead = State(
            step.position + step.velocity * self.config.period_s, step.velocity, step.acceleration
        )
        return can_stop_within(ahead, self.limits, self.lower, self.upper)


class JogMotion(_Online):
    """Teleop: joint or tool-frame velocities through ruckig's velocity interface. Stops
    (jerk-limited) before a joint limit, a carriage constraint or a margin of the world (the
    guard's), and when the deadman expires; finished once at rest without a live jog."""

    DAMPING = 0.01  # damped least squares near singular poses, in the Jacobian's units

    def __init__(
        self,
        kin: ArmKinematics,
        start: State,
        limits: Limits,
        config: TrajectoryConfig,
        guard: WorldGuard | None = None,
    ):
        super().__init__(start)
        self.kin, self.limits, self.config, self.guard = kin, limits, config, guard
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
            qd = jac.T @ np.linalg.solve(jac @ jac.T + self.DAMPING**2 * np.eye(6), twist)
        over = np.max(np.abs(qd) / self.limits.velocity)
        return qd / over if over > 1 else qd

    def _blocked(self, target: np.ndarray, dt: float) -> bool:
        """Whether one more step toward `target` would leave no room to stop before a joint
        limit or a carriage constraint (a stop now is safe: the last step checked it). The
        stop checked is the one the stream runs: every axis braking with its own limits, so
        the spacing's stop is neither one carriage's nor twice that. From outside a limit or a
        constraint, a jog may only move back (never further out)."""
        nxt = profiles.velocity_step(
            self.last, target, self.limits, max(dt, self.config.period_s), independent=True
        )
        origin = self.last.position
        if np.any(nxt.velocity) or np.any(nxt.acceleration):
            q = stop_positions(profiles.to_velocity(nxt, np.zeros(6), self.limits, True))
        else:
            q = nxt.position[None]
        if np.any(q.min(axis=0) < np.minimum(self.kin.lower, origin)) or np.any(
            q.max(axis=0) > np.maximum(self.kin.upper, origin)
        ):
            return True
        m = self.kin.model
        here = origin[1] - origin[0]
        spacing = q[:, 1] - q[:, 0]
        if spacing.min() < min(m.min_carriage_spacing_m, here) or spacing.max() > max(
            m.max_carriage_spacing_m, here
        ):
            return True
        return self.guard is not None and self.guard.blocks(q, origin)

    def sample(self, t: float, inputs: Inputs) -> Sample:
        jog = inputs.jog
        target = np.zeros(6) if jog is None else self._target_velocity(*jog)
        dt = t - self.t_last
        if jog is not None and self._blocked(target, dt):
            target = np.zeros(6)
        if dt > 0:
            self.last = profiles.velocity_step(self.last, target, self.limits, dt, True)
            self.t_last = t
        if jog is None and not np.any(np.abs(self.last.velocity) > 1e-9):
            self._done = True
        return Sample(self.last)
