"""The bridge against simulated drives unlike ours (issue 12), in this process on python-can's
virtual bus: the hardware interface, the controller and the control loop as the service runs
them, the drives as `[sim.axes.<axis>.drive]` variations of the standard simulated drive.
Frames a tool would send (an NMT reset, an EMCY) go out on the same bus from a bus of our own."""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import os
import threading
import time

import can
import numpy as np
import pytest

from common.config import load_arm_model, load_overlaid_toml
from services.motor_bridge.config import bridge_config_from_dict
from services.motor_bridge.core.controller import BridgeController
from services.motor_bridge.io.hardware import CanHardware
from services.motor_bridge.io.loop import ControlLoop
from services.motor_bridge.io.startup import StartupError
from services.motor_bridge.protocol import cia402
from services.motor_bridge.sim.drives import SimDrives
from services.motor_bridge.sim.variant import variants_from_dict

OE, SOD, QSA = cia402.OPERATION_ENABLED, cia402.SWITCH_ON_DISABLED, cia402.QUICK_STOP_ACTIVE
CHANNELS = itertools.count()
#: SI units for drives whose factor group makes micrometres and millidegrees (variant "ace").
ACE_UNITS = {"slider1": ("um", "um/s"), "slider2": ("um", "um/s")}
ACE_UNITS.update({j: ("0.001deg", "0.001deg/s") for j in ("joint1", "joint2", "joint3", "joint4")})


def setup(axes: dict | None = None, drives: dict | None = None, cycle: dict | None = None):
    """(bridge config on a fresh virtual channel, the drives' variants) from overrides of the
    packaged bridge.toml: `axes` per bridge axis table, `drives` per `[sim.axes.X.drive]`."""
    data = load_overlaid_toml("services.motor_bridge", "bridge.toml", None)
    for name, table in (axes or {}).items():
        data["axes"][name].update(table)
    for name, table in (drives or {}).items():
        data["sim"]["axes"][name]["drive"] = table
    # 250 Hz: six drives and the bridge share this process (and a loaded machine); nothing
    # tested here depends on the rate.
    data["cycle"].update({"rate_hz": 250.0, **(cycle or {})})
    config = bridge_config_from_dict(data)
    bus = dataclasses.replace(config.bus, interface="virtual", channel=f"drives-{next(CHANNELS)}")
    # Drives in this process share its GIL: the bridge's deadlines for them are the ones the
    # service takes with --sim (bridge.toml [sim]), on a machine other tests load too.
    sim = config.sim
    relaxed = dataclasses.replace(
        config.cycle,
        tpdo_missed_limit=max(config.cycle.tpdo_missed_limit, sim.tpdo_missed_limit),
        heartbeat_timeout_ms=max(config.cycle.heartbeat_timeout_ms, sim.heartbeat_timeout_ms),
        stale_hold_cycles=max(config.cycle.stale_hold_cycles, sim.stale_hold_cycles),
    )
    return dataclasses.replace(config, bus=bus, cycle=relaxed), variants_from_dict(data)


@dataclasses.dataclass
class Stack:
    sims: SimDrives
    hw: CanHardware
    ctl: BridgeController
    loop: ControlLoop
    faults: list

    def wait(self, predicate, timeout_s=5.0, what="condition"):
        assert self.loop.wait_until(predicate, timeout_s), (
            f"timed out waiting for {what}: states {self.ctl.states}, faults "
            f"{[f.code for f in self.faults]}"
        )

    def enable(self):
        self.loop.request("enable")
        self.wait(lambda c: c.all_enabled, what="enabled")

    def recover(self):
        self.loop.request("fault_reset")
        self.wait(lambda c: c.fault_cleared and cia402.FAULT not in c.states, what="fault reset")
        self.enable()


#: The drives' threads run as drives on controllers of their own would: SCHED_FIFO above the
# : machine's other work, below the bridge's cycle (20), where permitted
# (tests/test_bridge_remote.py).
DRIVE_PRIORITY = 10


def _drives_realtime(before: set[int]) -> None:
    for thread in threading.enumerate():
        if thread.ident not in before and thread.native_id:
            try:
                os.sched_setscheduler(
                    thread.native_id, os.SCHED_FIFO, os.sched_param(DRIVE_PRIORITY)
                )
            except (PermissionError, OSError):
                return  # normal scheduling: the tests then depend on the machine's load


