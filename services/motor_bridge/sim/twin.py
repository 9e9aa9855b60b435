"""The simulated drives' axes on the MuJoCo twin: `TwinAxis` is an `AxisPhysics` whose load is one
joint of the whole arm (gravity, payload, the linkage coupling the carriages, contacts).

Each drive keeps its own cascaded loop (position P -> velocity PI -> force, the same gains and
modes as `AxisPhysics`), closed at the twin's rate (2 kHz) on the twin's measured joint state;
its force becomes the motor torque through the axis's transmission, limited by the peak torque.
The six drives share one `SharedTwin`. Each drive steps it from its own SYNC handler, one after
the other, so the twin runs one cycle behind the newest command: a drive's SYNC for cycle k
advances the twin to cycle k - 1, with every drive's command for k - 1 already in (this lag is
the transport delay `AxisPhysics` models with its queue). Not modelled here: backlash and
friction ripple (MuJoCo's joint friction is Coulomb and viscous only).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from common.config import JOINT_NAMES
from hybrid_arm.model.twin import Contact, Twin
from services.motor_bridge.sim.physics import AxisParams, AxisReadings, Drive


class SharedTwin:
    """One twin stepped by several drives; thread-safe."""

    def __init__(self, twin: Twin, cycle_s: float):
        self.twin, self.cycle_s = twin, cycle_s
        self.substeps = max(1, round(cycle_s / twin.timestep_s))
        self.lock = threading.Lock()
        self.axes: dict[int, TwinAxis] = {}
        self.gear = np.array([twin.dyn.axes[n].motor_rad_per_unit for n in JOINT_NAMES])
        self.state = twin.state()
        #: Called once a cycle, with the lock held, with the contacts of the cycle's last step and
        #: the twin's time, while there are any and once after the last (an empty list): the
        #: contact publisher (sim/contact.py). It must be quick.
        self.on_contacts: Callable[[list[Contact], float], None] | None = None
        self._touching = False

    def effective_inertia(self) -> np.ndarray:
        """Each axis's inertia (kg or kg m^2, rotor included) with the other five held, at the
        present pose: the tree's mass matrix reduced to the six axes through the closed linkage
        (the bars turn (v2 - v1) / (2 lift) for carriage speeds v1, v2). What a drive's
        auto-tuning would identify; the drives' loops are tuned to it."""
        with self.lock:
            return self.twin.effective_inertia()

    def add(self, name: str, axis: TwinAxis) -> int:
        index = JOINT_NAMES.index(name)
        self.axes[index] = axis
        return index

    def advance_to(self, time_s: float) -> None:
        """Step the twin to `time_s` (whole timesteps), each step with every drive's force."""
        twin, dt = self.twin, self.twin.timestep_s
        forces = np.zeros(6)
        axes = list(self.axes.items())
        with self.lock:
            if twin.time_s + dt / 2 >= time_s:
                return
            while twin.time_s + dt / 2 < time_s:
                q, v = twin.joint_state()  # plain floats: the loops are scalar Python
                for index, axis in axes:
                    forces[index] = axis.control(q[index], v[index], dt)
                twin.command(forces / self.gear)
                twin.step()
            self.state = twin.state()
            self._report_contacts()

    def _report_contacts(self) -> None:
        touching = self.twin.data.ncon > 0
        if self.on_contacts is not None and (touching or self._touching):
            self.on_contacts(self.twin.contacts() if touching else [], self.twin.time_s)
        self._touching = touching

    def set_powered(self, index: int, powered: bool) -> None:
        with self.lock:
            self.twin.set_enabled(powered, axes=(JOINT_NAMES[index],))


