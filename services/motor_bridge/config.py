"""The motor bridge's configuration (`bridge.toml`): bus, cycle, axes, simulated physics.

Loaded like the arm model: the packaged defaults overlaid with `--bridge-config FILE`.
Every problem is a ConfigError naming the dotted field.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path

from common.config import JOINT_NAMES, PRISMATIC, load_overlaid_toml
from common.errors import ConfigError
from common.fields import flag, integer, number, text, vector
from services.motor_bridge.commissioning import (
    DriveSettings,
    drive_settings,
    homing_method,
    load_eds,
    unit_scales,
)

PACKAGE_DIR = Path(__file__).parent  # relative EDS names are looked up here after the cwd

MODES = ("csp", "csv")
EMCY_REACTIONS = ("quick_stop", "disable", "none")


@dataclass(frozen=True)
class BusConfig:
    interface: str
    channel: str
    bitrate: int
    load_budget: float


@dataclass(frozen=True)
class CycleConfig:
    rate_hz: float
    tpdo_missed_limit: int
    realtime_priority: int
    stale_hold_cycles: int
    stale_stop_cycles: int
    heartbeat_producer_ms: int
    heartbeat_timeout_ms: int
    stats_period_s: float
    emcy_reaction: str
    map_velocity_actual: bool
    velocity_offset: bool
    # The bridge's own heartbeat (NMT master) and what each drive is told to watch (0x1016):
    master_node_id: int = 127
    master_heartbeat_ms: int = 10
    drive_watchdog_ms: int = 50
    emcy_warning_codes: tuple[int, ...] = (0x8120,)
    emcy_warning_reaction: str = "none"

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class AxisConfig:
    """One drive. `counts_per_unit` converts SI (m or rad) to encoder counts."""

    name: str
    node_id: int
    mode: str
    counts_per_unit: float
    rated_torque_nm: float
    max_step: float  # m or rad per cycle
    homing_method: int
    home_position: float  # m or rad: the position 0x607C sets at the home switch
    homing_speed: float  # m/s or rad/s, switch search; zero search is a tenth
    pid_ranges: tuple[float, ...] = ()
    pid_kp: tuple[float, ...] = ()
    pid_ki: tuple[float, ...] = ()
    pid_kd: tuple[float, ...] = ()
    following_error: float = 0.0  # m: CSV axes, |command - measured| beyond this is a fault
    encoder_counts_per_rev: int = 0
    position_per_unit: float = 0.0  # drive position units per m or rad (0: counts_per_unit)
    velocity_per_unit: float = 0.0  # drive velocity units per m/s or rad/s (0: counts_per_unit)
    drive: DriveSettings = DriveSettings()
    quick_stop_deceleration: float | None = None  # m/s^2 or rad/s^2, written to 0x6085 when given


@dataclass(frozen=True)
class SimAxisConfig:
    """Physics of one simulated axis in joint units (kg or kg m^2, N or N m, m or rad)."""

    inertia: float
    viscous: float
    coulomb: float
    max_force: float
    position_bandwidth_hz: float
    backlash: float
    home_switch: float


@dataclass(frozen=True)
class SimConfig:
    seed: int
    transport_delay_cycles: int
    tpdo_missed_limit: int
    heartbeat_timeout_ms: int
    stale_hold_cycles: int
    axes: dict[str, SimAxisConfig]
    drive_watchdog_ms: int = 1000  # 0x1016 for drives in the bridge's own process (see bridge.toml)


@dataclass(frozen=True)
class BridgeConfig:
    bus: BusConfig
    cycle: CycleConfig
    axes: dict[str, AxisConfig]  # in joint order
    sim: SimConfig


#: The simulated drives (sim/drives.py): their velocity limit over the bridge's largest step
#: rate, and their quick stop: at most this share of the peak acceleration, and no harder than
#: stopping from the velocity limit in QUICK_STOP_MIN_S.
SIM_VELOCITY_LIMIT_MARGIN = 1.25
SIM_QUICK_STOP_SHARE = 0.5
SIM_QUICK_STOP_MIN_S = 0.1


def sim_max_velocity(config: BridgeConfig, name: str) -> float:
    return SIM_VELOCITY_LIMIT_MARGIN * config.axes[name].max_step * config.cycle.rate_hz


def sim_quick_stop_deceleration(config: BridgeConfig, name: str) -> float:
    """What a simulated drive brakes with on a quick stop (m/s^2 or rad/s^2)."""
    sim = config.sim.axes[name]
    return min(
        SIM_QUICK_STOP_SHARE * sim.max_force / sim.inertia,
        sim_max_velocity(config, name) / SIM_QUICK_STOP_MIN_S,
    )


# One set of validators for messages and config files (common/fields.py), naming the field.
_CHECKS = {
    (float, False): number(error=ConfigError),
    (float, True): number(0.0, lo_open=True, error=ConfigError),
    (int, False): integer(error=ConfigError),
    (int, True): integer(1, error=ConfigError),
    (str, False): text(error=ConfigError),
    (bool, False): flag(error=ConfigError),
}


def _get(table: dict, key: str, where: str, kind=float, positive=False):
    """`where.key` of a table: missing, or of the wrong kind or sign, is a ConfigError naming it."""
    if key not in table:
        raise ConfigError(f"{where}.{key}", "missing")
    if kind is list and not isinstance(table[key], list):
        raise ConfigError(f"{where}.{key}", f"expected a list, got {type(table[key]).__name__}")
    return table[key] if kind is list else _CHECKS[kind, positive](f"{where}.{key}", table[key])


def _floats(table: dict, key: str, where: str, n: int) -> tuple[float, ...]:
    return vector(n, error=ConfigError)(f"{where}.{key}", table.get(key))


def _axis(name: str, t: dict) -> AxisConfig:
    where = f"axes.{name}"
    mode = _get(t, "mode", where, str)
    if mode not in MODES:
        raise ConfigError(f"{where}.mode", f"expected one of {', '.join(MODES)}, got {mode!r}")
    counts_per_rev = _get(t, "encoder_counts_per_rev", where, int, positive=True)
    counts = counts_per_rev * _get(t, "gear_ratio", where, positive=True)
    prismatic = name in PRISMATIC
    if prismatic:
        counts /= _get(t, "belt_pitch_m", where, positive=True) * _get(
            t, "pulley_teeth", where, int, positive=True
        )
    else:
        counts /= 2 * math.pi
    node_id = _get(t, "node_id", where, int)
    if not 1 <= node_id <= 127:
        raise ConfigError(f"{where}.node_id", f"expected 1..127, got {node_id}")
    pid = {}
    if mode == "csv":
        ranges = _get(t, "pid_ranges_m", where, list) and _floats(
            t, "pid_ranges_m", where, len(t["pid_ranges_m"])
        )
        if list(ranges) != sorted(ranges) or ranges[0] <= 0:
            raise ConfigError(f"{where}.pid_ranges_m", "expected increasing positive upper bounds")
        pid = dict(
            pid_ranges=ranges,
            **{k: _floats(t, k, where, len(ranges)) for k in ("pid_kp", "pid_ki", "pid_kd")},
            following_error=_get(t, "following_error_m", where, positive=True),
        )
    drive = drive_settings(t, where, prismatic, PACKAGE_DIR)
    position_scale, velocity_scale = unit_scales(
        drive, "prismatic" if prismatic else "revolute", counts, counts_per_rev
    )
    return AxisConfig(
        name=name,
        node_id=node_id,
        mode=mode,
        counts_per_unit=counts,
        rated_torque_nm=_get(t, "rated_torque_nm", where, positive=True),
        max_step=_get(t, "max_step_m" if prismatic else "max_step_rad", where, positive=True),
        homing_method=homing_method(t, where),
        home_position=_get(t, "home_position_m" if prismatic else "home_position_rad", where),
        homing_speed=_get(
            t, "homing_speed_m_s" if prismatic else "homing_speed_rad_s", where, positive=True
        ),
        encoder_counts_per_rev=counts_per_rev,
        position_per_unit=position_scale,
        velocity_per_unit=velocity_scale,
        drive=drive,
        **pid,
        quick_stop_deceleration=_optional_positive(
            t,
            "quick_stop_deceleration_m_s2" if prismatic else "quick_stop_deceleration_rad_s2",
            where,
        ),
    )


def _optional_positive(table: dict, key: str, where: str) -> float | None:
    return _get(table, key, where, positive=True) if key in table else None


def _watchdog(c: dict, cycle: CycleConfig) -> CycleConfig:
    """The master heartbeat, the drives' watch of it and the EMCY warning class."""
    w = {
        k: _get(c, k, "cycle", int, positive=True)
        for k in ("master_node_id", "master_heartbeat_ms", "drive_watchdog_ms")
        if k in c
    }
    warnings = c.get("emcy_warning_codes", list(cycle.emcy_warning_codes))
    if not isinstance(warnings, list) or not all(
        isinstance(x, int) and not isinstance(x, bool) and 0 < x <= 0xFFFF for x in warnings
    ):
        raise ConfigError(
            "cycle.emcy_warning_codes",
            f"expected a list of EMCY codes 0x0001..0xFFFF, got {warnings!r}",
        )
    reaction = c.get("emcy_warning_reaction", cycle.emcy_warning_reaction)
    if reaction not in EMCY_REACTIONS:
        raise ConfigError(
            "cycle.emcy_warning_reaction",
            f"expected one of {', '.join(EMCY_REACTIONS)}, got {reaction!r}",
        )
    cycle = dataclasses.replace(
        cycle, **w, emcy_warning_codes=tuple(warnings), emcy_warning_reaction=reaction
    )
    if not 1 <= cycle.master_node_id <= 127:
        raise ConfigError("cycle.master_node_id", f"expected 1..127, got {cycle.master_node_id}")
    if cycle.drive_watchdog_ms < 2 * cycle.master_heartbeat_ms:
        raise ConfigError(
            "cycle.drive_watchdog_ms",
            f"must be at least twice cycle.master_heartbeat_ms "
            f"({cycle.master_heartbeat_ms} ms), got {cycle.drive_watchdog_ms}",
        )
    return cycle


