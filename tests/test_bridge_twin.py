"""The bridge on the twin (issue 15): `--sim --physics twin`, its own process on a real router.
It enables, follows a short joint stream, and arm/state/joints carries the twin's torques: the
carriages hold the arm's weight through the linkage (slider1 pushing in, slider2 out, as statics
says), which the `axes` physics, with no gravity, cannot produce."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.config import JOINT_NAMES, load_arm_model
from common.keys import Keys
from hybrid_arm.model.contact import ContactMessage
from hybrid_arm.model.dynamics import load_dynamics
from hybrid_arm.testing.watcher import Topic, Watcher
from services.motor_bridge.sim.twin import WORLD_ENV_VAR
from tests.conftest import start_module, stop_process, wait_alive
from tests.test_motor_bridge import OE, SIM_START, Watch, command, stream_move
from tests.test_twin_drives import TABLE_BESIDE_THE_RAIL

KEYS = Keys()
ARM = load_arm_model()
DYN = load_dynamics(ARM)


def _carriage_load_n(q: np.ndarray) -> float:
    """The force each carriage holds at rest: the lifted mass's weight through the two bars."""
    half = (q[1] - q[0] - ARM.e2_m) / 2
    lift = math.sqrt(ARM.d1_m**2 - half**2)
    lifted = ("platform", "link1", "link2", "link3", "link4")
    mass = sum(DYN.bodies[b].mass_kg for b in lifted) + DYN.bodies["bar"].mass_kg
    mass += DYN.payload_kg
    return mass * DYN.gravity_m_s2 * half / (2 * lift)


def _carriage_forces_n(state: dict) -> np.ndarray:
    """arm/state/joints' effort (N m at the motor) of the carriages, as N on the carriage."""
    return np.array(
        [state["effort"][k] * DYN.axes[JOINT_NAMES[k]].motor_rad_per_unit for k in (0, 1)]
    )


def test_a_bridge_on_the_twin_follows_a_stream_and_reports_the_twins_torques(
    router, client, tmp_path
):
    log = tmp_path / "bridge.log"
    proc = start_module("services.motor_bridge", router, "--sim", "--physics", "twin", log_path=log)
    try:
        wait_alive(client, KEYS.alive("motor_bridge"), proc=proc)
        with Watch(client) as watch:
            watch.wait(lambda w: w.states > 5, what="joint states")
            np.testing.assert_allclose(watch.state["position"], SIM_START, atol=1e-3)
            assert command(client, "enable")["drive_state"] == [OE] * 6
            goal = SIM_START + [0.02, -0.02, 0.2, -0.1, 0.2, 0.3]
            stream_move(client, watch, goal, duration=0.5)
            n = watch.states
            watch.wait(lambda w: w.states > n + 250, what="settling on the twin")
            state = watch.state
            assert state["drive_state"] == [OE] * 6 and not watch.faults, watch.faults
            np.testing.assert_allclose(state["position"][:2], goal[:2], atol=1e-3)
            np.testing.assert_allclose(state["position"][2:], goal[2:], atol=3e-3)
            load = _carriage_load_n(np.array(state["position"]))
            forces = _carriage_forces_n(state)
            band = DYN.axes["slider1"].coulomb + 0.15 * load  # joint friction may carry some
            assert load > 5.0  # ~17 N here; the gravity-free `axes` physics shows ~4 N of friction
            assert abs(forces[0] - load) <= band and abs(forces[1] + load) <= band, (forces, load)
            assert command(client, "disable")["drive_state"] == ["SWITCH ON DISABLED"] * 6
    finally:
        code = stop_process(proc)
    assert code == 0, log.read_text()[-3000:]


