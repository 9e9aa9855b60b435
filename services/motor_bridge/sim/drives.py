"""The six simulated drives of the arm on one CAN bus, built from the bridge configuration.

Each axis's drive is the standard simulated drive or a variation of it (`sim.variant`), taken
from `[sim.axes.<axis>.drive]` of the bridge TOML (`variants=` or `bridge_config_path=`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator

import can
import canopen

from services.motor_bridge.config import (
    AxisConfig,
    BridgeConfig,
    load_bridge_config,
    sim_max_velocity,
    sim_quick_stop_deceleration,
)
from services.motor_bridge.sim import inline_bus
from services.motor_bridge.sim.drive import SimDrive
from services.motor_bridge.sim.physics import AxisParams, AxisPhysics
from services.motor_bridge.sim.variant import STANDARD, DriveVariant, load_variants

log = logging.getLogger("motor_bridge.sim")

# Where the axes are at power-up (joint units); the carriages stand apart on the rail.
DEFAULT_POSITIONS = {"slider1": 0.40, "slider2": 0.80}
ENCODER_COUNTS_PER_REV = 16384  # used when AxisConfig does not say (it does not carry the value)
NOTIFIER_CYCLE_S = 0.1  # how long stop() may wait for the receive thread


def motor_radians_per_unit(axis: AxisConfig) -> float:
    """Transmission ratio: motor shaft radians per m or rad of the joint."""
    counts_per_rev = getattr(axis, "encoder_counts_per_rev", ENCODER_COUNTS_PER_REV)
    return 2 * math.pi * axis.counts_per_unit / counts_per_rev


def axis_params(config: BridgeConfig, name: str) -> AxisParams:
    axis, sim = config.axes[name], config.sim.axes[name]
    max_velocity = sim_max_velocity(config, name)
    return AxisParams(
        inertia=sim.inertia,
        viscous=sim.viscous,
        coulomb=sim.coulomb,
        max_force=sim.max_force,
        bandwidth_hz=sim.position_bandwidth_hz,
        backlash=sim.backlash,
        counts_per_unit=axis.counts_per_unit,
        max_velocity=max_velocity,
        quick_stop_decel=sim_quick_stop_deceleration(config, name),
        home_switch=sim.home_switch,
        switch_direction=+1 if axis.homing_method == 18 else -1,
        delay_cycles=config.sim.transport_delay_cycles,
        ripple_period=2 * math.pi / motor_radians_per_unit(axis),
    )  # friction ripple per motor turn


def sim_drive(
    config: BridgeConfig,
    name: str,
    *,
    cycle_s: float | None = None,
    position: float | None = None,
    variant: DriveVariant = STANDARD,
) -> SimDrive:
    """One drive of the configuration, not yet on a network."""
    axis = config.axes[name]
    cycle_s = cycle_s or config.cycle.period_s
    physics = AxisPhysics(
        axis_params(config, name),
        cycle_s,
        seed=f"{config.sim.seed}/{name}",
        position=DEFAULT_POSITIONS.get(name, 0.0) if position is None else position,
    )
    return SimDrive(
        axis.node_id,
        physics,
        cycle_s=cycle_s,
        name=name,
        variant=variant,
        rated_effort=axis.rated_torque_nm * motor_radians_per_unit(axis),
    )


class SimDrives:
    """All drives of the configuration on one python-can bus (one canopen.Network)."""

    def __init__(
        self,
        config: BridgeConfig | None = None,
        *,
        interface: str | None = None,
        channel: str | None = None,
        bitrate: int | None = None,
        cycle_s: float | None = None,
        positions: dict[str, float] | None = None,
        names: tuple[str, ...] | None = None,
        realtime: bool = False,
        sync_watchdog_s: float | None = None,
        own_clock: bool = True,
        variants: dict[str, DriveVariant] | None = None,
        bridge_config_path: str | None = None,
    ):
        """`realtime`: a SYNC integrates the time since the last step (else one period each);
        `own_clock=False`: no time passes without SYNC (only for bit-exact lockstep tests);
        `variants` per axis, or read from the TOML at `bridge_config_path`."""
        self.config = config or load_bridge_config(bridge_config_path)
        bus = self.config.bus
        self.interface, self.channel = interface or bus.interface, channel or bus.channel
        self.bitrate = bitrate or bus.bitrate
        positions = positions or {}
        if variants is None:
            variants = load_variants(bridge_config_path)
        self.drives: dict[str, SimDrive] = {
            name: sim_drive(
                self.config,
                name,
                cycle_s=cycle_s,
                position=positions.get(name),
                variant=variants.get(name, STANDARD),
            )
            for name in (names or tuple(self.config.axes))
        }
        for drive in self.drives.values():
            drive.realtime = realtime  # the physics follows the wall clock, not the SYNC count
            drive.own_clock = own_clock
            drive.sync_watchdog_s = sync_watchdog_s
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S

    def __getitem__(self, name: str) -> SimDrive:
        return self.drives[name]

    def __iter__(self) -> Iterator[SimDrive]:
        return iter(self.drives.values())

    def start(self) -> None:
        """Open the bus, attach every drive and send their boot-up messages."""
        if self.interface == inline_bus.INTERFACE:  # frames handled in the sender's thread
            network = self.network
            network.bus = inline_bus.InlineBus(
                self.channel,
                deliver=lambda m: network.notify(m.arbitration_id, m.data, m.timestamp),
            )
        else:
            self.network.bus = can.Bus(
                interface=self.interface, channel=self.channel, bitrate=self.bitrate
            )
            self.network.connect()
        for drive in self:
            drive.attach(self.network)
        for drive in self:
            drive.start()
        log.info("%d simulated drives on %s/%s", len(self.drives), self.interface, self.channel)

    def stop(self) -> None:
        for drive in self:
            drive.stop()
        if self.network.bus is not None and self.network.notifier is None:
            self.network.bus.shutdown()
            self.network.bus = None
        elif self.network.bus is not None:
            self.network.disconnect()

    def __enter__(self) -> SimDrives:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