@contextlib.contextmanager
def stack(config, variants, positions=None, enable=True):
    """Simulated drives, the hardware interface, the controller and the loop; closed as the
    service closes them (the loop after its last cycle, then the hardware)."""
    before = {t.ident for t in threading.enumerate()}
    with SimDrives(config, variants=variants, positions=positions) as sims:
        _drives_realtime(before)
        hw = CanHardware(config)
        loop = None
        try:
            ctl = BridgeController(config, load_arm_model(), hw.open())
            faults: list = []
            loop = ControlLoop(hw, ctl, lambda *a: None, faults.append, lambda r: None)
            loop.start()
            s = Stack(sims, hw, ctl, loop, faults)
            if enable:
                s.enable()
            yield s
        finally:
            if loop is not None:
                loop.close()
            hw.close()


def tool_bus(config) -> can.BusABC:
    """Another node on the drives' bus (a commissioning tool, a drive's own frames)."""
    return can.Bus(interface="virtual", channel=config.bus.channel)


def move_carriage(s: Stack, velocity_m_s: float, duration_s: float, ramp_s: float = 0.3):
    """Setpoints moving slider1 up to a constant velocity, from now on (the trajectory's stream)."""
    start, dt, dt_ns = s.ctl.measured.copy(), s.ctl.dt, int(s.ctl.dt * 1e9)
    t0 = time.time_ns() + 20_000_000
    x = 0.0
    for k in range(int(duration_s / dt)):
        v = velocity_m_s * min(k * dt / ramp_s, 1.0)
        s.loop.push_setpoint(t0 + k * dt_ns, k + 1, start + [x, 0, 0, 0, 0, 0], [v, 0, 0, 0, 0, 0])
        x += v * dt


# ---------------------------------------------------------------- identity
def test_a_drive_of_another_vendor_is_accepted_and_an_expected_identity_enforced():
    config, variants = setup(
        drives={"joint1": {"vendor_id": 0xACE, "product_code": 0x402402, "name": "ACE Servo"}}
    )
    with stack(config, variants, enable=False) as s:
        joint1 = s.hw.startups[2]
        assert (
            joint1.identity[1] == 0xACE
            and joint1.identity[2] == 0x402402
            and joint1.name == "ACE Servo"
        )
    config, variants = setup(
        axes={"joint1": {"identity": {"vendor_id": 0x5E1, "product_code": 0x402}}},
        drives={"joint1": {"vendor_id": 0xACE}},
    )
    with SimDrives(config, variants=variants) as sims:
        hw = CanHardware(config)
        with pytest.raises(
            StartupError,
            match=r"joint1 \(node 3\): identity 0x1018 reads vendor 0xACE.*expected vendor 0x5E1",
        ):
            hw.open()
        # A failed start leaves nothing running: the drives brought up before are pre-operational.
        assert [sims[n].nmt_state for n in ("slider1", "slider2")] == ["PRE-OPERATIONAL"] * 2


# ---------------------------------------------------------------- a drive configured unlike ours
def test_start_up_against_drives_configured_unlike_ours():
    """Another identity, factor-group units (um, millidegrees), PDO3/4 valid at power-up, a
    60 ms mode-switch lag, 0x605A = 6: refused while the configured units disagree with 0x60A8,
    then, with the units set, up, PDO3/4 silent, and moves in SI."""
    ace = {name: {"preset": "ace"} for name in ACE_UNITS}
    config, variants = setup(drives=ace)
    with SimDrives(config, variants=variants):
        hw = CanHardware(config)
        with pytest.raises(
            StartupError, match=r"slider1 \(node 1\): 0x60A8 reads .*axes.slider1.position_unit"
        ):
            hw.open()
    units = {
        n: {"position_unit": p, "velocity_unit": v, "quick_stop_option": 6}
        for n, (p, v) in ACE_UNITS.items()
    }
    config, variants = setup(axes=units, drives=ace)
    seen: set[int] = set()
    with stack(config, variants, positions={"joint1": 0.3}) as s:
        np.testing.assert_allclose(s.ctl.measured[:3], [0.40, 0.80, 0.3], atol=1e-5)
        for drive in s.sims:
            for comm in (0x1402, 0x1403, 0x1802, 0x1803):
                assert drive.values[(comm, 1)] & 0x8000_0000, (
                    f"{drive.name} 0x{comm:04X} still valid"
                )
            assert drive.values[(cia402.QUICK_STOP_OPTION, 0)] == 6
        # What reaches the bridge's own network: TPDO3/4 of every node, and TPDO1 of one.
        for cob in (0x181, *(base + d.node_id for base in (0x380, 0x480) for d in s.sims)):
            s.hw.network.subscribe(cob, lambda can_id, data, stamp: seen.add(can_id))
        n = s.loop.cycle
        s.wait(lambda c: s.loop.cycle > n + 100 and 0x181 in seen, what="100 cycles")
        start = s.ctl.measured.copy()
        goal = start + [0, 0, 0.2, 0, 0, 0]
        t0, dt_ns = time.time_ns() + 20_000_000, int(s.ctl.dt * 1e9)
        steps = 250  # 1 s, then 1 s at rest: a stall still ends at rest
        for k in range(2 * steps):
            p = start + (goal - start) * min(k / steps, 1.0)
            s.loop.push_setpoint(
                t0 + k * dt_ns, k + 1, p, (goal - start) / (steps * s.ctl.dt) * (k < steps)
            )
        s.wait(lambda c: abs(c.measured[2] - goal[2]) < 1e-3, what="joint1 at its goal")
        assert s.sims["joint1"].physics.measured_position == pytest.approx(
            goal[2], abs=2e-3
        )  # the drive's own idea, in rad
    assert seen == {0x181}, "PDO3/PDO4 frames on the bus"


