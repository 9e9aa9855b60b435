"""The physics twin: the whole arm in MuJoCo, stepped at a fixed rate in lockstep with a caller.

The caller (a simulated drive, a test, a benchmark) gives each axis's motor torque (N m at the
motor shaft, clipped to the motor's peak torque); the twin applies it through the axis's
transmission, steps MuJoCo's fixed timestep until the caller's clock, and returns the joints'
positions, velocities and efforts. A disabled axis with a holding brake is held by the brake (a
friction torque up to the brake's holding torque); without one it moves freely. Contacts
(between the arm and anything, itself included) are reported with bodies, point, force, depth.
No I/O: publishing contacts is the caller's business.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from common.config import JOINT_NAMES, ArmModel
from hybrid_arm.model.dynamics import Dynamics
from hybrid_arm.model.mjcf import HOME_JOINTS, Obstacle, build_mjcf, compile_model, linkage_angle

#: A slipping brake grips again below this joint speed (m/s or rad/s).
BRAKE_GRIP_SPEED = 1e-3
#: Brakes are checked for slip every this many steps (2 ms at 2 kHz): the check is Python's.
BRAKE_CHECK_STEPS = 4


@dataclass(frozen=True)
class Contact:
    """One contact: `bodies` are the arm's body names, or the world's geom (floor, rail,
    end_stop_home/far, obstacle_<name>) for the fixed side."""

    bodies: tuple[str, str]
    position_m: tuple[float, float, float]
    force_n: float  # normal force
    depth_m: float  # penetration, >= 0

    def as_message(self, stamp_ns: int) -> dict:
        """The contract's `arm/sim/contact` payload (SI: N, m)."""
        return {
            "stamp_ns": int(stamp_ns),
            "bodies": list(self.bodies),
            "position": list(self.position_m),
            "force": self.force_n,
            "depth": self.depth_m,
        }


@dataclass(frozen=True)
class TwinState:
    time_s: float
    positions: np.ndarray  # (6,) m or rad, joint order
    velocities: np.ndarray  # (6,) m/s or rad/s
    efforts: np.ndarray  # (6,) N or N m the motors put on the joints
    motor_torques_nm: np.ndarray  # (6,) N m at the motor shafts, after the peak limit


