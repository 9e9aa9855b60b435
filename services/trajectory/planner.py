"""Goals -> motions, each checked along its whole path before it is accepted. Pure.

Every planner either returns a Motion or raises `Refused(reason, message)`: reason is a
code (`unreachable`, `joint_limits`, `carriage_constraints`, `singularity`, `no_odometry`,
`rail_limit`, `collision`), message says what and where, in the units a person reads (mm,
deg). A goal whose check would sample more cycles than `planning.sample_cap` raises
TooLargeError (`too_large`, naming speed_scale) before the sampling starts.

Once a world was received (`world`, from arm/world/state; issue 16), every joint, linear,
reorient and duck path is also checked at every cycle against its obstacles and the arm
itself (`hybrid_arm.collision`, margins and sampling bound in docs/world.md): `collision`
with the body, the obstacle, the time and the clearance. With no world received, nothing is
checked against one, as before. A path from a start inside a margin (the world put the arm
there) is taken only when it moves out of it (world_check.py).
"""

from __future__ import annotations

import math

import numpy as np

from common.config import JOINT_NAMES
from common.errors import TooLargeError
from hybrid_arm.collision.checker import ArmChecker
from hybrid_arm.collision.world import World
from hybrid_arm.kinematics.core import EDGE_TOL, ArmKinematics
from hybrid_arm.kinematics.rotations import quat_to_matrix
from services.trajectory import profiles
from services.trajectory.config import TrajectoryConfig
from services.trajectory.motions import (
    CartesianMotion,
    CartesianPath,
    JointMotion,
    Motion,
    SequenceMotion,
)
from services.trajectory.profiles import Limits, State
from services.trajectory.world_check import path_problem

#: A Cartesian path is retimed until its finite-difference joint derivatives are this far
#: inside the limits, so the check's sampling cannot hide a small excess.
RETIME_MARGIN = 1.02
MAX_RETIMES = 4
JOINT_GOAL = "joint goal"  # how a joint goal's refusals name it


class Refused(Exception):
    def __init__(self, reason: str, message: str):
        super().__init__(f"{reason}: {message}")
        self.reason, self.message = reason, message


def _fmt(i: int, value: float) -> str:
    return f"{value * 1000:.1f} mm" if i < 2 else f"{math.degrees(value):.1f} deg"


