"""The physics twin alone (issue 15): gravity and brakes, statics with a payload, the motors'
peak torque, lockstep stepping, and contacts named by body."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from common.config import JOINT_NAMES, load_arm_model
from hybrid_arm.model.dynamics import load_dynamics
from hybrid_arm.model.mjcf import Obstacle
from hybrid_arm.model.twin import Twin

ARM = load_arm_model()
DYN = load_dynamics(ARM)
GEAR = np.array([DYN.axes[n].motor_rad_per_unit for n in JOINT_NAMES])


def _c_height(twin: Twin) -> float:
    return float(twin.body_position("link1")[2])  # link1's origin is point C


def test_a_disabled_arm_without_brakes_falls():
    twin = Twin(ARM, DYN.without_brakes(), joints=(0.30, 0.80, 0, 0, 0, 0))
    z0 = _c_height(twin)
    twin.advance(0.3)
    q = twin.state().positions
    assert _c_height(twin) < z0 - 0.03  # the platform sinks ...
    assert q[0] < 0.30 - 0.01 and q[1] > 0.80 + 0.01  # ... pushing the carriages apart


def test_a_disabled_arm_with_brakes_holds():
    start = np.array([0.30, 0.95, 0.4, -0.3, 0.6, 0.0])  # a wide split: the heaviest load
    twin = Twin(ARM, DYN, joints=start)
    assert twin.brakes_engaged.tolist() == [DYN.axes[n].brake for n in JOINT_NAMES]
    z0 = _c_height(twin)
    twin.advance(0.4)
    s = twin.state()
    # the brakes' give (their equalities' softness), no more
    np.testing.assert_allclose(s.positions[:4], start[:4], atol=5e-5)
    assert abs(_c_height(twin) - z0) < 1e-4
    np.testing.assert_allclose(s.velocities[:4], 0.0, atol=1e-6)
    twin.advance(0.8)  # and it does not creep
    np.testing.assert_allclose(twin.state().positions[:4], s.positions[:4], atol=1e-7)
    moved = start + np.array([0.05, -0.05, 0.2, 0.2, 0.2, 0.0])
    twin.place(moved)  # placed elsewhere: held there
    twin.advance(1.0)
    np.testing.assert_allclose(twin.state().positions[:4], moved[:4], atol=5e-5)


def test_a_brake_slips_when_the_load_exceeds_its_holding_torque():
    weak_brake = replace(DYN.axes["slider1"], brake_torque_nm=0.2)
    weak = replace(DYN, axes={**DYN.axes, "slider1": weak_brake})
    twin = Twin(ARM, weak, joints=(0.30, 0.95, 0, 0, 0, 0))  # ~46 N on each carriage, 21 N brake
    twin.advance(0.5)
    q = twin.state().positions
    assert q[0] < 0.30 - 0.01  # slider1's brake let go ...
    assert abs(q[1] - 0.95) < 5e-5  # ... slider2's held


def _hold(twin: Twin, target, seconds: float = 1.0) -> np.ndarray:
    """Hold `target` with a PID per axis (joint units) and return the settled motor torques."""
    twin.set_enabled(True)
    mass = twin.effective_inertia()  # what each axis moves (kg, kg m^2)
    omega = 30.0
    kp, kd, ki = mass * omega**2, 1.4 * omega * mass, mass * omega**3 / 5
    integral = np.zeros(6)
    dt = twin.timestep_s
    for _ in range(int(seconds / dt)):
        s = twin.state()
        error = target - s.positions
        integral += error * dt
        twin.command((kp * error + ki * integral - kd * s.velocities) / GEAR)
        twin.step()
    s = twin.state()
    np.testing.assert_allclose(s.velocities, 0.0, atol=1e-5)  # settled
    np.testing.assert_allclose(s.positions, target, atol=1e-6)
    return s.motor_torques_nm


@pytest.mark.parametrize("sliders", [(0.35, 0.70), (0.30, 0.95)])
def test_payload_changes_the_carriages_static_torques_as_statics_predicts(sliders):
    """Hand statics: with joints 1-4 held, the payload rises with point C, which rises
    half / (2 lift) per metre of slider1 (and falls as much per metre of slider2), so holding
    m more kg costs slider1's motor m g half / (2 lift) / (motor rad per m) more, slider2's as
    much the other way, and the other motors nothing (joint 3 hangs the payload straight down)."""
    target = np.array([*sliders, 0.3, -0.5, 0.0, 0.2])
    no_friction = DYN.without_friction()
    torques = {
        kg: _hold(Twin(ARM, no_friction.with_payload(kg), joints=target), target)
        for kg in (0.0, 3.0)
    }
    half = (sliders[1] - sliders[0] - ARM.e2_m) / 2
    lift = math.sqrt(ARM.d1_m**2 - half**2)
    force = 3.0 * DYN.gravity_m_s2 * half / (2 * lift)
    delta = torques[3.0] - torques[0.0]
    assert delta[0] == pytest.approx(force / GEAR[0], rel=2e-3)
    assert delta[1] == pytest.approx(-force / GEAR[1], rel=2e-3)
    np.testing.assert_allclose(delta[2:], 0.0, atol=1e-4)


def test_motor_torque_is_limited_by_the_peak_torque_and_geared_to_the_joint():
    twin = Twin(ARM, DYN)
    twin.set_enabled(True)
    twin.command(10 * twin.peak_torque_nm * np.array([1, -1, 1, -1, 1, -1]))
    twin.step()
    s = twin.state()
    np.testing.assert_allclose(np.abs(s.motor_torques_nm), twin.peak_torque_nm)
    np.testing.assert_allclose(s.efforts, s.motor_torques_nm * GEAR)
    twin.set_enabled(False, axes=("joint4",))
    twin.command(twin.peak_torque_nm)
    assert twin.state().motor_torques_nm[5] == 0.0  # a disabled drive gives no torque


def test_the_twin_steps_in_lockstep_with_the_callers_clock():
    twin = Twin(ARM, DYN)
    assert 1 / twin.timestep_s >= 2000
    assert twin.advance(0.002) == 4  # one 2 ms bridge cycle
    assert twin.advance(0.002) == 0  # the same instant again: nothing to do
    assert twin.advance(0.0101) == 16
    assert twin.time_s == pytest.approx(0.010)


def test_a_table_under_the_payload_is_a_contact_naming_the_bodies():
    """The arm swung out over a table (joint1 at 90 deg), disabled with no brakes: the platform
    sinks until the payload rests on the table top (z = 0.20 m)."""
    table = Obstacle("table", "box", (0.6, 0.35, 0.19), (0.15, 0.15, 0.01))
    twin = Twin(ARM, DYN.without_brakes(), (table,), joints=(0.40, 0.80, math.pi / 2, 0, 0, 0))
    assert twin.contacts() == []
    twin.advance(1.0)
    hits = [c for c in twin.contacts() if set(c.bodies) == {"payload", "obstacle_table"}]
    assert hits, twin.contacts()
    assert sum(c.force_n for c in hits) > 0
    for c in hits:
        assert c.position_m[2] == pytest.approx(0.20, abs=0.005)
        assert 0 <= c.depth_m < 0.005
    message = hits[0].as_message(123)  # arm/sim/contact, as CONTRACT.md has it
    assert set(message) == {"stamp_ns", "bodies", "position", "force", "depth"}
    assert message["stamp_ns"] == 123 and sorted(message["bodies"]) == ["obstacle_table", "payload"]
    assert len(message["position"]) == 3 and message["force"] == hits[0].force_n


def test_a_carriage_driven_into_the_end_stop_is_a_contact():
    twin = Twin(ARM, DYN, joints=(0.06, 0.50, 0, 0, 0, 0))
    twin.set_enabled(True, axes=("slider1",))
    twin.command([-0.5, 0, 0, 0, 0, 0])
    twin.advance(0.5)
    hits = [c for c in twin.contacts() if set(c.bodies) == {"carriage1", "end_stop_home"}]
    assert hits and sum(c.force_n for c in hits) > 0
    assert twin.state().positions[0] < ARM.carriage_width_m / 2  # pressed against the stop


def test_the_world_files_obstacles_are_in_the_twin():
    """config/world.toml: its table's underside (z = 0.47 m) cuts the arm's links at the home
    pose; split the carriages (the paper's duck) and the arm passes under it."""
    from pathlib import Path

    from hybrid_arm.model.world import world_obstacles

    obstacles = world_obstacles(Path(__file__).parents[1] / "config" / "world.toml")
    at_home = Twin(ARM, DYN, obstacles)
    hits = {c.bodies for c in at_home.contacts()}
    assert ("link2", "obstacle_table") in hits, hits
    assert all("obstacle_table" in pair for pair in hits)
    ducked = Twin(ARM, DYN, obstacles, joints=(0.30, 0.90, 0, 0, 0, 0))
    assert ducked.contacts() == []
    m, d = ducked.model, ducked.data
    pipe_axis = d.geom_xmat[m.geom("obstacle_heating_pipe").id].reshape(3, 3)[:, 2]
    np.testing.assert_allclose(np.abs(pipe_axis), [0, 1, 0], atol=1e-12)  # across the rail
    assert d.geom_xpos[m.geom("obstacle_floor").id][2] == pytest.approx(-0.05)


def test_a_bad_world_file_names_the_field(tmp_path):
    from common.errors import ConfigError
    from hybrid_arm.model.world import world_obstacles

    bad = tmp_path / "world.toml"
    bad.write_text('[[obstacles]]\nid = "t"\nshape = "box"\ncenter = [1, 0]\nsize = [1, 1, 1]\n')
    with pytest.raises(ConfigError) as err:
        world_obstacles(bad)
    assert "center" in err.value.field


@pytest.mark.parametrize(
    "pose", [(0.35, 0.70, 0.3, -0.5, 0.0, 0.2), (0.30, 0.95, 1.0, 0.7, 0.8, -0.4)]
)
def test_static_torques_by_virtual_work_are_what_a_pid_holds(pose):
    """Twin.static_motor_torques (gravity through the closed linkage, no stepping) equals the
    settled torques of a PID holding the same pose on the stepped twin (no friction)."""
    target = np.array(pose)
    twin = Twin(ARM, DYN.without_friction(), joints=target)
    predicted = twin.static_motor_torques()
    held = _hold(twin, target, seconds=2.0)
    np.testing.assert_allclose(held, predicted, rtol=2e-3, atol=2e-5)
