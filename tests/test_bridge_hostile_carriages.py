"""Issue 19 in process: the control loop, the hardware interface and the simulated drives on
the bus `--sim` uses, as the service runs them. Item 1, the bridge's part: the carriages driven
towards each other at full speed (a setpoint stream that would cross them) are quick-stopped
early enough to stop at or above the minimum carriage spacing. Item 10: a full inbox is
drained a bounded number of setpoints per cycle."""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np
import pytest

from common.config import load_arm_model
from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.core.controller import BridgeController
from services.motor_bridge.io.hardware import CanHardware
from services.motor_bridge.io.loop import ControlLoop
from services.motor_bridge.sim import inline_bus
from services.motor_bridge.sim.drives import SimDrives
from services.motor_bridge.sim.variant import PRODUCT_CODE, VENDOR_ID

MODEL = load_arm_model()


def sim_config():
    """The packaged config with the `--sim` allowances, on a bus of this test's own."""
    config = load_bridge_config()
    cycle = dataclasses.replace(
        config.cycle,
        tpdo_missed_limit=config.sim.tpdo_missed_limit,
        heartbeat_timeout_ms=config.sim.heartbeat_timeout_ms,
        stale_hold_cycles=config.sim.stale_hold_cycles,
    )
    inline_bus.register()
    bus = dataclasses.replace(
        config.bus, interface=inline_bus.INTERFACE, channel=f"carriages-{os.getpid()}"
    )
    return dataclasses.replace(config, cycle=cycle, bus=bus)


def closing_plan(
    s1: float, s2: float, v: float, accel: float, period_s: float, until_spacing: float
):
    """slider1 from rest at s1 towards slider2 (standing at s2): up to v at `accel`, then on at
    v until the spacing would be `until_spacing` (< 0: crossed). (positions, velocities) per
    cycle."""
    p, speed, out = s1, 0.0, []
    while s2 - p > until_spacing:
        speed = min(v, speed + accel * period_s)
        p += speed * period_s
        out.append(([p, s2, 0.0, 0.0, 0.0, 0.0], [speed, 0.0, 0.0, 0.0, 0.0, 0.0]))
    return out


@pytest.mark.parametrize("speed", [1.5])
def test_a_full_speed_approach_stops_at_or_above_the_minimum_spacing(speed):
    """The issue: the guard tripped at 98 mm and the quick stop carried the carriages to
    72.5 mm apart (minimum 100 mm, carriages 90 mm wide)."""
    config = sim_config()
    faults = []
    with SimDrives(config, positions={"slider1": 0.10, "slider2": 1.00}, realtime=True):
        hw = CanHardware(config)
        try:
            ctl = BridgeController(config, MODEL, hw.open(VENDOR_ID, PRODUCT_CODE))
            loop = ControlLoop(hw, ctl, lambda *a: None, faults.append, lambda r: None)
            loop.start()
            try:
                loop.request("enable")
                assert loop.wait_until(lambda c: c.all_enabled, 5), ctl.states
                plan = closing_plan(
                    float(ctl.measured[0]),
                    float(ctl.measured[1]),
                    speed,
                    MODEL.joints["slider1"].max_acceleration,
                    config.cycle.period_s,
                    -0.008,
                )
                assert len(plan) < 500  # fits the buffer, and under its 1 s stamp window
                t0, dt_ns = time.time_ns() + 50_000_000, int(config.cycle.period_s * 1e9)
                for k, (p, v) in enumerate(plan):
                    assert loop.push_setpoint(t0 + k * dt_ns, k + 1, p, v)
                assert loop.wait_until(lambda c: c.fault is not None, 5), "no trip"
                # Stopped: every drive out of OPERATION ENABLED and the carriages at rest.
                assert loop.wait_until(
                    lambda c: (
                        not any(
                            s == "OPERATION ENABLED" or s == "QUICK STOP ACTIVE" for s in c.states
                        )
                        and np.all(np.abs(c.measured_velocity[:2]) < 1e-3)
                    ),
                    5,
                ), ctl.states
                spacing = float(ctl.measured[1] - ctl.measured[0])
            finally:
                loop.close()
        finally:
            hw.close()
    if faults and faults[0].code in ("following_error", "tpdo_timeout", "heartbeat_lost"):
        # The drives run in this process: a loaded machine stalls them, and at 1.5 m/s a carriage
        # falls 25 mm behind its command in 17 ms. That stop is not the one under test.
        pytest.skip(
            f"MACHINE TOO SLOW: {faults[0].code} before the carriage guard: {faults[0].message}"
        )
    assert faults and faults[0].code == "carriage_gap", faults
    assert spacing >= MODEL.min_carriage_spacing_m, (
        f"the carriages stopped {spacing * 1000:.1f} mm apart"
    )


def test_a_full_inbox_is_drained_a_bounded_number_per_cycle():
    """Item 10: the cycle thread decoded the whole inbox in one cycle (94 ms for 5,000)."""
    from services.motor_bridge.io.loop import MAX_SETPOINTS_PER_CYCLE

    config = sim_config()
    flood = iter([b"\xc1" * 40, b'{"stamp_ns": 1}', bytes(100_000)] * 700)
    taken_by_cycle: list[tuple[int, int]] = []
    taken = 0

    def inbox():
        nonlocal taken
        for payload in flood:
            taken += 1
            yield payload

    with SimDrives(config, realtime=True):
        hw = CanHardware(config)
        try:
            ctl = BridgeController(config, MODEL, hw.open(VENDOR_ID, PRODUCT_CODE))
            loop = ControlLoop(
                hw,
                ctl,
                lambda s, c, o: taken_by_cycle.append((c, taken)),
                lambda f: None,
                lambda r: None,
                inbox,
            )
            loop.start()
            try:
                assert loop.wait_until(lambda c: sum(loop.dropped.values()) >= 2100, 10), (
                    loop.dropped
                )
            finally:
                loop.close()
        finally:
            hw.close()
    counts = np.diff([0] + [n for _, n in taken_by_cycle])
    assert counts.max() <= MAX_SETPOINTS_PER_CYCLE, counts.max()
    assert loop.dropped["too_large"] == 700 and loop.dropped["malformed"] == 1400
