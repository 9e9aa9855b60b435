"""The motor bridge end to end: its own process, six simulated drives on an in-process virtual
bus, a real Zenoh router on loopback. Enable -> move -> disable, and every fault path."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from armctl.client import query
from common.errors import RemoteError
from common.keys import Keys
from common.messages import ENCODING, JointCommand
from hybrid_arm.testing import Watcher, minimum_jerk, recover_bridge
from services.motor_bridge.config import load_bridge_config
from tests.conftest import REPO, realtime, sim_rate_hz, start_module, stop_process, wait_alive

KEYS = Keys()
OE = "OPERATION ENABLED"
SIM_START = np.array([0.40, 0.80, 0.0, 0.0, 0.0, 0.0])  # SimDrives' default positions


class Watch(Watcher):
    """The newest arm/state/joints (a dict) and every arm/fault, from one bridge process; it
    also carries that bridge's setpoint seq, which must keep increasing across the tests that
    share the bridge. `record` keeps every state while set."""

    def __init__(self, session: zenoh.Session, keys: Keys | None = None):
        self.keys = keys or KEYS
        self.state: dict | None = None
        self.states = 0
        self.cycles: list[int] = []
        self.faults: list[dict] = []
        self.recorded: list[dict] | None = None
        self.seq = 0
        self.first_position: list[float] | None = None
        super().__init__(session, self.keys.state_joints, self.keys.fault)
        # Sample callbacks for a caller that subscribes them under another root itself.
        self._on_state = self._callback(self.topics[self.keys.state_joints])
        self._on_fault = self._callback(self.topics[self.keys.fault])

    def on_value(self, key, value):
        if key == self.keys.fault:
            self.faults.append(value)
            return
        self.state = value
        self.states += 1
        if self.first_position is None:
            self.first_position = value["position"]
        if len(self.cycles) < 400:
            self.cycles.append(value["cycle"])
        if self.recorded is not None:
            self.recorded.append(value)

    def describe(self):
        return f"state {self.state and self.state['drive_state']}, faults {self.faults[-3:]}"

    def fault_codes(self):
        return [f["code"] for f in self.faults]


@contextlib.contextmanager
def sim_bridge(router, client, tmp_path_factory):
    """The bridge with simulated drives as its own process, up and streaming: (client, its
    Watch, with the bridge's log path as `watch.log`); stopped (exit 0) on leaving. For
    `realtime`, which starts it again at the session's lower rate on a slow machine."""
    log = tmp_path_factory.mktemp("bridge") / "bridge.log"
    proc = start_module("services.motor_bridge", router, "--sim", log_path=log)
    watch = None
    try:
        wait_alive(client, KEYS.alive("motor_bridge"), proc=proc)
        watch = Watch(client)
        watch.log = log
        watch.wait(lambda w: w.states > 5, what="joint states")
    except BaseException:
        if watch is not None:
            watch.close()
        stop_process(proc)
        raise
    try:
        yield client, watch
    finally:
        watch.close()
    assert stop_process(proc) == 0, log.read_text()[-3000:]


@pytest.fixture(scope="module")
def bridge(router, client, tmp_path_factory):
    """The bridge with simulated drives, its own process, at a rate it keeps here: its Watch."""
    with realtime(lambda: sim_bridge(router, client, tmp_path_factory), KEYS) as (_, watch):
        yield watch


@pytest.fixture()
def enabled(client, bridge):
    """The shared bridge with every drive enabled and no fault left by an earlier test; its
    faults list emptied."""
    if bridge.state["drive_state"] != [OE] * 6 or bridge.state.get("fault"):
        recover(client, bridge)
    with bridge.cond:
        bridge.faults.clear()
    return bridge


def command(client, what):
    return query(client, KEYS.cmd(what), {}, timeout_s=10.0)


def recover(client, watch):
    """fault_reset (tried again while its cause persists), then enable."""
    assert recover_bridge(client, KEYS) == [OE] * 6


def stream_move(client, watch, goal, duration=0.6, lead_s=0.04, rate_hz=100.0):
    """A minimum-jerk move streamed as the trajectory service would (seq: the watched bridge's)."""
    start = np.array(watch.state["position"])
    pub = client.declare_publisher(KEYS.cmd_joints, encoding=ENCODING)
    t0 = time.time()
    next_send = time.monotonic()
    try:
        while True:
            t = time.time() - t0 + lead_s
            p, v = minimum_jerk(start, np.asarray(goal), duration, t)
            watch.seq += 1
            pub.put(
                JointCommand(
                    stamp_ns=int((t0 + t) * 1e9),
                    seq=watch.seq,
                    position=p.tolist(),
                    velocity=v.tolist(),
                ).to_bytes(),
                encoding=ENCODING,
            )
            if t >= duration:
                break
            next_send += 1.0 / rate_hz
            time.sleep(
                max(0.0, next_send - time.monotonic())
            )  # the stream's own clock, as armctl move
    finally:
        pub.undeclare()


def test_state_streams_every_cycle_and_enable_never_jumps(client, bridge):
    bridge.wait(lambda w: len(w.cycles) >= 200, what="200 cycles")
    cycles = np.array(bridge.cycles[:200])
    assert np.all(np.diff(cycles) == 1), "a cycle was skipped or repeated"
    np.testing.assert_allclose(bridge.first_position, SIM_START, atol=1e-4)  # the drives' defaults
    if bridge.state["drive_state"] != ["SWITCH ON DISABLED"] * 6:
        command(client, "disable")
        n = bridge.states
        bridge.wait(lambda w: w.states > n + 5, what="disabled cycles")
    before = np.array(bridge.state["position"])
    reply = command(client, "enable")
    assert reply["drive_state"] == [OE] * 6
    n = bridge.states
    bridge.wait(lambda w: w.states > n + 50, what="50 enabled cycles")
    np.testing.assert_allclose(bridge.state["position"], before, atol=2e-4)  # no jump on enable


def test_joint_move_reaches_the_goal_and_disable(client, enabled):
    bridge = enabled
    goal = SIM_START + [0.05, 0.04, 0.3, -0.2, 0.4, 0.5]
    stream_move(client, bridge, goal)
    n = bridge.states
    bridge.wait(lambda w: w.states > n + 300, what="settling")
    np.testing.assert_allclose(bridge.state["position"][2:], goal[2:], atol=2e-3)
    np.testing.assert_allclose(bridge.state["position"][:2], goal[:2], atol=1e-3)
    assert not bridge.faults
    reply = command(client, "disable")
    assert reply["drive_state"] == ["SWITCH ON DISABLED"] * 6


def test_a_setpoint_past_a_joint_limit_is_a_fault(client, enabled):
    bridge = enabled
    bad = np.array(bridge.state["position"])
    bad[2] = 3.1
    stream_move(client, bridge, bad, duration=2.0)
    bridge.wait(
        lambda w: any(c in ("joint_limit", "step_bound") for c in w.fault_codes()),
        what="a limit fault",
    )
    bridge.wait(lambda w: OE not in w.state["drive_state"], what="quick stop")
    # Commands stopped at the limit (170 deg = 2.967 rad); the quick-stop ramp may coast a little.
    assert bridge.state["position"][2] < 3.0
    with pytest.raises(RemoteError, match="fault_reset"):
        command(client, "enable")
    recover(client, bridge)
    stream_move(client, bridge, SIM_START, duration=3.0)  # back inside: moving inwards is allowed
    n = bridge.states
    bridge.wait(lambda w: w.states > n + 100, what="settling")
    np.testing.assert_allclose(
        bridge.state["position"][2], 0.0, atol=2e-3, err_msg=str(bridge.faults[-3:])
    )


@pytest.mark.parametrize(
    "inject, payload, code",
    [
        ("emcy", {"axis": "joint2", "code": 0x7300}, "emcy"),
        ("heartbeat", {"axis": "joint3", "lost": True}, "heartbeat_lost"),
        ("bus_off", {"axis": "slider2", "off": True}, "tpdo_timeout"),
        ("following_error", {"axis": "joint1"}, "drive_fault"),
    ],
)
def test_injected_faults_stop_the_drives_and_reset_recovers(client, enabled, inject, payload, code):
    bridge = enabled
    query(client, KEYS.sim(inject), payload)
    bridge.wait(lambda w: code in w.fault_codes(), what=code)
    bridge.wait(lambda w: OE not in w.state["drive_state"], what="drives stopped")
    if inject == "emcy":
        fault = next(f for f in bridge.faults if f["code"] == "emcy")
        assert "0x7300" in fault["message"] and "joint2" in fault["message"]
    if inject == "heartbeat":
        query(client, KEYS.sim("heartbeat"), {"axis": "joint3", "lost": False})
    if inject == "bus_off":  # back on the bus, the drive reports the bus-off it went through
        query(client, KEYS.sim("bus_off"), {"axis": "slider2", "off": False})
        bridge.wait(lambda w: any("0x8140" in f["message"] for f in w.faults), what="EMCY 0x8140")
    recover(client, bridge)


#: Joint1's speed when its setpoints stop, and how still "held" is (rad/s).
STALE_SPEED, AT_REST = 0.3, 0.01


def test_stale_setpoints_mid_motion_hold_then_quick_stop(client, enabled, model):
    """Setpoints that stop while joint1 moves at 0.3 rad/s: the bridge brings it to rest with
    a jerk-limited hold near the last setpoint, enabled, and only after stale_stop_cycles
    without a setpoint quick-stops."""
    bridge = enabled
    start = np.array(bridge.state["position"])
    with bridge.cond:
        bridge.recorded = []
    pub = client.declare_publisher(KEYS.cmd_joints, encoding=ENCODING)
    t0 = time.time() + 0.04
    for k in range(20):  # moving joint1 at -0.3 rad/s, then silence
        bridge.seq += 1
        p = start + [0, 0, -STALE_SPEED * k * 0.01, 0, 0, 0]
        pub.put(
            JointCommand(
                stamp_ns=int((t0 + k * 0.01) * 1e9),
                seq=bridge.seq,
                position=p.tolist(),
                velocity=[0, 0, -STALE_SPEED, 0, 0, 0],
            ).to_bytes(),
            encoding=ENCODING,
        )
    pub.undeclare()
    last = p[2]
    bridge.wait(lambda w: "stale_setpoints" in w.fault_codes(), what="stale setpoints")
    bridge.wait(lambda w: OE not in w.state["drive_state"], what="quick stop")
    with bridge.cond:
        states, bridge.recorded = bridge.recorded, None
    enabled_states = [s for s in states if s["drive_state"] == [OE] * 6]
    moving = [i for i, s in enumerate(enabled_states) if s["velocity"][2] < -STALE_SPEED / 2]
    assert moving, "joint1 never moved at the streamed speed"
    held = [s for s in enabled_states[moving[-1] :] if abs(s["velocity"][2]) < AT_REST]
    assert held, "joint1 still moving when the quick stop came: no hold"
    stop_cycles = load_bridge_config().cycle.stale_stop_cycles
    # Stopped well short of where running on at 0.3 rad/s until the quick stop would have taken it,
    # and held there.
    run_on = STALE_SPEED * stop_cycles / sim_rate_hz()
    assert abs(held[0]["position"][2] - last) < run_on / 2, (held[0]["position"][2], last, run_on)
    spread = np.ptp([s["position"][2] for s in held])
    assert spread < 2e-3, f"joint1 drifted {spread:.4f} rad while held"
    # The hold lasted until the stop threshold, not a quick stop at the first stale cycle.
    fault = next(f for f in bridge.faults if f["code"] == "stale_setpoints")
    assert f"no setpoint for {stop_cycles} cycles" in fault["message"], fault
    assert held[-1]["cycle"] - held[0]["cycle"] > stop_cycles / 2, "held for too short a time"
    recover(client, bridge)


def test_a_rate_over_the_bus_budget_is_refused_with_the_arithmetic(router, tmp_path):
    cfg = tmp_path / "bridge.toml"
    cfg.write_text("[cycle]\nrate_hz = 700.0\n")
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.motor_bridge",
            "--sim",
            "--connect",
            router,
            "--bridge-config",
            str(cfg),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    assert "cycle.rate_hz" in out.stderr and "kbit/s" in out.stderr and "budget" in out.stderr


def test_homing_finds_the_switches_then_back_to_cyclic_modes(client, enabled):
    bridge = enabled
    reply = query(
        client, KEYS.cmd("home"), {"axes": ["slider1", "slider2", "joint1"]}, timeout_s=60.0
    )
    assert reply["homed"] == ["slider1", "slider2", "joint1"]
    # The switch edges define the positions (0x607C): slider1 at 0.045 m, slider2 at 0.55 m.
    np.testing.assert_allclose(reply["position"][:2], [0.045, 0.55], atol=2e-3)
    assert not bridge.faults
    goal = np.array(bridge.state["position"]) + [0.02, 0.02, 0.1, 0, 0, 0]
    stream_move(client, bridge, goal)  # cyclic modes again
    n = bridge.states
    bridge.wait(lambda w: w.states > n + 300, what="settling")
    np.testing.assert_allclose(bridge.state["position"][:3], goal[:3], atol=2e-3)
    with pytest.raises(RemoteError, match="axes"):
        query(client, KEYS.cmd("home"), {"axes": ["elbow"]})


def test_a_frozen_encoder_trips_the_drive_and_reset_recovers(client, enabled):
    bridge = enabled
    query(client, KEYS.sim("freeze_encoder"), {"axis": "joint4", "frozen": True})
    goal = np.array(bridge.state["position"]) + [0, 0, 0, 0, 0, 0.3]
    stream_move(client, bridge, goal)  # the motor turns, the reading does not: following error
    bridge.wait(
        lambda w: "drive_fault" in w.fault_codes() or "emcy" in w.fault_codes(),
        what="following error",
    )
    bridge.wait(lambda w: OE not in w.state["drive_state"], what="drives stopped")
    fault = next(f for f in bridge.faults if f["code"] in ("drive_fault", "emcy"))
    assert "joint4" in fault["message"], fault
    query(client, KEYS.sim("freeze_encoder"), {"axis": "joint4", "frozen": False})
    recover(client, bridge)
    assert not any(
        f["code"] in ("drive_fault", "emcy") and "joint4" not in f["message"] for f in bridge.faults
    )


def test_sim_queryables_name_bad_fields(client, bridge):
    with pytest.raises(RemoteError, match="axis"):
        query(client, KEYS.sim("emcy"), {"axis": "elbow", "code": 1})
    with pytest.raises(RemoteError, match="code"):
        query(client, KEYS.sim("emcy"), {"axis": "joint1"})


def test_can_frames_are_logged_and_a_wrong_identity_refuses_to_start(tmp_path):
    """In process: the bridge's hardware interface against the simulated drives."""
    import dataclasses

    from services.motor_bridge.config import load_bridge_config
    from services.motor_bridge.io.hardware import CanHardware
    from services.motor_bridge.io.startup import StartupError
    from services.motor_bridge.sim.drives import SimDrives
    from services.motor_bridge.sim.variant import PRODUCT_CODE, VENDOR_ID

    config = load_bridge_config()
    config = dataclasses.replace(
        config, bus=dataclasses.replace(config.bus, interface="virtual", channel="log-test")
    )
    with SimDrives(config):
        hw = CanHardware(config, can_log=str(tmp_path / "frames.log"))
        try:
            counts = hw.open(VENDOR_ID, PRODUCT_CODE)
            hw.write([0x06] * 6, counts)
            fb = hw.read(time.monotonic() + 1.0)
            assert all(fb.received)
        finally:
            hw.close()
        text = (tmp_path / "frames.log").read_text()
        assert " 080#" in text and " 181#" in text and " 201#" in text  # SYNC, a TPDO1, an RPDO1
        wrong = CanHardware(config)
        try:
            with pytest.raises(StartupError, match="identity"):
                wrong.open(VENDOR_ID + 1, PRODUCT_CODE)
        finally:
            wrong.close()


def _cycle_config(channel: str, **cycle):
    """The packaged bridge config with `cycle` overrides, on an in-process virtual bus."""
    import dataclasses

    from common.config import load_overlaid_toml
    from services.motor_bridge.config import bridge_config_from_dict

    data = load_overlaid_toml("services.motor_bridge", "bridge.toml", None)
    data["cycle"].update(cycle)
    config = bridge_config_from_dict(data)
    return dataclasses.replace(
        config, bus=dataclasses.replace(config.bus, interface="virtual", channel=channel)
    )


@contextlib.contextmanager
def enabled_loop(config):
    """Simulated drives, the hardware interface, the controller and the loop in this process,
    with every drive enabled: (sims, controller, loop)."""
    from common.config import load_arm_model
    from services.motor_bridge.core.controller import BridgeController
    from services.motor_bridge.io.hardware import CanHardware
    from services.motor_bridge.io.loop import ControlLoop
    from services.motor_bridge.sim.drives import SimDrives
    from services.motor_bridge.sim.variant import PRODUCT_CODE, VENDOR_ID

    with SimDrives(config) as sims:
        hw = CanHardware(config)
        ctl = BridgeController(config, load_arm_model(), hw.open(VENDOR_ID, PRODUCT_CODE))
        loop = ControlLoop(hw, ctl, lambda *a: None, lambda f: None, lambda r: None)
        loop.start()
        try:
            loop.request("enable")
            assert loop.wait_until(lambda c: c.all_enabled, 5)
            yield sims, ctl, loop
        finally:
            loop.close()
            hw.close()


class _ConstantVelocity:
    """One joint at a constant velocity, streamed as a trajectory service streams: setpoints
    kept ~80 ms ahead of the clock while a condition is awaited, so a stalled test thread or
    loop never lets the whole stream pass (a stream whose stamps have all passed is stale)."""

    PERIOD_NS, LEAD_NS = 2_500_000, 80_000_000

    def __init__(self, loop, start: np.ndarray, joint: int, velocity: float):
        self.loop, self.start, self.joint, self.velocity = loop, start, joint, velocity
        self.t0_ns, self.k = time.time_ns() + 20_000_000, 0

    def _push_ahead(self) -> None:
        while self.t0_ns + self.k * self.PERIOD_NS < time.time_ns() + self.LEAD_NS:
            position, velocity = self.start.copy(), np.zeros(6)
            position[self.joint] += self.velocity * self.k * self.PERIOD_NS / 1e9
            velocity[self.joint] = self.velocity
            self.loop.push_setpoint(
                self.t0_ns + self.k * self.PERIOD_NS, self.k + 1, position, velocity
            )
            self.k += 1

    def until(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._push_ahead()
            if self.loop.wait_until(predicate, 0.02):  # a cycle's wait, then top up the stream
                return True
        return False


def test_velocity_offset_feeds_the_csp_drives_and_costs_bus_load():
    """cycle.velocity_offset maps RPDO2 (0x60B1) on the CSP axes: refused at 500 Hz by the
    budget, accepted at 400 Hz, and the drives receive the command velocity."""
    from common.errors import ConfigError

    with pytest.raises(ConfigError, match="RPDO2"):
        _cycle_config("offset-test", velocity_offset=True)
    # Under the budget: 400 Hz, or less where the session's bridges run slower (conftest): the
    # loop and its drives share this process and keep only what the machine gives them.
    config = _cycle_config(
        "offset-test", velocity_offset=True, rate_hz=min(400.0, 0.8 * sim_rate_hz())
    )
    with enabled_loop(config) as (sims, ctl, loop):
        stream = _ConstantVelocity(loop, ctl.measured.copy(), joint=2, velocity=0.5)
        v = stream.velocity
        assert stream.until(lambda c: abs(c.command_velocity[2] - v) < 1e-6, 5)
        # The drive latches RPDO2 at the next SYNC, which it handles on its own thread.
        assert stream.until(lambda c: sims["joint1"].values[(0x60B1, 0)] != 0, 2)
        offset = sims["joint1"].values[(0x60B1, 0)]
        assert offset == pytest.approx(v * config.axes["joint1"].counts_per_unit, rel=1e-3)


def test_a_mapping_that_reads_back_differently_refuses_to_run():
    """A drive that silently keeps another mapping than the one written (read-back differs)."""
    import dataclasses

    from services.motor_bridge.config import load_bridge_config
    from services.motor_bridge.io.hardware import CanHardware
    from services.motor_bridge.io.startup import StartupError
    from services.motor_bridge.sim.drives import SimDrives
    from services.motor_bridge.sim.variant import PRODUCT_CODE, VENDOR_ID

    config = load_bridge_config()
    config = dataclasses.replace(
        config, bus=dataclasses.replace(config.bus, interface="virtual", channel="readback")
    )
    with SimDrives(config) as sims:
        stubborn = sims["joint2"].node
        # Ahead of the emulator's own read callback (canopen asks them in order).
        stubborn._read_callbacks.insert(
            0, lambda index, subindex, od: 0x60FF0020 if (index, subindex) == (0x1600, 2) else None
        )
        hw = CanHardware(config)
        try:
            with pytest.raises(
                StartupError, match=r"joint2 \(node 4\): 0x1600:2 reads back .*0x60FF0020"
            ):
                hw.open(VENDOR_ID, PRODUCT_CODE)
        finally:
            hw.close()


def test_velocity_actual_in_a_second_tpdo_when_the_budget_allows():
    """cycle.map_velocity_actual maps TPDO2 (0x606C): refused at 500 Hz, fine at 350 Hz, and
    the measured velocity then comes from the drive."""
    from common.errors import ConfigError

    with pytest.raises(ConfigError, match="TPDO2"):
        _cycle_config("tpdo2-test", map_velocity_actual=True)
    rate_hz = min(350.0, 0.7 * sim_rate_hz())  # under the budget; lower on a slow machine
    config = _cycle_config("tpdo2-test", map_velocity_actual=True, rate_hz=rate_hz)
    with enabled_loop(config) as (sims, ctl, loop):
        start, v, dt_ns = ctl.measured.copy(), 0.4, int(1e9 / 350)
        t0 = time.time_ns() + 20_000_000
        for k in range(300):
            loop.push_setpoint(
                t0 + k * dt_ns,
                k + 1,
                start + [0, 0, v * k * dt_ns * 1e-9, 0, 0, 0],
                [0, 0, v, 0, 0, 0],
            )
        assert loop.wait_until(lambda c: abs(c.measured_velocity[2] - v) < 0.02, 5)
        # Velocity actual arrives in counts/s, so it is quantized to 1 count/s, not to a
        # position step per cycle as the finite difference would be.
        counts = ctl.measured_velocity[2] * config.axes["joint1"].counts_per_unit
        assert abs(counts - round(counts)) < 1e-6
