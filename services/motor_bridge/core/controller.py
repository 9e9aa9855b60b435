"""One bridge cycle, pure (no bus, no clock, no network): the drive lifecycle observes what the
drives reported, the setpoint follower makes the next command while the lifecycle says it
follows, and the lifecycle's controlwords go out with the follower's targets.

    lifecycle.observe(feedback, events, heartbeat ages)
    follower.follow(sample) if lifecycle.following else follower.track(measured)
    lifecycle.controlwords(), follower.targets(...)
"""

from __future__ import annotations

from common.config import ArmModel
from services.motor_bridge.config import BridgeConfig
from services.motor_bridge.core.follower import SetpointFollower
from services.motor_bridge.core.lifecycle import DriveLifecycle
from services.motor_bridge.core.setpoints import Sample
from services.motor_bridge.core.types import BusEvent, CycleOutput, FaultEvent, Feedback
from services.motor_bridge.core.watch import loss_fault
from services.motor_bridge.protocol import codecs

#: After a late cycle the step bound widens with the time that passed, up to this many
#: periods (50 ms at 500 Hz; a longer stall has faulted on missing TPDOs or setpoints anyway).
MAX_STEP_SCALE = 25.0


class BridgeController:
    def __init__(self, config: BridgeConfig, model: ArmModel, initial_counts: list[int]):
        self.config, self.model = config, model
        self.lifecycle = DriveLifecycle(config, initial_counts)
        self.follower = SetpointFollower(config, model, self.lifecycle.measured)
        self.axes, self.names, self.dt = (
            self.lifecycle.axes,
            self.lifecycle.names,
            self.lifecycle.dt,
        )
        self.guard = self.follower.guard
        self.step_scale = 1.0

    # ---------------------------------------------------------------- what others read
    @property
    def measured(self):
        return self.lifecycle.measured

    @property
    def measured_velocity(self):
        return self.lifecycle.measured_velocity

    @property
    def states(self) -> list[str]:
        return self.lifecycle.states

    @property
    def fault(self) -> FaultEvent | None:
        return self.lifecycle.fault

    @property
    def command(self):
        return self.follower.command

    @property
    def command_velocity(self):
        return self.follower.command_velocity

    @property
    def hold(self):
        return self.follower.hold

    @property
    def reconfiguring(self) -> set[str]:
        return self.lifecycle.reconfiguring

    @property
    def homing_axis(self) -> int | None:
        return self.lifecycle.homing_axis

    @property
    def target_state(self) -> str:
        return self.lifecycle.target_state

    @property
    def following(self) -> bool:
        return self.lifecycle.following

    @property
    def all_enabled(self) -> bool:
        return self.lifecycle.all_enabled

    @property
    def fault_cleared(self) -> bool:
        return self.lifecycle.fault_cleared

    def request(self, what: str) -> None:
        self.lifecycle.request(what)

    def homed(self, i: int) -> bool | None:
        return self.lifecycle.homed(i)

    def homing_report(self, i: int) -> str:
        return self.lifecycle.homing_report(i)

    def enable_blocker(self) -> str:
        return self.lifecycle.enable_blocker()

    # ---------------------------------------------------------------- one cycle
    def step(
        self,
        fb: Feedback,
        sample: Sample | None,
        events: list[BusEvent],
        heartbeat_ages_s: list[float],
        elapsed_s: float | None = None,
        lost_services: tuple[str, ...] | list[str] = (),
    ) -> CycleOutput:
        """One cycle. `elapsed_s` since the previous cycle widens the step bound after a late
        cycle (up to MAX_STEP_SCALE periods): the setpoints moved on with the clock meanwhile.
        `lost_services`: the watched services whose liveliness token went away (core/watch.py)."""
        life, follower = self.lifecycle, self.follower
        self.step_scale = scale = (
            1.0 if elapsed_s is None else min(max(elapsed_s / self.dt, 1.0), MAX_STEP_SCALE)
        )
        faults: list[FaultEvent] = []
        life.observe(fb, events, heartbeat_ages_s, scale, faults)
        for service in lost_services:
            fault = loss_fault(service, life.enabled, life.following and follower.streaming(sample))
            if fault is not None:
                life.stop(fault, faults)
        if life.following:
            fault = follower.follow(sample, life.measured, scale)
            if fault is not None:
                life.trip(fault, faults)
        else:
            follower.track(life.measured)
        following = life.following
        if not following:
            follower.void()
        return CycleOutput(
            life.controlwords(),
            follower.targets(following, life.measured, life.measured_velocity, fb.velocity, scale),
            follower.velocity_offsets(),
            life.measured.tolist(),
            life.measured_velocity.tolist(),
            [codecs.per_mille_to_torque(a, t) for a, t in zip(self.axes, fb.torque)],
            list(life.states),
            faults,
            life.fault,
        )
