"""The arm model configuration and the contract's messages: validation names the field."""

import math
import tomllib

import msgpack
import pytest

from common.config import JOINT_NAMES, arm_model_from_dict, load_arm_model
from common.errors import ConfigError, MessageError
from common.keys import Keys
from common.messages import (
    IKRequest,
    JointState,
    ModeRequest,
    MotionGoal,
    MotionGoalReply,
    ToolState,
)
from tests.conftest import REPO

DEFAULTS = tomllib.loads((REPO / "common" / "arm_model.toml").read_text())


def with_change(path: str, value):
    data = tomllib.loads((REPO / "common" / "arm_model.toml").read_text())
    *parents, leaf = path.split(".")
    table = data
    for p in parents:
        table = table[p]
    if value is None:
        del table[leaf]
    else:
        table[leaf] = value
    return data


def test_defaults_are_the_papers_lengths_in_si():
    m = load_arm_model()
    assert (m.d1_m, m.d2_m, m.d3_m, m.d4_m, m.rail_length_m) == (0.393, 0.160, 0.145, 0.118, 1.212)
    assert tuple(m.joints) == JOINT_NAMES
    assert m.joints["slider1"].prismatic and not m.joints["joint1"].prismatic


@pytest.mark.parametrize(
    "path, value, field",
    [
        ("geometry.d1_m", None, "geometry.d1_m"),
        ("geometry.d2_m", -0.1, "geometry.d2_m"),
        ("geometry.h_m", "high", "geometry.h_m"),
        ("joints.joint1.max_position_rad", 4.0, "joints.joint1"),
        ("joints.slider1.max_position_m", 1.3, "joints.slider1"),
        ("joints.slider2.min_position_m", 2.0, "joints.slider2.min_position_m"),
        ("joints.joint2.max_jerk_rad_s3", 0, "joints.joint2.max_jerk_rad_s3"),
        ("carriage.min_link_angle_rad", 2.0, "carriage.min_link_angle_rad"),
    ],
)
def test_config_errors_name_the_field(path, value, field):
    with pytest.raises(ConfigError) as err:
        arm_model_from_dict(with_change(path, value))
    assert err.value.field == field


def test_unknown_joint_is_refused_and_a_custom_file_loads(tmp_path):
    data = with_change("joints.joint1.max_velocity_rad_s", 1.0)
    data["joints"]["joint7"] = dict(data["joints"]["joint1"])
    with pytest.raises(ConfigError, match="joints.joint7"):
        arm_model_from_dict(data)
    path = tmp_path / "arm.toml"
    path.write_text(
        (REPO / "common" / "arm_model.toml")
        .read_text()
        .replace("max_velocity_rad_s = 3.0", "max_velocity_rad_s = 2.5", 1)
    )
    assert load_arm_model(path).joints["joint1"].max_velocity == 2.5
    with pytest.raises(ConfigError, match="cannot read"):
        load_arm_model(tmp_path / "missing.toml")


def test_messages_round_trip_through_msgpack():
    state = JointState(
        stamp_ns=1,
        cycle=2,
        position=[0.1] * 6,
        velocity=[0] * 6,
        effort=[0] * 6,
        drive_state=["OPERATION ENABLED"] * 6,
    )
    again = JointState.from_bytes(state.to_bytes())
    assert again == state and isinstance(again.position, tuple) and again.position[0] == 0.1
    assert msgpack.unpackb(MotionGoalReply(goal_id="g", duration=None).to_bytes()) == {
        "goal_id": "g",
        "duration": None,
        "reason": "",
        "message": "",
    }


@pytest.mark.parametrize(
    "data, field",
    [
        ({}, "type"),
        ({"type": "fly"}, "type"),
        ({"type": "joint"}, "joints"),
        ({"type": "joint", "joints": [0] * 5}, "joints"),
        ({"type": "linear"}, "position"),
        ({"type": "linear", "position": [0, 0, 0], "orientation": [0, 0, 0, 2]}, "orientation"),
        ({"type": "reorient"}, "orientation"),
        ({"type": "duck", "under_height": 0.3}, "travel"),
        ({"type": "duck", "under_height": math.nan, "travel": 0.1}, "under_height"),
        ({"type": "stop", "speed_scale": 0}, "speed_scale"),
        ({"type": "stop", "speed_scale": 1.5}, "speed_scale"),
    ],
)
def test_motion_goal_errors_name_the_field(data, field):
    with pytest.raises(MessageError) as err:
        MotionGoal.from_dict(data)
    assert err.value.field == field