def _check_eds(axes: dict[str, AxisConfig], cycle: CycleConfig) -> dict[str, AxisConfig]:
    """Axes that name an EDS: it must parse and hold every object the start-up touches."""
    from services.motor_bridge.protocol.drive_objects import required_objects

    out = {}
    for name, axis in axes.items():
        if axis.drive.eds:
            drive = load_eds(
                axis.drive, axis.node_id, f"axes.{name}", required_objects(axis, cycle)
            )
            axis = dataclasses.replace(axis, drive=drive)
        out[name] = axis
    return out


def _bus(b: dict) -> BusConfig:
    return BusConfig(
        interface=_get(b, "interface", "bus", str),
        channel=_get(b, "channel", "bus", str),
        bitrate=_get(b, "bitrate", "bus", int, positive=True),
        load_budget=_get(b, "load_budget", "bus", positive=True),
    )


def _cycle(c: dict) -> CycleConfig:
    cycle = CycleConfig(
        rate_hz=_get(c, "rate_hz", "cycle", positive=True),
        tpdo_missed_limit=_get(c, "tpdo_missed_limit", "cycle", int, positive=True),
        realtime_priority=_get(c, "realtime_priority", "cycle", int),
        stale_hold_cycles=_get(c, "stale_hold_cycles", "cycle", int, positive=True),
        stale_stop_cycles=_get(c, "stale_stop_cycles", "cycle", int, positive=True),
        heartbeat_producer_ms=_get(c, "heartbeat_producer_ms", "cycle", int, positive=True),
        heartbeat_timeout_ms=_get(c, "heartbeat_timeout_ms", "cycle", int, positive=True),
        stats_period_s=_get(c, "stats_period_s", "cycle", positive=True),
        emcy_reaction=_get(c, "emcy_reaction", "cycle", str),
        map_velocity_actual=_get(c, "map_velocity_actual", "cycle", bool),
        velocity_offset=_get(c, "velocity_offset", "cycle", bool),
    )
    if cycle.emcy_reaction not in EMCY_REACTIONS:
        raise ConfigError("cycle.emcy_reaction", f"expected one of {', '.join(EMCY_REACTIONS)}")
    cycle = _watchdog(c, cycle)
    if cycle.stale_stop_cycles <= cycle.stale_hold_cycles:
        raise ConfigError("cycle.stale_stop_cycles", "must exceed stale_hold_cycles")
    if cycle.heartbeat_timeout_ms <= cycle.heartbeat_producer_ms:
        raise ConfigError("cycle.heartbeat_timeout_ms", "must exceed heartbeat_producer_ms")
    return cycle


