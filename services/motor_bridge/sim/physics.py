"""One axis of the arm as the drive sees it: a rigid inertia with friction behind a backlash,
driven by the drive's own cascaded position/velocity loop. Pure and deterministic.

Joint units throughout (m or rad; N or N m). Integrated with semi-implicit Euler at a fixed
sub-step; the commands reach the loop after `delay_cycles` cycles (bus + drive processing).
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass
from enum import IntEnum


class Drive(IntEnum):
    """What the power stage does during one cycle."""

    OFF = 0  # unpowered: the axis coasts against friction
    POSITION = 1  # track `target` (position) with velocity feed-forward
    VELOCITY = 2  # track `target` (velocity)
    BRAKE = 3  # ramp the velocity to zero at the quick-stop deceleration


@dataclass(frozen=True)
class AxisParams:
    inertia: float  # kg or kg m^2 (reflected to the joint)
    viscous: float  # N s/m or N m s/rad
    coulomb: float  # N or N m
    max_force: float  # saturation of the motor's effort
    bandwidth_hz: float  # position loop bandwidth
    backlash: float  # total dead band between motor and load
    counts_per_unit: float  # encoder resolution
    max_velocity: float  # the drive's velocity limit
    quick_stop_decel: float  # units/s^2
    home_switch: float = 0.0  # switch edge position on the axis
    switch_direction: int = -1  # the switch is active at positions beyond the edge this way
    zeta: float = 0.9
    substeps: int = 8
    delay_cycles: int = 1
    stiction_ratio: float = 1.25  # breakaway force / Coulomb force
    friction_spread: float = 0.1  # seeded per-axis variation of the Coulomb force
    ripple: float = 0.1  # position-dependent friction ripple (cogging), share of Coulomb
    ripple_period: float = 0.0  # units; 0 = one motor revolution is unknown, no ripple


class AxisReadings:
    """What a drive reads off an axis, whatever its physics (the per-axis model below or the
    MuJoCo twin, sim/twin.py): the encoder, standstill, the power stage's mode. The physics
    provides `load`, `velocity`, `params`, `standstill`, `ramp` and `_last_mode`."""

    load: float
    velocity: float
    params: AxisParams
    standstill: float
    ramp: float
    _last_mode: Drive

    @property
    def encoder_counts(self) -> int:
        return round(self.load * self.params.counts_per_unit)

    @property
    def measured_position(self) -> float:
        """What the encoder reads, in joint units (quantized to one count)."""
        return self.encoder_counts / self.params.counts_per_unit

    @property
    def stopped(self) -> bool:
        return abs(self.velocity) < self.standstill

    @property
    def mode(self) -> Drive:
        """The command the power stage is executing (after the transport delay)."""
        return self._last_mode

    @property
    def braking_done(self) -> bool:
        return self._last_mode == Drive.BRAKE and self.ramp == 0.0 and self.stopped


class AxisPhysics(AxisReadings):
    """State of one axis; `step(mode, target, velocity_offset)` advances one cycle."""

    def __init__(
        self, params: AxisParams, cycle_s: float, seed: int | str = 0, position: float = 0.0
    ):
        p = self.params = params
        self.cycle_s = cycle_s
        self.dt = cycle_s / p.substeps
        omega = 2 * math.pi * p.bandwidth_hz
        # Cascade: P position loop -> PI velocity loop.
        # kv * kp_pos = omega^2 J, kv = 2 zeta omega J.
        self.kv = 2 * p.zeta * omega * p.inertia
        self.kp_pos = omega / (2 * p.zeta)
        self.ki = self.kv * omega / 4
        rng = random.Random(f"{seed}")
        self.coulomb = p.coulomb * (1 + p.friction_spread * (2 * rng.random() - 1))
        self.ripple_phase = rng.uniform(0, 2 * math.pi)
        self.stiction_band = 2.0 / p.counts_per_unit  # 2 counts/s: static friction holds
        self.standstill = max(10.0 / p.counts_per_unit, 1e-3 * p.max_velocity)  # "stopped" window
        self.motor = position  # motor side, in joint units
        self.load = position  # after the backlash
        self.velocity = 0.0
        self.effort = 0.0
        self.integral = 0.0
        self.ramp = 0.0  # velocity setpoint of BRAKE
        self.quick_stop_decel = p.quick_stop_decel  # 0x6085 may change it
        self.demand = position  # the position the loop tracks
        self._last_mode = Drive.OFF
        self._last_target = position
        self._queue: deque = deque([(Drive.OFF, 0.0, 0.0)] * p.delay_cycles)

    @property
    def idle(self) -> bool:
        """Unpowered, standing still, and only OFF commands queued: a step would change nothing."""
        return (
            self._last_mode == Drive.OFF
            and self.velocity == 0.0
            and all(m == Drive.OFF for m, _, _ in self._queue)
        )

    @property
    def home_switch_active(self) -> bool:
        p = self.params
        return (self.load - p.home_switch) * p.switch_direction >= 0

    # ------------------------------------------------------------ stepping
    def step(
        self, mode: Drive, target: float = 0.0, velocity_offset: float = 0.0, cycles: int = 1
    ) -> None:
        """Queue this cycle's command and integrate with the one due now, over `cycles`
        periods (more than one when the SYNC came late: the load moved on meanwhile)."""
        self._queue.append((mode, target, velocity_offset))
        mode, target, v_off = self._queue.popleft()
        p, n = self.params, self.params.substeps * cycles
        period = self.cycle_s * cycles
        if mode != self._last_mode:
            self.integral = 0.0
            self.ramp = self.velocity
            self._last_target = {Drive.POSITION: target, Drive.VELOCITY: self.velocity}.get(
                mode, self.motor
            )
        start = self._last_target
        v_ff = (target - start) / period + v_off if mode == Drive.POSITION else 0.0
        # Acceleration feed-forward where the velocity demand is known to ramp (CSV, braking).
        a_ff = (target - start) / period if mode == Drive.VELOCITY else 0.0
        for i in range(1, n + 1):
            if mode == Drive.OFF:
                force = 0.0
            else:
                if mode == Drive.POSITION:
                    self.demand = start + (target - start) * i / n  # linear interpolation
                    v_cmd = v_ff + self.kp_pos * (self.demand - self.motor)
                elif mode == Drive.VELOCITY:
                    v_cmd = start + (target - start) * i / n
                else:
                    step = self.quick_stop_decel * self.dt
                    if abs(self.ramp) <= step:
                        self.ramp, a_ff = 0.0, 0.0
                    else:
                        a_ff = -math.copysign(self.quick_stop_decel, self.ramp)
                        self.ramp += a_ff * self.dt
                    v_cmd = self.ramp
                force = self._velocity_loop(max(-p.max_velocity, min(p.max_velocity, v_cmd)), a_ff)
            self._integrate(force)
        if mode != Drive.POSITION:
            self.demand = self.motor
        self._last_mode, self._last_target = mode, target

    def _velocity_loop(self, v_cmd: float, a_ff: float) -> float:
        p = self.params
        error = v_cmd - self.velocity
        self.integral += self.ki * error * self.dt
        limit = p.max_force
        if self.integral > limit:  # anti-windup
            self.integral = limit
        elif self.integral < -limit:
            self.integral = -limit
        force = self.kv * error + self.integral + p.inertia * a_ff
        return limit if force > limit else -limit if force < -limit else force

    def _integrate(self, force: float) -> None:
        p, v, dt = self.params, self.velocity, self.dt
        self.effort = force
        coulomb = self.coulomb
        if p.ripple and p.ripple_period:
            coulomb *= 1 + p.ripple * math.sin(
                2 * math.pi * self.motor / p.ripple_period + self.ripple_phase
            )
        drive = force - p.viscous * v
        if abs(v) < self.stiction_band:
            if abs(force) <= coulomb * p.stiction_ratio:  # stuck: static friction holds
                self.velocity = 0.0
                self._backlash()
                return
            friction = math.copysign(coulomb, force)
        else:
            friction = math.copysign(coulomb, v)
        v_new = v + (drive - friction) / p.inertia * dt
        if v != 0.0 and v_new * v < 0.0 and abs(force) <= coulomb * p.stiction_ratio:
            v_new = 0.0  # friction cannot reverse motion
        self.velocity = v_new
        self.motor += v_new * dt
        self._backlash()

    def _backlash(self) -> None:
        """The load follows the motor only once the motor has crossed the dead band."""
        half = self.params.backlash / 2
        gap = self.motor - self.load
        if gap > half:
            self.load = self.motor - half
        elif gap < -half:
            self.load = self.motor + half


# ---------------------------------------------------------------- the choice of physics
#: `axes`: each axis this module's independent inertia (the default); `twin`: every axis one
#: joint of the MuJoCo twin of the whole arm (services/motor_bridge/sim/twin.py, docs/twin.md).
PHYSICS_KINDS = ("axes", "twin")
DEFAULT_PHYSICS = "axes"


def check_physics_kind(kind: str, field: str = "physics") -> str:
    if kind not in PHYSICS_KINDS:
        from common.errors import ConfigError

        raise ConfigError(field, f"expected one of {', '.join(PHYSICS_KINDS)}, got {kind!r}")
    return kind


def make_axis_physics(
    kind: str,
    name: str,
    params: AxisParams,
    cycle_s: float,
    *,
    seed: int | str = 0,
    position: float = 0.0,
    shared=None,
):
    """One axis's physics of `kind`; `twin` needs the drives' `SharedTwin` (`shared_twin`), whose
    pose (not `position`) the axis starts from. MuJoCo is imported only for the twin."""
    if check_physics_kind(kind) == "axes":
        return AxisPhysics(params, cycle_s, seed=seed, position=position)
    from services.motor_bridge.sim.twin import TwinAxis

    if shared is None:
        raise ValueError("the twin physics needs the drives' SharedTwin")
    return TwinAxis(name, params, cycle_s, shared)


def shared_twin(cycle_s: float, joints, arm_model_path: str | None = None):
    """The one twin of all six drives, at `joints` (6,), from the arm model TOML and its
    [dynamics] (the packaged one, `arm_model_path` or $ARM_MODEL_CONFIG)."""
    from common.config import load_arm_model
    from hybrid_arm.model.dynamics import load_dynamics
    from hybrid_arm.model.twin import Twin
    from services.motor_bridge.sim.twin import SharedTwin

    arm = load_arm_model(arm_model_path)
    return SharedTwin(Twin(arm, load_dynamics(arm, arm_model_path), joints=joints), cycle_s)