class Twin:
    """One arm in MuJoCo. Not thread-safe: one owner steps it."""

    def __init__(
        self, arm: ArmModel, dyn: Dynamics, obstacles: tuple[Obstacle, ...] = (), joints=HOME_JOINTS
    ):
        self.arm, self.dyn = arm, dyn
        self.model = compile_model(build_mjcf(arm, dyn, obstacles))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.timestep_s = m.opt.timestep
        self._qadr = np.array([m.joint(n).qposadr[0] for n in JOINT_NAMES])
        self._vadr = np.array([m.joint(n).dofadr[0] for n in JOINT_NAMES])
        self._passive = np.array([m.joint(n).qposadr[0] for n in ("bar1", "platform", "bar2")])
        self._act = np.array([m.actuator(n).id for n in JOINT_NAMES])
        axes = [dyn.axes[n] for n in JOINT_NAMES]
        self.peak_torque_nm = np.array([a.peak_torque_nm for a in axes])
        self._has_brake = np.array([a.brake for a in axes])
        self._free_friction = np.array([a.coulomb for a in axes])
        self._brake_friction = np.array([a.brake_torque_nm * a.motor_rad_per_unit for a in axes])
        self._brake_eq = {
            i: m.equality(f"brake_{n}").id for i, n in enumerate(JOINT_NAMES) if axes[i].brake
        }
        self._torques = np.zeros(6)
        self.enabled = np.zeros(6, dtype=bool)
        self._world_body = 0
        self.place(joints)
        self._apply_brakes()

    # ------------------------------------------------------------ setting up
    def place(self, joints, velocities=None) -> None:
        """Put the arm at `joints` (6,), the linkage closed there, at rest unless `velocities`;
        gripping brakes grip it there."""
        q = np.asarray(joints, dtype=float)
        d = self.data
        d.qpos[self._qadr] = q
        beta = linkage_angle(self.arm, q[0], q[1])
        d.qpos[self._passive] = (beta, -beta, -beta)
        d.qvel[:] = 0.0
        if velocities is not None:
            self._set_velocities(q, np.asarray(velocities, dtype=float))
        for i, eq in self._brake_eq.items():
            if d.eq_active[eq]:
                self._grip(i, eq)
        mujoco.mj_forward(self.model, d)

    def _set_velocities(self, q, v) -> None:
        """Joint velocities, and the passive bar angles' rates that keep the chain closed."""
        d = self.data
        d.qvel[self._vadr] = v
        half = (q[1] - q[0] - self.arm.e2_m) / 2
        lift = np.sqrt(self.arm.d1_m**2 - half**2)
        beta_rate = (v[1] - v[0]) / 2 / lift  # d/dt atan2(half, lift) = half' / lift
        dofs = [self.model.joint(n).dofadr[0] for n in ("bar1", "platform", "bar2")]
        d.qvel[dofs] = (beta_rate, -beta_rate, -beta_rate)

    def set_enabled(self, enabled, axes=JOINT_NAMES) -> None:
        """Power the drives of `axes` (all by default) or not: a disabled axis gets no torque, and
        its holding brake (if it has one) engages."""
        for name in axes:
            self.enabled[JOINT_NAMES.index(name)] = bool(enabled)
        self._apply_brakes()

    def _apply_brakes(self) -> None:
        """An engaged brake grips the joint where it stands (a joint equality) and slips, as a
        friction torque at its holding torque, only when the load exceeds that (`_brake_slip`)."""
        engaged = self.brakes_engaged
        for i, eq in self._brake_eq.items():
            if not engaged[i]:
                self.data.eq_active[eq] = 0
            elif not self.data.eq_active[eq]:
                self._grip(i, eq)
        friction = np.where(engaged, self._brake_friction, self._free_friction)
        self.model.dof_frictionloss[self._vadr] = friction

    def _grip(self, i: int, eq: int) -> None:
        adr = self._qadr[i]  # MuJoCo's joint equality is relative to the reference pose qpos0
        self.model.eq_data[eq, 0] = self.data.qpos[adr] - self.model.qpos0[adr]
        self.data.eq_active[eq] = 1

    def _brake_slip(self) -> None:
        """A gripping brake whose load exceeds its holding torque lets go (and drags at that
        torque); a slipping one grips again once the joint has stopped."""
        d = self.data
        rows = d.efc_type[: d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
        for i, eq in self._brake_eq.items():
            if self.enabled[i]:
                continue
            if d.eq_active[eq]:
                force = d.efc_force[: d.nefc][rows & (d.efc_id[: d.nefc] == eq)]
                if force.size and abs(force[0]) > self._brake_friction[i]:
                    d.eq_active[eq] = 0
            elif abs(d.qvel[self._vadr[i]]) < BRAKE_GRIP_SPEED:
                self._grip(i, eq)

    @property
    def brakes_engaged(self) -> np.ndarray:
        return self._has_brake & ~self.enabled

    # ------------------------------------------------------------ stepping
    def command(self, motor_torques_nm) -> None:
        """The motors' torques (6,) N m until the next command; clipped to the peak torque,
        zero on disabled axes."""
        peak = self.peak_torque_nm
        t = np.clip(np.asarray(motor_torques_nm, dtype=float), -peak, peak)
        self._torques = np.where(self.enabled, t, 0.0)
        self.data.ctrl[self._act] = self._torques

    def step(self, n: int = 1) -> None:
        braking = bool(self._brake_eq) and not self.enabled[list(self._brake_eq)].all()
        for k in range(1, n + 1):
            mujoco.mj_step(self.model, self.data)
            if braking and (k % BRAKE_CHECK_STEPS == 0 or k == n):
                self._brake_slip()

    def advance(self, until_s: float) -> int:
        """Step whole timesteps until the twin's time reaches the caller's `until_s`
        (lockstep: a 2 ms cycle at 2 kHz is 4 steps). Returns the steps taken."""
        n = int(round((until_s - self.data.time) / self.timestep_s))
        if n > 0:
            self.step(n)
        return max(n, 0)

    # ------------------------------------------------------------ reading
    @property
    def time_s(self) -> float:
        return float(self.data.time)

    def state(self) -> TwinState:
        d = self.data
        return TwinState(
            time_s=float(d.time),
            positions=d.qpos[self._qadr].copy(),
            velocities=d.qvel[self._vadr].copy(),
            efforts=d.qfrc_actuator[self._vadr].copy(),
            motor_torques_nm=self._torques.copy(),
        )

    # ------------------------------------------------------------ the six axes' view
    def axis_map(self) -> np.ndarray:
        """(nv, 6): the tree's joint rates for the six axes' rates at the present pose, the
        linkage closed (each bar turns (v2 - v1) / (2 lift) for carriage speeds v1, v2; the
        platform and bar2 as much the other way)."""
        m, arm = self.model, self.arm
        q = self.data.qpos[self._qadr]
        half = (q[1] - q[0] - arm.e2_m) / 2
        rate = 1 / (2 * np.sqrt(arm.d1_m**2 - half**2))
        out = np.zeros((m.nv, 6))
        out[self._vadr, np.arange(6)] = 1.0
        for name, sign in (("bar1", 1.0), ("platform", -1.0), ("bar2", -1.0)):
            dof = m.joint(name).dofadr[0]
            out[dof, 0], out[dof, 1] = -sign * rate, sign * rate
        return out

    def effective_inertia(self) -> np.ndarray:
        """(6,) each axis's inertia (kg or kg m^2, rotor included) with the other five held:
        the mass matrix reduced to the six axes through the closed linkage."""
        full = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, self.data, full)
        g = self.axis_map()
        return np.diag(g.T @ full @ g).copy()

    def static_motor_torques(self, joints=None) -> np.ndarray:
        """(6,) N m: the motor torques that hold the arm at rest at `joints` (default: where it
        stands) against gravity, by virtual work through the closed linkage. The twin is left
        placed there, at rest."""
        if joints is None:
            joints = self.data.qpos[self._qadr].copy()
        self.place(joints)
        effort = self.axis_map().T @ self.data.qfrc_bias
        return effort / self.model.actuator_gear[self._act, 0]

    def joint_state(self) -> tuple[list[float], list[float]]:
        """(positions, velocities) of the six joints as lists: the cheap read for a loop that
        runs every step."""
        d = self.data
        return d.qpos[self._qadr].tolist(), d.qvel[self._vadr].tolist()

    def site_position(self, name: str = "tool") -> np.ndarray:
        return self.data.site_xpos[self.model.site(name).id].copy()

    def body_position(self, name: str) -> np.ndarray:
        return self.data.xpos[self.model.body(name).id].copy()

    def _name(self, geom: int) -> str:
        m = self.model
        body = m.geom_bodyid[geom]
        return m.geom(geom).name if body == self._world_body else m.body(body).name

    def contacts(self) -> list[Contact]:
        """The contacts of the last step: bodies, point, normal force, penetration."""
        m, d = self.model, self.data
        wrench = np.zeros(6)
        out = []
        for i in range(d.ncon):
            c = d.contact[i]
            mujoco.mj_contactForce(m, d, i, wrench)
            out.append(
                Contact(
                    bodies=(self._name(c.geom1), self._name(c.geom2)),
                    position_m=tuple(float(v) for v in c.pos),
                    force_n=float(wrench[0]),
                    depth_m=max(0.0, -float(c.dist)),
                )
            )
        return out