def _axes(axes_t: dict, cycle: CycleConfig) -> dict[str, AxisConfig]:
    for name in axes_t:
        if name not in JOINT_NAMES:
            raise ConfigError(
                f"axes.{name}", f"unknown axis; expected one of {', '.join(JOINT_NAMES)}"
            )
    axes = {n: _axis(n, axes_t.get(n, {})) for n in JOINT_NAMES}
    ids = [a.node_id for a in axes.values()]
    if len(set(ids)) != len(ids):
        raise ConfigError("axes.node_id", f"node ids must differ, got {ids}")
    if cycle.master_node_id in ids:
        raise ConfigError(
            "cycle.master_node_id", f"{cycle.master_node_id} is a drive's node id ({ids})"
        )
    return _check_eds(axes, cycle)


def _sim(s: dict) -> SimConfig:
    sim_axes = {}
    for n in JOINT_NAMES:
        t, where = s.get("axes", {}).get(n, {}), f"sim.axes.{n}"
        sim_axes[n] = SimAxisConfig(
            **{
                k: _get(t, k, where, positive=k not in ("backlash", "home_switch", "coulomb"))
                for k in SimAxisConfig.__dataclass_fields__
            }
        )
    return SimConfig(
        seed=_get(s, "seed", "sim", int),
        transport_delay_cycles=_get(s, "transport_delay_cycles", "sim", int),
        tpdo_missed_limit=_get(s, "tpdo_missed_limit", "sim", int, positive=True),
        heartbeat_timeout_ms=_get(s, "heartbeat_timeout_ms", "sim", int, positive=True),
        stale_hold_cycles=_get(s, "stale_hold_cycles", "sim", int, positive=True),
        axes=sim_axes,
        drive_watchdog_ms=_get(s, "drive_watchdog_ms", "sim", int, positive=True)
        if "drive_watchdog_ms" in s
        else 1000,
    )


def bridge_config_from_dict(data: dict) -> BridgeConfig:
    bus, cycle = _bus(data.get("bus", {})), _cycle(data.get("cycle", {}))  # checked in this order
    axes = _axes(data.get("axes", {}), cycle)
    config = BridgeConfig(bus=bus, cycle=cycle, axes=axes, sim=_sim(data.get("sim", {})))
    from services.motor_bridge.protocol.busload import check_bus_load  # the arithmetic lives there

    check_bus_load(config)
    return config


ENV_VAR = (
    "ARM_BRIDGE_CONFIG"  # an overlay for a bridge started by `armctl up` (as the other services')
)


def load_bridge_config(path: str | Path | None = None) -> BridgeConfig:
    """The packaged bridge.toml, overlaid with `path` or $ARM_BRIDGE_CONFIG when given."""
    return bridge_config_from_dict(
        load_overlaid_toml("services.motor_bridge", "bridge.toml", path or os.environ.get(ENV_VAR))
    )