class TwinAxis(AxisReadings):
    """`AxisPhysics`'s interface for the drive, on one joint of a `SharedTwin`."""

    def __init__(self, name: str, params: AxisParams, cycle_s: float, shared: SharedTwin):
        self.cycle_s, self.shared = cycle_s, shared
        self.index = shared.add(name, self)
        # The same cascade as AxisPhysics, tuned to the inertia the axis really moves here.
        inertia = max(params.inertia, float(shared.effective_inertia()[self.index]))
        p = self.params = replace(params, inertia=inertia)
        omega = 2 * math.pi * p.bandwidth_hz
        self.kv = 2 * p.zeta * omega * p.inertia
        self.kp_pos = omega / (2 * p.zeta)
        self.ki = self.kv * omega / 4
        self.stiction_band = 2.0 / p.counts_per_unit
        self.standstill = max(10.0 / p.counts_per_unit, 1e-3 * p.max_velocity)
        self.quick_stop_decel = p.quick_stop_decel
        self.time_s = shared.twin.time_s
        self.demand = self.load
        self.integral = self.ramp = self.effort = 0.0
        self._mode, self._last_mode = Drive.OFF, Drive.OFF
        self._start = self._target = self._last_target = self.load
        self._v_ff = self._a_ff = 0.0
        self._i, self._n = 0, 1

    # ------------------------------------------------------------ measurements (from the twin)
    @property
    def load(self) -> float:
        return float(self.shared.state.positions[self.index])

    motor = load

    @property
    def velocity(self) -> float:
        return float(self.shared.state.velocities[self.index])

    @property
    def idle(self) -> bool:
        """Unpowered and still: gravity may still move an axis without a brake, so it is idle
        only while the twin shows it standing."""
        return self._last_mode == Drive.OFF and abs(self.velocity) < self.stiction_band

    @property
    def home_switch_active(self) -> bool:
        p = self.params
        return (self.load - p.home_switch) * p.switch_direction >= 0

    # ------------------------------------------------------------ stepping
    def step(
        self, mode: Drive, target: float = 0.0, velocity_offset: float = 0.0, cycles: int = 1
    ) -> None:
        """This cycle's command (applied from the twin's next cycle on), then the twin advanced to
        one cycle before this drive's time."""
        period = self.cycle_s * cycles
        with self.shared.lock:
            if mode != self._mode:
                self.integral = 0.0
                self.ramp = self.velocity
                starts = {Drive.POSITION: target, Drive.VELOCITY: self.velocity}
                self._last_target = starts.get(mode, self.load)
            start = self._last_target
            position = mode == Drive.POSITION
            self._v_ff = (target - start) / period + velocity_offset if position else 0.0
            self._a_ff = (target - start) / period if mode == Drive.VELOCITY else 0.0
            self._mode, self._start, self._target = mode, start, target
            self._i, self._n = 0, self.shared.substeps * cycles
            self._last_target = target
        if (mode == Drive.OFF) != (self._last_mode == Drive.OFF):
            self.shared.set_powered(self.index, mode != Drive.OFF)
        self._last_mode = mode
        self.time_s += period
        self.shared.advance_to(self.time_s - self.cycle_s)
        if mode != Drive.POSITION:
            self.demand = self.load

    def control(self, q: float, v: float, dt: float) -> float:
        """The drive's force for one twin step at measured (q, v); called by SharedTwin."""
        p, mode = self.params, self._mode
        if mode == Drive.OFF:
            self.effort = 0.0
            return 0.0
        self._i += 1
        stale = self._i > self._n  # no newer command yet: hold the target, no feed-forward
        share = 1.0 if stale else self._i / self._n
        a_ff = 0.0 if stale else self._a_ff
        if mode == Drive.POSITION:
            self.demand = self._start + (self._target - self._start) * share
            v_cmd = (0.0 if stale else self._v_ff) + self.kp_pos * (self.demand - q)
        elif mode == Drive.VELOCITY:
            v_cmd = self._start + (self._target - self._start) * share
        else:
            step = self.quick_stop_decel * dt
            if abs(self.ramp) <= step:
                self.ramp, a_ff = 0.0, 0.0
            else:
                a_ff = -math.copysign(self.quick_stop_decel, self.ramp)
                self.ramp += a_ff * dt
            v_cmd = self.ramp
        v_cmd = max(-p.max_velocity, min(p.max_velocity, v_cmd))
        error = v_cmd - v
        self.integral = max(-p.max_force, min(p.max_force, self.integral + self.ki * error * dt))
        force = self.kv * error + self.integral + p.inertia * a_ff
        self.effort = max(-p.max_force, min(p.max_force, force))
        return self.effort


#: The twin's obstacles in a bridge run with `--sim --physics twin`: a world file (the format of
#: config/world.toml), named by this environment variable; unset, the twin has none.
WORLD_ENV_VAR = "ARM_SIM_WORLD"


def attach_twin(
    drives, arm_model_path: str | None = None, dynamics=None, world_path: str | None = None
) -> SharedTwin:
    """Put the simulated drives of `drives` (a `SimDrives`, before `start()`) on one twin: each
    drive's `AxisPhysics` is replaced by a `TwinAxis` with the same parameters, the twin placed
    where the drives stand (home for axes `drives` does not hold; those stay unpowered on the
    twin). `dynamics` replaces the model's `[dynamics]` (e.g. another payload); `world_path`
    (default $ARM_SIM_WORLD) adds a world file's obstacles at the base's home. No change to the
    drives themselves: they read their physics through `drive.physics` every cycle."""
    import os

    from common.config import load_arm_model
    from hybrid_arm.model.dynamics import load_dynamics
    from hybrid_arm.model.mjcf import HOME_JOINTS

    arm = load_arm_model(arm_model_path)
    dyn = dynamics or load_dynamics(arm, arm_model_path)
    world_path = world_path or os.environ.get(WORLD_ENV_VAR) or None
    obstacles: tuple = ()
    if world_path:
        from hybrid_arm.model.world import world_obstacles

        obstacles = world_obstacles(world_path)
    joints = [
        drives.drives[n].physics.load if n in drives.drives else HOME_JOINTS[k]
        for k, n in enumerate(JOINT_NAMES)
    ]
    first = next(iter(drives.drives.values()))
    shared = SharedTwin(Twin(arm, dyn, obstacles, joints=joints), first.cycle_s)
    for name, drive in drives.drives.items():
        drive.physics = TwinAxis(name, drive.physics.params, drive.cycle_s, shared)
    return shared
