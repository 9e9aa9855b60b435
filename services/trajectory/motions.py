"""Motions: what the stream samples every cycle. Pure (no I/O, no clock of their own).

A motion is sampled at t seconds since it started, t never decreasing between calls, with the
tick's `Inputs` (services/trajectory/inputs.py): `sample(t, inputs)` returns the setpoint's
State and, for a motion that has to give up, the reason (the goal is then aborted and the arm
stopped). Nothing is asked back of the executor. Offline motions (`JointMotion`,
`CartesianMotion`, `SequenceMotion`) have a duration and were checked whole before they were
accepted, and ignore the inputs; online ones (`HoldPoseMotion`, `JogMotion` in online.py)
react to them every cycle and have no duration.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from common.interp import hermite_uniform
from hybrid_arm.kinematics.core import ArmKinematics
from services.trajectory.profiles import Profile, State

if TYPE_CHECKING:
    from services.trajectory.inputs import Inputs


@dataclass(frozen=True)
class Sample:
    setpoint: State
    abort_reason: str | None = None  # set: the motion gives up (the goal is aborted)


class Motion:
    duration: float | None = None

    def sample(self, t: float, inputs: Inputs) -> Sample:
        return Sample(self.state_at(t))

    def state_at(self, t: float) -> State:
        """The state at t without advancing anything (a preemption's look ahead)."""
        raise NotImplementedError

    def finished(self, t: float) -> bool:
        return self.duration is not None and t >= self.duration

    def progress(self, t: float) -> float:
        if not self.duration:
            return 1.0 if self.duration == 0 else 0.0
        return min(max(t / self.duration, 0.0), 1.0)

    def time_left_s(self) -> float | None:
        """hold_pose's time to its rail margin at the base's speed; None for every other."""
        return None

    @property
    def end_position(self) -> np.ndarray | None:
        return None


class JointMotion(Motion):
    """A synchronized S-curve in joint space (also a stop: the velocity interface to zero)."""

    def __init__(self, profile: Profile):
        self.profile = profile
        self.duration = profile.duration
        self._end = profile.at(profile.duration).position

    def state_at(self, t: float) -> State:
        return self.profile.at(t)

    @property
    def end_position(self) -> np.ndarray:
        return self._end


class SequenceMotion(Motion):
    """Motions one after another, each starting where (and as) the previous one ended."""

    def __init__(self, parts: Sequence[Motion]):
        self.parts = [p for p in parts if p.duration is None or p.duration > 0] or list(parts[-1:])
        self.starts = np.concatenate([[0.0], np.cumsum([p.duration for p in self.parts[:-1]])])
        last = self.parts[-1].duration
        self.duration = None if last is None else float(self.starts[-1] + last)

    def _index(self, t: float) -> int:
        return max(int(np.searchsorted(self.starts, t, side="right")) - 1, 0)

    def sample(self, t: float, inputs: Inputs) -> Sample:
        i = self._index(t)
        return self.parts[i].sample(t - self.starts[i], inputs)

    def state_at(self, t: float) -> State:
        i = self._index(t)
        return self.parts[i].state_at(t - self.starts[i])

    def time_left_s(self) -> float | None:  # an online last part may hold
        return self.parts[-1].time_left_s()

    @property
    def end_position(self):
        return self.parts[-1].end_position


class Window(Motion):
    """What is left of a motion being preempted: `duration` s of it from `offset` s in, so a
    goal planned meanwhile takes over at a time set in advance, where that motion will be."""

    def __init__(self, motion: Motion, offset: float, duration: float):
        self.motion, self.offset, self.duration = motion, offset, duration

    def sample(self, t: float, inputs: Inputs) -> Sample:
        return self.motion.sample(self.offset + t, inputs)

    def state_at(self, t: float) -> State:
        return self.motion.state_at(self.offset + t)


class CartesianPath:
    """The end point on a straight line with the orientation turning about one fixed axis:
    P(u) = P0 + u (P1 - P0), R(u) = R0 Exp(u theta k) for u in [0, 1]."""

    def __init__(self, p0, r0, p1, r1):
        self.p0, self.p1 = np.asarray(p0, float), np.asarray(p1, float)
        self.r0 = np.asarray(r0, float)
        rel = self.r0.T @ np.asarray(r1, float)
        axis = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
        sin_t, cos_t = np.linalg.norm(axis) / 2, (np.trace(rel) - 1) / 2
        self.angle = float(np.arctan2(sin_t, cos_t))
        if sin_t > 1e-9:
            self.axis = axis / (2 * sin_t)
        elif cos_t > 0:
            self.axis = np.array([0.0, 0.0, 1.0])  # no rotation at all
        else:  # a half turn: axis from R + I
            sym = (rel + np.eye(3)) / 2
            col = int(np.argmax(np.diag(sym)))
            self.axis = sym[:, col] / np.linalg.norm(sym[:, col])
        self.length = float(np.linalg.norm(self.p1 - self.p0))
        self.omega_axis = self.r0 @ self.axis  # the world-frame rotation axis

    def poses(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 3) and rotations (N, 3, 3) at path parameters u (N,)."""
        u = np.atleast_1d(np.asarray(u, float))
        pos = self.p0 + np.multiply.outer(u, self.p1 - self.p0)
        a = u * self.angle
        k = self.axis
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        exp = (
            np.eye(3) + np.multiply.outer(np.sin(a), kx) + np.multiply.outer(1 - np.cos(a), kx @ kx)
        )
        return pos, self.r0 @ exp

    def twist(self, u_dot: float) -> np.ndarray:
        """[v of P; omega] in frame A for a path speed du/dt."""
        return np.concatenate([(self.p1 - self.p0) * u_dot, self.omega_axis * (self.angle * u_dot)])


class CartesianMotion(Motion):
    """The end point follows a CartesianPath with u(t) from a 1-D S-curve; IK on the branch
    chosen when the path was checked, velocity from the Jacobian.

    The planner hands over the IK of every cycle it checked (`table`: period, joints, joint
    velocities); a sample between two cycles is their cubic Hermite interpolation, so the
    stream costs microseconds a cycle instead of an IK (~2 ms on a slow machine, more than the
    2 ms period). Without a table each sample runs the IK itself."""

    def __init__(
        self,
        kin: ArmKinematics,
        path: CartesianPath,
        u_profile: Profile,
        branch: int,
        end_joints: np.ndarray,
        table: tuple[float, np.ndarray, np.ndarray] | None = None,
    ):
        self.kin, self.path, self.u_profile, self.branch = kin, path, u_profile, branch
        self.duration: float = u_profile.duration
        self._end = np.asarray(end_joints, float)
        self._last: tuple[float, np.ndarray] | None = None
        self._table = table

    def joints_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if t >= self.duration:
            return self._end, np.zeros(6)
        if self._table is not None:
            return hermite_uniform(*self._table, max(t, 0.0))
        u = self.u_profile.at(t)
        pos, rot = self.path.poses(u.position)
        q = self.kin.ik_branches(pos, rot)[0][0, self.branch]
        jac = self.kin.jacobian(q)[0]
        qd = np.linalg.solve(jac, self.path.twist(float(u.velocity[0])))
        return q, qd

    def state_at(self, t: float) -> State:
        q, qd = self.joints_at(t)
        if t <= 0 or t >= self.duration:
            return State(q, qd, np.zeros(6))
        dt = min(t, 1e-3)
        return State(q, qd, (qd - self.joints_at(t - dt)[1]) / dt)

    def sample(self, t: float, inputs: Inputs) -> Sample:
        q, qd = self.joints_at(t)
        # The acceleration only seeds a preempting profile: a difference of velocities will do.
        if self._last is not None and t > self._last[0]:
            acc = (qd - self._last[1]) / (t - self._last[0])
        else:
            acc = np.zeros(6)
        self._last = (t, qd)
        return Sample(State(q, qd, acc))

    @property
    def end_position(self) -> np.ndarray:
        return self._end
