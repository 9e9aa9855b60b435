"""The bridge on the twin (issue 15): `--sim --physics twin`, its own process on a real router.
It enables, follows a short joint stream, and arm/state/joints carries the twin's torques: the
carriages hold the arm's weight through the linkage (slider1 pushing in, slider2 out, as statics
says), which the `axes` physics, with no gravity, cannot produce."""

from __future__ import annotations

import math

import numpy as np

from common.config import JOINT_NAMES, load_arm_model
from common.keys import Keys
from hybrid_arm.model.dynamics import load_dynamics
from tests.conftest import start_module, stop_process, wait_alive
from tests.test_motor_bridge import OE, SIM_START, Watch, command, stream_move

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


def test_physics_twin_without_sim_is_refused_naming_the_flag(router, tmp_path):
    log = tmp_path / "bridge.log"
    proc = start_module("services.motor_bridge", router, "--physics", "twin", log_path=log)
    assert proc.wait(timeout=30) != 0
    assert "--physics" in log.read_text()