def test_a_drive_that_knows_only_homing_37_refuses_35_naming_the_object():
    config, variants = setup(
        axes={"joint2": {"homing_method": 35}}, drives={"joint2": {"homing_methods": [37]}}
    )
    with SimDrives(config, variants=variants):
        with pytest.raises(
            StartupError,
            match=r"joint2 \(node 4\): writing 0x6098:0 \(homing method\) = 0x23 \(35\)",
        ):
            CanHardware(config).open()


# ---------------------------------------------------------------- stopping
def test_close_quick_stops_a_moving_carriage_then_disables_and_leaves_the_drives_pre_operational():
    """What the service's close does after the loop's last cycle; with 0x605A = 6 on the
    carriages the stop ends in QUICK STOP ACTIVE, left only by transition 12."""
    config, variants = setup(axes={n: {"quick_stop_option": 6} for n in ("slider1", "slider2")})
    with stack(config, variants) as s:
        move_carriage(s, 0.15, 1.8)
        s.wait(lambda c: c.measured_velocity[0] > 0.1, what="slider1 moving")
        s.loop.close()
        s.hw.close()
        assert [d.state for d in s.sims] == [SOD] * 6
        assert [d.nmt_state for d in s.sims] == ["PRE-OPERATIONAL"] * 6
        assert abs(s.sims["slider1"].physics.velocity) < 1e-3


def test_disable_after_quick_stop_completes_for_a_drive_that_stays_in_quick_stop_active():
    config, variants = setup(axes={n: {"quick_stop_option": 6} for n in ACE_UNITS})
    with stack(config, variants) as s:
        s.loop.request("quick_stop")
        s.wait(lambda c: all(st == QSA for st in c.states), what="QUICK STOP ACTIVE")
        s.loop.request("disable")
        s.wait(lambda c: all(st == SOD for st in c.states), what="SWITCH ON DISABLED")


# ---------------------------------------------------------------- recovery
def test_a_drive_that_reboots_is_reconfigured_and_rejoins_at_the_next_fault_reset():
    config, variants = setup()
    with stack(config, variants) as s:
        joint2 = s.sims["joint2"]
        with tool_bus(config) as bus:  # a power cycle, as far as the bus can tell: NMT reset node
            bus.send(
                can.Message(arbitration_id=0, data=[0x81, joint2.node_id], is_extended_id=False)
            )
        s.wait(
            lambda c: c.fault is not None and c.fault.code == "drive_rebooted",
            what="the reboot noticed",
        )
        s.wait(lambda c: not c.reconfiguring, what="re-configured")
        assert (
            joint2.values[(cia402.CONSUMER_HEARTBEAT, 1)]
            == config.cycle.master_node_id << 16 | 1000
        )
        s.wait(
            lambda c: joint2.nmt_state == "OPERATIONAL", what="NMT start"
        )  # the drive takes it in its own thread
        s.recover()
        assert s.ctl.states == [OE] * 6
        assert "drive_reconfigured" in [f.code for f in s.faults]