class Planner:
    def __init__(
        self, kin: ArmKinematics, config: TrajectoryConfig, checker: ArmChecker | None = None
    ):
        self.kin, self.config = kin, config
        self._checker = checker  # built when a world first needs it (default geometry)
        self.world: World | None = None  # None: no world received, paths not checked against one
        self.base_x_m = 0.0  # the base's newest odometry x: where world-frame obstacles are
        self.model = kin.model
        self.limits = Limits.of_model(kin.model)
        self.dt = config.period_s
        c = config
        self.path_limits = Limits(
            np.array([c.max_speed_m_s, c.max_angular_speed_rad_s]),
            np.array([c.max_acceleration_m_s2, c.max_angular_acceleration_rad_s2]),
            np.array([c.max_jerk_m_s3, c.max_angular_jerk_rad_s3]),
        )

    # ------------------------------------------------------------------ checks
    def check_joints(
        self, q: np.ndarray, start: np.ndarray, what: str, carriages: bool = True
    ) -> None:
        """Joint limits and carriage constraints at every row of q (N, 6). A start already
        past a limit or inside a carriage constraint (a quick stop can coast there) may stay
        there or move back, never further: the bounds widen to the start's own values."""
        start = np.asarray(start, float)
        lower = np.minimum(self.kin.lower, start) - EDGE_TOL
        upper = np.maximum(self.kin.upper, start) + EDGE_TOL
        bad = (q < lower) | (q > upper)
        if bad.any():
            k, j = np.argwhere(bad)[0]
            raise Refused(
                "joint_limits",
                f"{what}: {JOINT_NAMES[j]} would reach {_fmt(j, q[k, j])}, "
                f"outside [{_fmt(j, self.kin.lower[j])}, {_fmt(j, self.kin.upper[j])}]",
            )
        if not carriages:
            return
        spacing = q[:, 1] - q[:, 0]
        here = start[1] - start[0]
        lo = min(self.model.min_carriage_spacing_m, here) - EDGE_TOL
        hi = max(self.model.max_carriage_spacing_m, here) + EDGE_TOL
        bad = (spacing < lo) | (spacing > hi)
        if bad.any():
            k = int(np.argmax(bad))
            raise Refused(
                "carriage_constraints",
                f"{what}: the carriages would be {spacing[k] * 1000:.1f} mm apart, "
                f"outside [{self.model.min_carriage_spacing_m * 1000:.1f}, "
                f"{self.model.max_carriage_spacing_m * 1000:.1f}] mm, {here * 1000:.1f} mm now",
            )

    def check_samples(self, duration_s: float, what: str) -> None:
        """Refuse, before any sampling, a check of more cycles than the configured cap: the
        work (and memory) of a check grows with the motion's duration."""
        samples = duration_s / self.dt
        cap = self.config.planning_sample_cap
        if not samples <= cap:
            raise TooLargeError(
                "speed_scale",
                f"{what} would last {duration_s:.4g} s, {samples:.4g} cycles to check; "
                f"at most {cap} ({cap * self.dt:g} s): a larger speed_scale or a shorter move",
            )

    def check_world(self, q: np.ndarray, what: str) -> None:
        """The path sampled at every cycle (rows of q) against the world and the arm itself,
        once a world was received. The world is read once: a plan uses the world it began with.
        A path from a start inside a margin is taken only when it moves out (world_check.py)."""
        world = self.world
        if world is None:
            return
        problem = path_problem(self.checker, world, q, self.dt, self.base_x_m)
        if problem is not None:
            raise Refused("collision", f"{what}: {problem.message()}")

    @property
    def checker(self) -> ArmChecker:
        if self._checker is None:
            self._checker = ArmChecker(self.model)
        return self._checker

    def checked_joint_motion(
        self, start: State, target: np.ndarray, limits: Limits, what: str
    ) -> JointMotion:
        profile = self.joint_profile(start, target, limits, what)
        self.check_carriages_along(profile, start.position, what)
        return JointMotion(profile)

    def joint_profile(
        self, start: State, target: np.ndarray, limits: Limits, what: str
    ) -> profiles.Profile:
        """The S-curve with its cheap checks: ruckig's exact extrema within the joint limits,
        the sample cap. A stream may start on it before `check_carriages_along` (the late,
        sampled check) only from rest, where its first setpoint is the start."""
        try:
            profile = profiles.to_position(start, target, limits)
        except profiles.ProfileError as exc:
            raise Refused("unreachable", f"{what}: {exc}") from None
        low, high = profile.extrema()
        # rows mix times: no carriage spacing check on them
        self.check_joints(np.stack([low, high]), start.position, what, carriages=False)
        self.check_samples(profile.duration, what)
        return profile

    def check_carriages_along(
        self, profile: profiles.Profile, start: np.ndarray, what: str
    ) -> None:
        """The carriage constraints (and the joint limits) at every cycle of the profile, and
        the world (`check_world`)."""
        times = np.arange(0.0, profile.duration + self.dt, self.dt)
        q = profile.positions(times)
        self.check_joints(q, start, what)
        self.check_world(q, what)

    # ------------------------------------------------------------------ goal types
    def joint(self, start: State, target, speed_scale: float) -> Motion:
        return self.checked_joint_motion(
            start, self.joint_target(target), self.limits.scaled(speed_scale), JOINT_GOAL
        )

    def joint_target(self, target) -> np.ndarray:
        target = np.asarray(target, float)
        self.check_joints(target[None], target, "target")
        return target

    def stop(self, start: State) -> JointMotion:
        """Jerk-limited stop with the full limits; always possible, never refused."""
        if not np.any(start.velocity) and not np.any(start.acceleration):
            return JointMotion(profiles.to_position(start, start.position, self.limits))
        return JointMotion(profiles.to_velocity(start, np.zeros(6), self.limits))

    def linear(
        self, start_q: np.ndarray, position, quaternion, speed_scale: float
    ) -> CartesianMotion:
        p0, r0 = self.kin.fk(start_q)
        r1 = r0[0] if quaternion is None else quat_to_matrix(np.asarray(quaternion, float))
        path = CartesianPath(p0[0], r0[0], position, r1)
        return self._cartesian(start_q, path, speed_scale, "linear path")

    def reorient(self, start_q: np.ndarray, quaternion, speed_scale: float) -> CartesianMotion:
        p0, r0 = self.kin.fk(start_q)
        path = CartesianPath(p0[0], r0[0], p0[0], quat_to_matrix(np.asarray(quaternion, float)))
        return self._cartesian(start_q, path, speed_scale, "reorientation")

    def _cartesian(
        self, start_q: np.ndarray, path: CartesianPath, speed_scale: float, what: str
    ) -> CartesianMotion:
        if path.length < 1e-9 and path.angle < 1e-9:
            return CartesianMotion(
                self.kin,
                path,
                profiles.to_position(State.at_rest([0.0]), np.zeros(1), Limits(*(np.ones(1),) * 3)),
                0,
                start_q,
            )
        self._check_target(path, start_q, what)
        # One path axis u in [0, 1]: the tighter of the linear and the angular limits.
        extent = np.array([path.length, path.angle])
        use = extent > 1e-12
        lim = self.path_limits.scaled(speed_scale)
        u_limits = Limits(
            *(
                np.array([np.min(x[use] / extent[use])])
                for x in (lim.velocity, lim.acceleration, lim.jerk)
            )
        )
        joint_limits = self.limits.scaled(speed_scale)
        for _ in range(MAX_RETIMES):
            try:
                u_profile = profiles.to_position(State.at_rest([0.0]), np.ones(1), u_limits)
            except profiles.ProfileError as exc:
                raise Refused("unreachable", f"{what}: {exc}") from None
            self.check_samples(u_profile.duration, what)
            q, branch = self._follow(path, u_profile, start_q, what)
            ratio = self._derivative_ratio(q, joint_limits)
            if ratio <= 1.0:
                self.check_world(q, what)
                return CartesianMotion(
                    self.kin,
                    path,
                    u_profile,
                    branch,
                    q[-1],
                    table=(self.dt, q, self._joint_velocities(path, u_profile, q)),
                )
            r = ratio * RETIME_MARGIN  # slow down in time: v / r, a / r^2, j / r^3
            u_limits = Limits(
                u_limits.velocity / r, u_limits.acceleration / r**2, u_limits.jerk / r**3
            )
        raise Refused(
            "singularity",
            f"{what}: the joints cannot follow it within their limits "
            f"(a singularity close to the path)",
        )

    def _check_target(self, path: CartesianPath, start_q, what: str) -> None:
        pos, rot = path.poses(np.array([1.0]))
        joints, valid = self.kin.ik_branches(pos, rot)
        if not valid[0].any():
            result = self.kin.ik_pose(pos, rot)
            reason = str(result.reasons[0]) or "unreachable"
            raise Refused(
                reason, f"{what}: the target pose has no solution ({reason.replace('_', ' ')})"
            )

    def _follow(self, path: CartesianPath, u_profile, start_q, what: str) -> tuple[np.ndarray, int]:
        """IK at every cycle of the path on the branch the arm is on; refuse on a limit,
        a carriage constraint, a singularity or a jump."""
        c = self.config
        times = np.arange(0.0, u_profile.duration + 3 * self.dt, self.dt)
        u = u_profile.positions(times)[:, 0]
        pos, rot = path.poses(u)
        joints, valid = self.kin.ik_branches(pos, rot)
        branch = int(np.argmin(np.linalg.norm(joints[0] - start_q, axis=1)))
        q = joints[:, branch]
        if np.isnan(q[0]).any() or np.linalg.norm(q[0] - start_q) > 1e-6:
            raise Refused(
                "singularity",
                f"{what}: the arm's current pose is on no regular IK branch "
                f"(joint3 at {_fmt(4, start_q[4])}: the approach axis is vertical)",
            )
        s3, c1 = np.abs(np.sin(q[:, 4])), np.abs(np.cos(q[:, 2]))
        if (s3 < c.min_sin_joint3).any() or (c1 < c.min_cos_joint1).any():
            k = int(np.argmax((s3 < c.min_sin_joint3) | (c1 < c.min_cos_joint1)))
            which = (
                "wrist (approach axis vertical)"
                if s3[k] < c.min_sin_joint3
                else "elbow (arm stretched across y)"
            )
            raise Refused(
                "singularity",
                f"{what}: passes a {which} singularity at {np.round(pos[k] * 1000, 1).tolist()} mm",
            )
        if not valid[:, branch].all():
            self.check_joints(q, start_q, what)  # names the limit or the constraint
            raise Refused(
                "unreachable",
                f"{what}: leaves the workspace at "
                f"{np.round(pos[int(np.argmin(valid[:, branch]))] * 1000, 1).tolist()} mm",
            )
        self.check_joints(q, start_q, what)
        step = np.abs(np.diff(q, axis=0)).max(axis=0)
        jump = step > 4 * self.limits.velocity * self.dt
        if jump.any():
            j = int(np.argmax(jump))
            raise Refused(
                "joint_limits",
                f"{what}: {JOINT_NAMES[j]} would have to jump "
                f"{_fmt(j, step[j])} in one cycle (its range ends there)",
            )
        return q, branch

    def _joint_velocities(self, path: CartesianPath, u_profile, q: np.ndarray) -> np.ndarray:
        """J(q)^-1 twist at every cycle of `q` (the times _follow sampled)."""
        times = np.arange(len(q)) * self.dt
        u_dot = u_profile.velocities(times)[:, 0]
        twists = path.twist(1.0)[None, :] * u_dot[:, None]
        qd = np.linalg.solve(self.kin.jacobian(q), twists[:, :, None])[:, :, 0]
        qd[times >= u_profile.duration] = 0.0
        return qd

    def _derivative_ratio(self, q: np.ndarray, limits: Limits) -> float:
        """max over joints of (v / vmax, sqrt(a / amax), cbrt(j / jmax)) by finite differences."""
        dt = self.dt
        ratio = 0.0
        for order, lim in ((1, limits.velocity), (2, limits.acceleration), (3, limits.jerk)):
            if len(q) <= order:
                break
            d = np.abs(np.diff(q, n=order, axis=0)).max(axis=0) / dt**order
            ratio = max(ratio, float(np.max(d / lim)) ** (1.0 / order))
        return ratio

    # ------------------------------------------------------------------ duck
    def highest_point(self, q: np.ndarray) -> float:
        """z of the mechanism's highest point: point C (the joint-1 base, top of the platform;
        joints 1-3 lie in its horizontal plane) or the end point when the tool points up."""
        c = self.kin.platform(q[..., 0:1], q[..., 1:2])
        return float(max(c[0, 2], c[0, 2] - self.model.d4_m * math.cos(q[4])))

    def duck(
        self, start_q: np.ndarray, under_height: float, travel: float, speed_scale: float
    ) -> Motion:
        m, c = self.model, self.config
        q0 = np.asarray(start_q, float)
        top = self.highest_point(q0)
        cz = float(self.kin.platform(q0[0:1], q0[1:2])[0, 2])
        target_top = under_height - c.duck_clearance_m
        lift = (target_top - (top - cz)) - m.h_m - m.e1_m  # C_z - h - e1 needed
        spacing0 = q0[1] - q0[0]
        if top <= target_top:
            spacing = spacing0
        elif lift <= 0 or lift < math.sqrt(
            max(m.d1_m**2 - ((m.max_carriage_spacing_m - m.e2_m) / 2) ** 2, 0)
        ):
            lowest = (
                top
                - cz
                + m.h_m
                + m.e1_m
                + math.sqrt(m.d1_m**2 - ((m.max_carriage_spacing_m - m.e2_m) / 2) ** 2)
            )
            raise Refused(
                "unreachable",
                f"duck: the highest point can come down to {lowest * 1000:.1f} mm, "
                f"not under {under_height * 1000:.1f} mm (with {c.duck_clearance_m * 1000:.0f} mm "
                "clearance)",
            )
        else:
            spacing = m.e2_m + 2 * math.sqrt(m.d1_m**2 - lift**2)
        mid = (q0[0] + q0[1]) / 2
        low = q0.copy()
        low[0], low[1] = mid - spacing / 2, mid + spacing / 2
        moved = low.copy()
        moved[:2] += travel
        back = q0.copy()
        back[:2] += travel
        limits = self.limits.scaled(speed_scale)
        parts, state = [], State.at_rest(q0)
        for target, what in (
            (low, "duck: the split"),
            (moved, "duck: the travel"),
            (back, "duck: rising back"),
        ):
            self.check_joints(target[None], q0, what)
            part = self.checked_joint_motion(state, target, limits, what)
            parts.append(part)
            state = State.at_rest(target)
        return SequenceMotion(parts)
