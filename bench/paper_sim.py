"""The stack's control path in simulated time, in this process: the trajectory's pure Executor
makes the setpoints, the bridge's pure controller (BridgeController: the drive lifecycle, the
setpoint follower, the carriages' segmented PID) turns them into the drives' targets, the
bridge's CAN hardware interface sends them as real CANopen frames on the `sim-inline` bus `--sim`
uses, and the six simulated CiA 402 drives answer each SYNC, their loops stepping either physics
(`axes`, or the MuJoCo twin with gravity, the payload and the linkage).

No wall clock in the loop: every cycle is one period of simulated time, the drives step one
period per SYNC (own_clock off), the executor and the controller take the simulated time. So a
run is the same on a loaded 2-core machine as on a quiet one, and takes what the CPU needs, not
real time. What is not the stack's: no Zenoh between the pieces (their payloads are the same
messages), and the drives' heartbeats and SYNC watchdog still run on the wall clock (they only
matter if a cycle stalls for ~1 s).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import time

import numpy as np

from common.config import load_arm_model
from common.messages import JointState
from hybrid_arm.kinematics.core import ArmKinematics
from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.core.controller import BridgeController
from services.motor_bridge.core.types import CycleOutput
from services.motor_bridge.io.hardware import CanHardware
from services.motor_bridge.service import effective_config
from services.motor_bridge.sim import inline_bus
from services.motor_bridge.sim.drives import SimDrives
from services.motor_bridge.sim.physics import check_physics_kind
from services.motor_bridge.sim.variant import PRODUCT_CODE, VENDOR_ID

log = logging.getLogger(__name__)
MODEL = load_arm_model()
KIN = ArmKinematics(MODEL)
WALL_WATCH_MS = 600_000  # heartbeat timeouts on the wall clock: off, in effect
ENABLE_CYCLES = 1000  # the drives enable in a few dozen cycles
STREAM_LEAD_CYCLES = 10  # setpoints stamped 20 ms ahead
_channels = iter(range(1_000_000))


def end_point(joints) -> np.ndarray:
    """FK's tool point (3,) of one joint vector (6,)."""
    return KIN.fk(np.asarray(joints, dtype=float))[0][0]


def sim_config():
    """bridge.toml as `--sim` runs it (its margins for drives in the bridge's process), on a
    sim-inline channel of its own, with the heartbeat watches (both ways: the bridge's of the
    drives, the drives' of the bridge) at WALL_WATCH_MS: they run on the wall clock, and a
    starved process must not fault a run whose time is simulated."""
    inline_bus.register()
    channel = f"lockstep-{os.getpid()}-{next(_channels)}"
    args = argparse.Namespace(sim=True, interface=inline_bus.INTERFACE, channel=channel)
    config = effective_config(args, load_bridge_config())
    return dataclasses.replace(
        config,
        cycle=dataclasses.replace(config.cycle, heartbeat_timeout_ms=WALL_WATCH_MS),
        sim=dataclasses.replace(config.sim, drive_watchdog_ms=WALL_WATCH_MS),
    )


class LockstepBridge:
    """The bridge's controller, its CAN interface and the simulated drives, one cycle per
    `cycle()` call of simulated time. `physics`: `axes` or `twin` (with `payload_kg` on the
    tool, the arm model's [dynamics] otherwise); `positions` where the drives stand at power-up.
    Close it (or use it as a context manager)."""

    def __init__(self, physics: str = "axes", payload_kg: float = 3.0, positions=None):
        self.physics = check_physics_kind(physics)
        self.config = config = sim_config()
        self.dt_s = config.cycle.period_s
        self.dt_ns = round(self.dt_s * 1e9)
        self.sims = SimDrives(config, positions=positions, own_clock=False, realtime=False)
        self.twin = None
        if physics == "twin":
            from hybrid_arm.model.dynamics import load_dynamics
            from services.motor_bridge.sim.twin import attach_twin

            dyn = load_dynamics(MODEL).with_payload(payload_kg)
            self.twin = attach_twin(self.sims, dynamics=dyn)
        self.sims.start()
        self.hw = CanHardware(config)
        try:
            counts = self.hw.open(VENDOR_ID, PRODUCT_CODE)
        except BaseException:
            self.sims.stop()
            raise
        self.ctl = BridgeController(config, MODEL, counts)
        self.now_ns = time.time_ns()  # the simulated clock's epoch; from here on it is ours
        self.out: CycleOutput | None = None
        self.faults: list = []
        self.cycles = 0

    # ------------------------------------------------------------ one cycle
    def cycle(self) -> CycleOutput:
        """Read the drives' answers to the last SYNC, step the controller at the simulated time,
        send RPDOs and SYNC (the drives step now, in this thread), advance the clock."""
        fb = self.hw.read(time.monotonic() + 1.0)  # every TPDO arrived in the last write
        sample = self.ctl.follower.sample(self.now_ns)
        seen = time.monotonic()
        ages = [seen - t for t in self.hw.heartbeat_seen]
        out = self.ctl.step(fb, sample, self.hw.drain_events(), ages, self.dt_s, ())
        self.hw.write(out.controlwords, out.targets, out.velocity_offsets)
        self.faults += out.faults
        self.out, self.cycles = out, self.cycles + 1
        self.now_ns += self.dt_ns
        return out

    def run(self, cycles: int) -> None:
        for _ in range(cycles):
            self.cycle()

    def enable(self) -> None:
        self.ctl.request("enable")
        for _ in range(ENABLE_CYCLES):
            self.cycle()
            if self.ctl.all_enabled:
                return
        raise RuntimeError(f"the drives did not enable: {self.ctl.states} {self.faults}")

    def push(self, stamp_ns: int, seq: int, position, velocity) -> tuple[str, str] | None:
        """A setpoint into the follower, as the loop's push_setpoint does (None: taken)."""
        return self.ctl.follower.push(stamp_ns, seq, position, velocity, self.now_ns)

    def stream(self, positions, velocities, lead_cycles: int = STREAM_LEAD_CYCLES, on_cycle=None):
        """A setpoint per cycle (rows of (6,)), each stamped `lead_cycles` ahead as the
        trajectory service stamps its own; `on_cycle(bridge, k)` after each cycle."""
        self.seq = getattr(self, "seq", 0)
        for k, (p, v) in enumerate(zip(positions, velocities)):
            self.seq += 1
            refused = self.push(self.now_ns + lead_cycles * self.dt_ns, self.seq, p, v)
            if refused is not None:
                raise RuntimeError(f"setpoint {k} refused: {refused}")
            self.cycle()
            if on_cycle is not None:
                on_cycle(self, k)

    # ------------------------------------------------------------ what is measured
    def joint_state(self) -> JointState:
        """This cycle's arm/state/joints, as the bridge publishes it."""
        out = self.out
        assert out is not None, "no cycle yet"
        return JointState(
            stamp_ns=self.now_ns,
            cycle=self.cycles,
            position=out.position,
            velocity=out.velocity,
            effort=out.effort,
            drive_state=out.drive_state,
        )

    @property
    def measured(self) -> np.ndarray:
        return np.array(self.ctl.measured, dtype=float)

    def tool_point(self) -> np.ndarray:
        """The end point (m, frame A): the twin's tool site (the true one, through the linkage's
        constraints), else FK of the measured joints."""
        if self.twin is not None:
            with self.twin.lock:
                return self.twin.twin.site_position("tool")
        return end_point(self.measured)

    def close(self) -> None:
        try:
            self.hw.close()
        finally:
            self.sims.stop()

    def __enter__(self) -> LockstepBridge:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
