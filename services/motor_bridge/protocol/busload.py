"""Worst-case CAN bus load of one bridge cycle, from frame bit counts.

A classic CAN data frame with an 11-bit id and n data bytes has 47 + 8n bits (SOF, id, RTR,
IDE, r0, DLC, data, CRC, delimiters, ACK, EOF, IFS). Bit stuffing applies to the 34 + 8n bits
from SOF to the CRC; at worst one stuff bit per 4 after the first: floor((34 + 8n - 1) / 4).
"""

from __future__ import annotations

from dataclasses import dataclass

from common.errors import ConfigError
from services.motor_bridge.protocol.pdo_layout import (
    HEARTBEAT_BYTES,
    RPDO1_BYTES,
    RPDO2_BYTES,
    SYNC_BYTES,
    TPDO1_BYTES,
    TPDO2_BYTES,
)

# Frame sizes come from the one layout (protocol/pdo_layout.py): RPDO1 controlword + target,
# TPDO1 statusword + position + torque, TPDO2 velocity actual (cycle.map_velocity_actual),
# RPDO2 velocity offset (CSP axes, cycle.velocity_offset).


def frame_bits(data_bytes: int, worst_case_stuffing: bool = True) -> int:
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"a classic CAN frame carries 0..8 bytes, not {data_bytes}")
    bits = 47 + 8 * data_bytes
    return bits + ((34 + 8 * data_bytes - 1) // 4 if worst_case_stuffing else 0)


@dataclass(frozen=True)
class BusLoad:
    bits_per_cycle: float  # PDOs + SYNC + the heartbeats' share of one cycle
    load: float  # share of the bitrate at the configured rate
    max_rate_hz: float  # the rate at which the bus would be 100% busy
    explanation: str


def bus_load(config) -> BusLoad:
    n_axes = len(config.axes)
    rate, bitrate = config.cycle.rate_hz, config.bus.bitrate
    per_axis = frame_bits(RPDO1_BYTES) + frame_bits(TPDO1_BYTES)
    parts = [f"{n_axes} x (RPDO {frame_bits(RPDO1_BYTES)} + TPDO1 {frame_bits(TPDO1_BYTES)}"]
    if config.cycle.map_velocity_actual:
        per_axis += frame_bits(TPDO2_BYTES)
        parts[0] += f" + TPDO2 {frame_bits(TPDO2_BYTES)}"
    parts[0] += ")"
    n_offsets = (
        sum(a.mode == "csp" for a in config.axes.values()) if config.cycle.velocity_offset else 0
    )
    if n_offsets:
        parts.append(f"{n_offsets} x RPDO2 {frame_bits(RPDO2_BYTES)}")
    heartbeat = (
        n_axes * frame_bits(HEARTBEAT_BYTES) * (1000.0 / config.cycle.heartbeat_producer_ms) / rate
    )
    # The master's own (PDO3/PDO4 are disabled at start-up: nothing else is sent).
    heartbeat += (
        frame_bits(HEARTBEAT_BYTES)
        * (1000.0 / max(config.cycle.master_heartbeat_ms, 1000.0 / rate))
        / rate
    )
    cycle_bits = n_axes * per_axis + n_offsets * frame_bits(RPDO2_BYTES) + frame_bits(SYNC_BYTES)
    total = cycle_bits + heartbeat
    load = total * rate / bitrate
    explanation = (
        f"{' + '.join(parts)} + SYNC {frame_bits(SYNC_BYTES)} + heartbeats {heartbeat:.1f} "
        f"= {total:.1f} bit per cycle (worst-case stuffing); x {rate:g} Hz = "
        f"{total * rate / 1e3:.1f} kbit/s "
        f"= {load:.1%} of {bitrate / 1e3:g} kbit/s"
    )
    return BusLoad(
        bits_per_cycle=total, load=load, max_rate_hz=bitrate / total, explanation=explanation
    )


def check_bus_load(config) -> BusLoad:
    """The bus load, or a ConfigError on cycle.rate_hz showing the arithmetic."""
    result = bus_load(config)
    if result.load > config.bus.load_budget:
        raise ConfigError(
            "cycle.rate_hz",
            f"{result.explanation}, over the budget of {config.bus.load_budget:.0%} "
            f"(bus.load_budget); the highest rate within it is "
            f"{config.bus.load_budget * result.max_rate_hz:.0f} Hz",
        )
    return result
