"""The MuJoCo model of the arm (issue 15): generated from the arm model, equal to the kinematics,
and refused with the field named when a value is bad."""

from __future__ import annotations

import math
from dataclasses import replace

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.config import JOINT_NAMES, load_arm_model
from common.errors import ConfigError
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.model.dynamics import load_dynamics
from hybrid_arm.model.mjcf import (
    HOME_JOINTS,
    ModelError,
    Obstacle,
    build_mjcf,
    compile_model,
    linkage_angle,
)
from services.motor_bridge.config import load_bridge_config

ARM = load_arm_model()
DYN = load_dynamics(ARM)
KIN = ArmKinematics(ARM)
MODEL = compile_model(build_mjcf(ARM, DYN))


def _place(model, data, q) -> None:
    """Set the six joints and the linkage's passive angles (from the geometry), then FK."""
    beta = linkage_angle(ARM, q[0], q[1])
    values = dict(zip(JOINT_NAMES, q), bar1=beta, platform=-beta, bar2=-beta)
    for name, value in values.items():
        data.qpos[model.joint(name).qposadr[0]] = value
    mujoco.mj_forward(model, data)


@st.composite
def joints(draw):
    lim = ARM.joints
    spacing = draw(st.floats(ARM.min_carriage_spacing_m, ARM.max_carriage_spacing_m))
    s1 = draw(st.floats(lim["slider1"].min_position, lim["slider2"].max_position - spacing))
    rest = [draw(st.floats(lim[n].min_position, lim[n].max_position)) for n in JOINT_NAMES[2:]]
    return np.array([s1, s1 + spacing, *rest])


@settings(max_examples=300, deadline=None)
@given(joints())
def test_mujoco_forward_kinematics_equals_arm_kinematics(q):
    data = mujoco.MjData(MODEL)
    _place(MODEL, data, q)
    p, r = KIN.fk(q)
    tool = MODEL.site("tool").id
    np.testing.assert_allclose(data.site_xpos[tool], p[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(data.site_xmat[tool].reshape(3, 3), r[0], rtol=0, atol=1e-9)
    # ... and the closed chain closes there: the linkage's constraints hold exactly.
    assert data.ne == 4
    np.testing.assert_allclose(data.efc_pos[: data.ne], 0.0, atol=1e-9)


def test_reference_pose_is_home_and_closed_without_contacts():
    data = mujoco.MjData(MODEL)
    mujoco.mj_forward(MODEL, data)
    q = [data.qpos[MODEL.joint(n).qposadr[0]] for n in JOINT_NAMES]
    np.testing.assert_allclose(q, HOME_JOINTS, atol=1e-12)
    np.testing.assert_allclose(data.efc_pos[: data.ne], 0.0, atol=1e-12)
    assert data.ncon == 0


def test_actuators_are_the_transmissions_limited_by_peak_torque():
    for name in JOINT_NAMES:
        act, axis = MODEL.actuator(name), DYN.axes[name]
        assert act.gear[0] == pytest.approx(axis.motor_rad_per_unit)
        np.testing.assert_allclose(act.ctrlrange, [-axis.peak_torque_nm, axis.peak_torque_nm])
        assert MODEL.dof_armature[MODEL.joint(name).dofadr[0]] == pytest.approx(axis.armature)


def test_transmissions_match_the_bridge_axes():
    """The twin's gears are the bridge's: one motor turn moves the same distance in both."""
    bridge = load_bridge_config()
    for name in JOINT_NAMES:
        axis = bridge.axes[name]  # counts per joint unit over counts per motor turn
        motor_rad = 2 * math.pi * axis.counts_per_unit / axis.encoder_counts_per_rev
        assert DYN.axes[name].motor_rad_per_unit == pytest.approx(motor_rad)
        assert DYN.axes[name].rated_torque_nm == pytest.approx(bridge.axes[name].rated_torque_nm)


def test_payload_and_obstacles_are_in_the_model():
    table = Obstacle("table", "box", (0.6, 0.45, 0.2), (0.3, 0.2, 0.02))
    turn = (math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)  # z onto -y
    pipe = Obstacle("pipe", "cylinder", (0.6, -0.4, 0.5), (0.03, 0.5), turn)
    model = compile_model(build_mjcf(ARM, DYN.with_payload(2.0), (table, pipe)))
    assert model.body("payload").mass[0] == pytest.approx(2.0)
    assert model.geom("obstacle_table").type == mujoco.mjtGeom.mjGEOM_BOX
    assert model.geom("obstacle_pipe").type == mujoco.mjtGeom.mjGEOM_CYLINDER
    without = compile_model(build_mjcf(ARM, DYN.with_payload(0.0)))
    assert sum(without.body_mass) == pytest.approx(sum(model.body_mass) - 2.0)


def _overlay(tmp_path, text):
    path = tmp_path / "arm.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "text, field",
    [
        ("[dynamics.bodies.bar]\nmass_kg = -0.6\n", "dynamics.bodies.bar.mass_kg"),
        ("[dynamics.bodies.link2]\nmass_kg = nan\n", "dynamics.bodies.link2.mass_kg"),
        ("[dynamics.axes.joint3]\npeak_torque_nm = 0.1\n", "dynamics.axes.joint3.peak_torque_nm"),
        ("[dynamics.axes.slider1]\nbrake = 1\n", "dynamics.axes.slider1.brake"),
        ("[dynamics.axes.wrist]\ngear_ratio = 3.0\n", "dynamics.axes.wrist"),
        ("[dynamics]\npayload_offset_m = [0.0, 0.1]\n", "dynamics.payload_offset_m"),
        ("[dynamics]\npayload_kg = 40.0\n", "dynamics.payload_kg"),
        ("[dynamics]\ntimestep_s = 0.002\n", "dynamics.timestep_s"),
        (
            "[dynamics.axes.slider2]\nbrake_torque_nm = 1.0\n",
            "dynamics.axes.slider2.brake_torque_nm",
        ),
    ],
)
def test_bad_dynamics_values_name_the_field(tmp_path, text, field):
    with pytest.raises(ConfigError) as err:
        load_dynamics(ARM, _overlay(tmp_path, text))
    assert err.value.field == field


def test_geometry_loader_accepts_the_dynamics_section(tmp_path):
    assert load_arm_model(_overlay(tmp_path, "[dynamics]\npayload_kg = 1.0\n")).d1_m == ARM.d1_m


def test_a_model_mujoco_rejects_names_mujocos_message_and_the_field():
    bad = replace(DYN, bodies={**DYN.bodies, "bar": replace(DYN.bodies["bar"], mass_kg=1e-30)})
    with pytest.raises(ModelError) as err:
        compile_model(build_mjcf(ARM, bad))
    assert err.value.field == "dynamics.bodies.bar"
    assert "mass and inertia of moving bodies" in err.value.message