def test_homing_waits_for_a_drive_that_switches_modes_late():
    """60 ms between 0x6060 and 0x6061: the run starts only in homing mode, and 'homed' means
    the joint now reads its home position (it stood at 0.1 rad)."""
    config, variants = setup(drives={"joint1": {"mode_switch_lag_ms": 60}})
    with stack(config, variants, positions={"joint1": 0.1}) as s:
        startup = s.hw.startups[2]
        startup.set_mode(cia402.Mode.HOMING)  # what the service's homing handler does, in order
        s.loop.request("home:2")
        try:
            s.wait(lambda c: c.homed(2) is not None, what="homing outcome")
            assert s.ctl.homed(2) is True, s.ctl.homing_report(2)
        finally:
            startup.set_mode(startup.run_mode)
            s.loop.request("home_done")
        assert s.ctl.measured[2] == pytest.approx(0.0, abs=1e-4)


# ---------------------------------------------------------------- EMCY classes, DC link
def test_an_emcy_warning_from_a_drive_does_not_stop_the_arm():
    config, variants = setup()
    with stack(config, variants) as s:
        with tool_bus(config) as bus:  # joint3 reports CAN error passive, and carries on
            bus.send(
                can.Message(
                    arbitration_id=0x85,
                    data=[0x20, 0x81, 0x11, 0, 0, 0, 0, 0],
                    is_extended_id=False,
                )
            )
        s.wait(lambda c: any(f.code == "emcy" for f in s.faults), what="the EMCY")
        n = s.loop.cycle
        s.wait(lambda c: s.loop.cycle > n + 20, what="some cycles")
        assert s.ctl.fault is None and s.ctl.states == [OE] * 6
        assert [f.severity for f in s.faults if f.code == "emcy"] == ["warning"]


def test_an_enable_without_dc_link_says_so():
    config, variants = setup()
    with stack(config, variants, enable=False) as s:
        s.sims["joint3"].set_dc_link(False)
        s.loop.request("enable")
        s.wait(lambda c: any(f.code == "dc_link_off" for f in s.faults), what="the DC-link warning")
        assert not s.ctl.all_enabled
        assert "joint3" in s.ctl.enable_blocker() and "bit 4" in s.ctl.enable_blocker()
        s.sims["joint3"].set_dc_link(True)
        s.wait(lambda c: c.all_enabled, what="enabled once the DC link is up")


def test_commissioning_writes_set_a_drives_factor_group_before_the_units_are_checked():
    """The ace drive counts micrometres; three writes from its manual make it count encoder
    increments (feed = increments per pulley turn), which the packaged config expects."""
    feed = [
        [0x608F, 1, "u32", 16384],
        [0x608F, 2, "u32", 1],
        [0x6091, 1, "u32", 1],
        [0x6091, 2, "u32", 1],
        [0x6092, 1, "u32", 16384],
        [0x6092, 2, "u32", 1],
    ]
    config, variants = setup(
        axes={"slider1": {"commissioning": feed}}, drives={"slider1": {"preset": "ace"}}
    )
    with stack(config, variants, enable=False) as s:
        assert s.sims["slider1"].values[(0x6092, 1)] == 16384
        assert s.ctl.measured[0] == pytest.approx(0.40, abs=1e-5)


def test_an_axis_naming_the_eds_of_one_drive_refuses_another():
    config, variants = setup(
        axes={"joint1": {"eds": "sim/hybrid_arm_drive.eds"}},
        drives={"joint1": {"vendor_id": 0xACE}},
    )
    with SimDrives(config, variants=variants):
        with pytest.raises(
            StartupError,
            match=r"joint1 \(node 3\): identity 0x1018 reads vendor 0xACE.*expected vendor 0x5E1",
        ):
            CanHardware(config).open()


def test_the_carriages_quick_stop_deceleration_is_written_to_the_drive_and_brakes_it():
    """The braking margin's deceleration (guards.py) is what the drive brakes with: 0x6085."""
    config, variants = setup(axes={"slider1": {"quick_stop_deceleration_m_s2": 12.5}})
    with stack(config, variants, enable=False) as s:
        axis = config.axes["slider1"]
        assert s.sims["slider1"].values[(0x6085, 0)] == round(12.5 * axis.counts_per_unit)
        assert s.sims["slider1"].physics.quick_stop_decel == pytest.approx(12.5, rel=1e-6)
        assert s.ctl.guard.quick_stop_decel[0] == 12.5
