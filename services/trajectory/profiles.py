"""Jerk-limited profiles with ruckig: offline S-curves, stops and one online step. Pure.

Only the community features are used: current and target states with limits, never
intermediate waypoints (those are computed by a cloud service).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import (
    ControlInterface,
    InputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
    Trajectory,
)

from common.config import JOINT_NAMES, ArmModel


@dataclass(frozen=True)
class Limits:
    """Per-axis maxima (velocity, acceleration, jerk), in joint order or for one path axis."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    @classmethod
    def of_model(cls, model: ArmModel) -> Limits:
        j = [model.joints[n] for n in JOINT_NAMES]
        return cls(
            np.array([x.max_velocity for x in j]),
            np.array([x.max_acceleration for x in j]),
            np.array([x.max_jerk for x in j]),
        )

    def scaled(self, speed_scale: float) -> Limits:
        """The same motion played back speed_scale times slower: v x s, a x s^2, j x s^3."""
        s = float(speed_scale)
        return Limits(self.velocity * s, self.acceleration * s * s, self.jerk * s**3)


@dataclass(frozen=True)
class State:
    """Position, velocity, acceleration of every axis at one instant."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    @classmethod
    def at_rest(cls, position) -> State:
        p = np.array(position, dtype=float)
        return cls(p, np.zeros_like(p), np.zeros_like(p))


class ProfileError(Exception):
    """ruckig refused the input (a limit that cannot be kept, a bad number)."""


class Profile:
    """An offline ruckig trajectory: sample it at any time in [0, duration] (clamped)."""

    def __init__(self, trajectory: Trajectory, dofs: int, vectorizable: bool = True):
        self._trajectory = trajectory
        self._vectorizable = vectorizable
        self.dofs = dofs
        self.duration = float(trajectory.duration)

    def at(self, t: float) -> State:
        """State at t; past the end ruckig goes on at the final velocity (a jog keeps moving)."""
        p, v, a = self._trajectory.at_time(max(t, 0.0))
        return State(np.array(p), np.array(v), np.array(a))

    def positions(self, times: np.ndarray) -> np.ndarray:
        """(len(times), dofs) positions, for checking a path before it is accepted: the
        profiles' jerk-constant pieces evaluated with numpy (at_time per sample is ~1 us)."""
        return self._evaluate(times, 0)

    def velocities(self, times: np.ndarray) -> np.ndarray:
        """(len(times), dofs) velocities, like positions()."""
        return self._evaluate(times, 1)

    def _evaluate(self, times: np.ndarray, derivative: int) -> np.ndarray:
        """Position (derivative 0) or velocity (1) at `times`, clamped to [0, duration]."""
        t = np.clip(np.asarray(times, dtype=float), 0.0, self.duration)
        out = np.empty((len(t), self.dofs))
        for d, prof in enumerate(self._trajectory.profiles[0]):
            pieces = _pieces(prof) if self._vectorizable else None
            if pieces is None:  # an unusual profile shape: sample it one by one
                at = self._trajectory.at_time
                return np.array([at(x)[derivative] for x in t.tolist()])
            starts, jerk, acc, vel, pos = pieces
            k = np.searchsorted(starts, t, side="right") - 1
            tau = t - starts[k]
            if derivative == 0:
                out[:, d] = pos[k] + tau * (vel[k] + tau * (acc[k] / 2 + tau * jerk[k] / 6))
            else:
                out[:, d] = vel[k] + tau * (acc[k] + tau * jerk[k] / 2)
        return out

    def extrema(self) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) position of every axis over the whole profile: exact for the position
        interface; for the velocity interface (whose extrema ruckig 0.19 gets wrong) sampled,
        end included, which is exact for a stop (its velocity reaches zero at the end)."""
        if not self._vectorizable:
            p = self.positions(np.linspace(0.0, self.duration, 17))
            return p.min(axis=0), p.max(axis=0)
        ext = self._trajectory.position_extrema
        return np.array([e.min for e in ext]), np.array([e.max for e in ext])


def _pieces(prof):
    """(start times, jerk, acceleration, velocity, position) of a profile's pieces, the brake
    pre-phase first and the final state held after the end; None for shapes not handled."""
    if prof.accel.duration > 0:
        return None
    rows = []
    brake = prof.brake
    if brake.duration > 0:
        rows += [
            (brake.t[k], brake.j[k], brake.a[k], brake.v[k], brake.p[k])
            for k in range(2)
            if brake.t[k] > 0
        ]
    rows += [(prof.t[k], prof.j[k], prof.a[k], prof.v[k], prof.p[k]) for k in range(7)]
    rows.append((np.inf, 0.0, prof.af, prof.vf, prof.pf))
    arr = np.array(rows, dtype=float)
    starts = np.concatenate([[0.0], np.cumsum(arr[:-1, 0])])
    return starts, arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4]


def _input(start: State, limits: Limits) -> InputParameter:
    n = len(start.position)
    inp = InputParameter(n)
    inp.current_position = start.position.tolist()
    inp.current_velocity = start.velocity.tolist()
    inp.current_acceleration = start.acceleration.tolist()
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()
    inp.synchronization = Synchronization.Phase  # straight in joint space whenever possible
    return inp


#: ruckig 0.19 fails ("error in step 1") on some inputs that sit exactly on the boundary
#: between two profile shapes; a jerk limit lower by these factors moves them off it.
_JERK_NUDGES = (1.0, 1.0 - 1e-7, 1.0 - 1e-4)


def _calculate(inp: InputParameter, dofs: int) -> Profile:
    trajectory = Trajectory(dofs)
    jerk = list(inp.max_jerk)
    for nudge in _JERK_NUDGES:
        inp.max_jerk = [j * nudge for j in jerk]
        try:
            result = Ruckig(dofs).calculate(inp, trajectory)
        except (RuckigError, ValueError) as exc:
            # ValueError: a result code pybind does not know (-101)
            result, error = None, (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            continue
        break
    if result is None:
        raise ProfileError(f"ruckig: {error}")
    if result not in (Result.Working, Result.Finished):
        raise ProfileError(f"ruckig: {result.name}")
    # Velocity-interface profiles do not carry their positions piecewise: sampled one by one.
    return Profile(
        trajectory, dofs, vectorizable=inp.control_interface == ControlInterface.Position
    )


def to_position(start: State, target: np.ndarray, limits: Limits) -> Profile:
    """Time-optimal, synchronized S-curve from `start` to rest at `target`."""
    inp = _input(start, limits)
    inp.target_position = np.asarray(target, dtype=float).tolist()
    inp.target_velocity = [0.0] * len(target)
    inp.target_acceleration = [0.0] * len(target)
    return _calculate(inp, len(target))


def to_velocity(
    start: State, velocity: np.ndarray, limits: Limits, independent: bool = False
) -> Profile:
    """Jerk-limited change to a constant `velocity` (zero: a stop) with zero acceleration;
    `independent`: every axis time-optimal on its own (no synchronization), so that the same
    change recomputed a cycle later follows the same path (a synchronized axis that is not the
    slowest may take another profile shape each cycle, and the carriages' spacing with it)."""
    inp = _input(start, limits)
    inp.control_interface = ControlInterface.Velocity
    if independent:
        inp.synchronization = Synchronization.No
    inp.target_velocity = np.asarray(velocity, dtype=float).tolist()
    inp.target_acceleration = [0.0] * len(velocity)
    return _calculate(inp, len(velocity))


def velocity_step(
    start: State, velocity: np.ndarray, limits: Limits, dt: float, independent: bool = False
) -> State:
    """One online step of the velocity interface (teleop): toward `velocity`, after dt."""
    return to_velocity(start, velocity, limits, independent).at(dt)