def test_a_motion_goal_takes_only_what_its_type_needs():
    goal = MotionGoal.from_dict({"type": "hold_pose", "extra": 1})
    assert goal.type == "hold_pose" and goal.speed_scale == 1.0 and goal.joints is None
    assert (
        ToolState.from_dict(
            {"stamp_ns": 5, "position": [0, 0, 0], "orientation": [0, 0, 0, 1], "extra": 1}
        ).stamp_ns
        == 5
    )


@pytest.mark.parametrize(
    "data, field",
    [
        ({}, "position"),
        ({"position": "abc", "pitch": 0}, "position"),
        ({"position": [1, 2], "pitch": 0}, "position"),
        ({"position": [1, 2, math.nan], "pitch": 0}, "position[2]"),
        ({"position": [1, 2, math.inf], "pitch": 0}, "position[2]"),
        ({"position": [1, True, 3], "pitch": 0}, "position[1]"),
        ({"position": [1, 2, 3]}, "orientation"),
        ({"position": [1, 2, 3], "pitch": 0, "orientation": [0, 0, 0, 1]}, "orientation"),
        ({"position": [1, 2, 3], "orientation": [0, 0, 0, 2]}, "orientation"),
        ({"position": [1, 2, 3], "pitch": 2.0}, "pitch"),
        ({"position": [1, 2, 3], "pitch": 0, "seed": [0] * 5}, "seed"),
        ({"position": [1, 2, 3], "pitch": 0, "max_solutions": 0}, "max_solutions"),
        ({"position": [1, 2, 3], "pitch": 0, "step": -1}, "step"),
        ({"position": [1, 2, 3], "orientation": [0, 0, 0, 1], "roll": 0.1}, "roll"),
    ],
)
def test_ik_request_errors_name_the_field(data, field):
    with pytest.raises(MessageError) as err:
        IKRequest.from_dict(data)
    assert err.value.field == field
    with pytest.raises(MessageError) as err:
        IKRequest.from_dict(data, prefix="poses[4].")
    assert err.value.field == f"poses[4].{field}"


def test_bad_payloads_are_bad_requests():
    with pytest.raises(MessageError, match="payload"):
        IKRequest.from_bytes(b"\xc1")
    with pytest.raises(MessageError, match="expected a map"):
        IKRequest.from_bytes(msgpack.packb([1, 2]))
    with pytest.raises(MessageError, match="request"):
        ModeRequest.from_dict({"request": "fly"})


def test_keys_live_under_a_configurable_root():
    assert Keys().ik == "arm/ik"
    k = Keys("robot7/arm/")
    assert (k.ik, k.alive("kinematics"), k.cmd_all) == (
        "robot7/arm/ik",
        "robot7/arm/alive/kinematics",
        "robot7/arm/cmd/**",
    )
    with pytest.raises(ValueError, match="root"):
        Keys("arm/*")


def test_a_file_need_only_hold_what_it_changes(tmp_path):
    path = tmp_path / "arm.toml"
    path.write_text("[geometry]\ne4_m = 0.05\n[joints.joint4]\nmax_velocity_rad_s = 2.0\n")
    m = load_arm_model(path)
    assert m.e4_m == 0.05 and m.joints["joint4"].max_velocity == 2.0 and m.d1_m == 0.393
    path.write_text("[geometry\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_arm_model(path)


@pytest.mark.parametrize(
    "text, field",
    [
        ("[stream]\nrate_hz = 0\n", "stream.rate_hz"),
        ("[stream]\nlead_s = 0.001\n", "stream.lead_s"),
        ("[supervisor]\nrequired = 1\n", "supervisor.required"),
        ("[cartesian]\nmax_speed_m_s = -1\n", "cartesian.max_speed_m_s"),
        ("[checks]\nmin_sin_joint3 = 1.5\n", "checks.min_sin_joint3"),
        ("[stream]\nrealtime_priority = 120\n", "stream.realtime_priority"),
    ],
)
def test_trajectory_config_errors_name_the_field(tmp_path, text, field):
    from services.trajectory.config import load_trajectory_config

    path = tmp_path / "trajectory.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_trajectory_config(path)
    assert err.value.field == field


def test_drive_states_are_the_bridge_s_cia402_names_and_nothing_else():
    from common.messages import DRIVE_STATES, JointState
    from services.motor_bridge.protocol import cia402

    assert set(DRIVE_STATES) == set(cia402.STATES)
    good = dict(stamp_ns=1, cycle=1, position=[0.0] * 6, velocity=[0.0] * 6, effort=[0.0] * 6)
    JointState(**good, drive_state=[cia402.FAULT] * 6)
    with pytest.raises(MessageError, match=r"drive_state\[2\]"):
        JointState(**good, drive_state=["FAULT", "FAULT", "OFFLINE", "FAULT", "FAULT", "FAULT"])