def test_a_collision_with_a_table_stops_the_arm_with_a_fault_and_arm_sim_contact_names_the_bodies(
    router, client, tmp_path
):
    """A table beside the rail (a world file, $ARM_SIM_WORLD) in joint 1's swing: a stream that
    swings the payload through it stops the arm against the table with a fault (the drive's
    following error, or the bridge's own), and arm/sim/contact names the payload and the table."""
    world = tmp_path / "world.toml"
    world.write_text(TABLE_BESIDE_THE_RAIL)
    log = tmp_path / "bridge.log"
    proc = start_module(
        "services.motor_bridge",
        router,
        "--sim",
        "--physics",
        "twin",
        log_path=log,
        env={WORLD_ENV_VAR: str(world)},
    )
    try:
        wait_alive(client, KEYS.alive("motor_bridge"), proc=proc)
        contact = Topic(KEYS.sim("contact"), ContactMessage.from_bytes, keep=None)
        with Watch(client) as watch, Watcher(client, contact) as contacts:
            watch.wait(lambda w: w.states > 5, what="joint states")
            assert command(client, "enable")["drive_state"] == [OE] * 6
            assert contacts.count(contact.key) == 0  # nothing touches at the start
            goal = SIM_START + [0.0, 0.0, 1.2, 0.0, 0.0, 0.0]  # through the table at 0.51 rad
            stream_move(client, watch, goal, duration=2.0)
            watch.wait(lambda w: bool(w.faults), what="a fault from the collision")
            watch.wait(lambda w: OE not in w.state["drive_state"], what="the arm stopped")
            stopped_at = watch.state["position"][2]
            if stopped_at < 0.45 and contacts.count(contact.key) == 0:
                _fail_if_starved(watch.faults)
            assert stopped_at < 0.6, watch.state  # held by the table, not at 1.2
            contacts.wait(
                lambda w: w.count(contact.key) > 0,
                5.0,
                f"arm/sim/contact (faults {watch.faults}, stopped at {watch.state['position']})",
            )
            hits = contacts.history(contact.key)
        assert {m.bodies for m in hits} == {("obstacle_table", "payload")}, hits
        assert all(m.force > 0 and m.depth < 0.01 for m in hits)
        assert hits[0].position[1] == pytest.approx(0.20, abs=0.01)  # on the table's side
    finally:
        code = stop_process(proc)
    assert code == 0, log.read_text()[-3000:]


#: Faults of a starved process (its drives' or its own threads late), not of the arm.
STARVED = ("heartbeat_lost", "tpdo_timeout", "0x8130", "dropped_inputs", "stale")


def _fail_if_starved(faults: list[dict]) -> None:
    """The drives run in the bridge's process: on a loaded machine their heartbeats or TPDOs come
    late and the bridge stops before the arm reaches the table. That stop is not under test, so
    the failure says so (a failure, not a skip: a slow machine must not pass the test unrun)."""
    errors = [f for f in faults if f["severity"] != "warning"]
    if errors and all(any(s in f["code"] + f["message"] for s in STARVED) for f in errors):
        pytest.fail(f"MACHINE TOO SLOW: stopped before the table by {errors[0]['message']}")


def test_physics_twin_without_sim_is_refused_naming_the_flag(router, tmp_path):
    log = tmp_path / "bridge.log"
    proc = start_module("services.motor_bridge", router, "--physics", "twin", log_path=log)
    assert proc.wait(timeout=30) != 0
    assert "--physics" in log.read_text()


def test_the_segmented_pid_settles_both_carriages_with_3_kg_on_the_twin():
    """The bridge's own loop on the carriages (CSV: the segmented PID of bridge.toml) against the
    twin's load: with 3 kg the carriages hold ~25 N each through the linkage, which the `axes`
    physics never asked of the PID. In simulated time (bench/paper_sim.py: the controller, the
    CAN interface and the drives in this process, one period per cycle): a move of both carriages
    and every joint, then holding; no following-error fault, both carriages settle on the goal
    against the weight, and the twin's carriage forces are the statics'."""
    from bench.paper_sim import LockstepBridge
    from hybrid_arm.testing.motion import minimum_jerk

    with LockstepBridge("twin", payload_kg=3.0) as bridge:
        bridge.enable()
        start = bridge.measured
        goal = start + np.array([-0.08, 0.12, 0.3, -0.2, 0.4, 0.2])  # a wider split: more load
        t = np.arange(int(1.0 / bridge.dt_s)) * bridge.dt_s
        plan = [minimum_jerk(start, goal, 0.8, k) for k in t]
        worst = np.zeros(2)

        def watch(b, k):
            q = b.measured[:2]
            worst[:] = np.maximum(worst, np.abs(q - plan[max(k - 10, 0)][0][:2]))

        bridge.stream([p for p, _ in plan], [v for _, v in plan], on_cycle=watch)
        bridge.stream([goal] * 250, [np.zeros(6)] * 250)  # 0.5 s holding the goal
        assert bridge.faults == [] and bridge.ctl.all_enabled, bridge.faults
        limit = bridge.config.axes["slider1"].following_error
        assert (worst < limit / 2).all(), worst  # well inside the fault window while moving
        q = bridge.measured
        np.testing.assert_allclose(q[:2], goal[:2], atol=2e-4)  # settled against the weight
        np.testing.assert_allclose(bridge.joint_state().velocity[:2], 0.0, atol=2e-3)
        load = _carriage_load_n(q)
        forces = _carriage_forces_n(bridge.joint_state().to_dict())
        assert load > 20.0  # the 3 kg and the arm through the bars at this split
        band = DYN.axes["slider1"].coulomb + 0.15 * load
        assert abs(forces[0] - load) <= band and abs(forces[1] + load) <= band, (forces, load)
