"""`armctl model export` and `armctl sim render` (issue 15): the MJCF loads in MuJoCo, the URDF
is the same arm (joints, limits, kinematics), and a PNG is rendered headless."""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armctl import model_cmd, sim_cmd
from common.config import JOINT_NAMES, load_arm_model
from common.errors import ConfigError
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.model.dynamics import load_dynamics
from hybrid_arm.model.mjcf import linkage_angle

ARM = load_arm_model()
WORLD = Path(__file__).parents[1] / "config" / "world.toml"
DYN = load_dynamics(ARM)
KIN = ArmKinematics(ARM)


def _run(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="armctl")
    sub = parser.add_subparsers(dest="command", required=True)
    model_cmd.add_parser(sub)
    sim_cmd.add_parser(sub)
    args = parser.parse_args(argv)
    return args.run(args)


@pytest.fixture(scope="module")
def urdf(tmp_path_factory):
    path = tmp_path_factory.mktemp("urdf") / "arm.urdf"
    assert _run("model", "export", "--urdf", str(path)) == 0
    return ET.parse(path).getroot()


def test_the_exported_mjcf_loads_in_mujoco(tmp_path):
    path = tmp_path / "arm.xml"
    assert _run("model", "export", "--mjcf", str(path), "--payload", "1.5") == 0
    model = mujoco.MjModel.from_xml_path(str(path))
    assert [model.actuator(i).name for i in range(model.nu)] == list(JOINT_NAMES)
    assert model.body("payload").mass[0] == pytest.approx(1.5)


def test_the_urdf_has_the_models_joints_and_limits(urdf):
    joints = {j.get("name"): j for j in urdf.iter("joint")}
    movable = {n for n, j in joints.items() if j.get("type") != "fixed"}
    assert movable == set(JOINT_NAMES) | {"bar1", "platform", "bar2"}
    for name in JOINT_NAMES:
        lim, limit = ARM.joints[name], joints[name].find("limit")
        assert joints[name].get("type") == ("prismatic" if lim.prismatic else "revolute")
        assert float(limit.get("lower")) == lim.min_position
        assert float(limit.get("upper")) == lim.max_position
        assert float(limit.get("velocity")) == lim.max_velocity
        assert float(limit.get("effort")) == pytest.approx(DYN.axes[name].peak_effort)
    links = {link.get("name") for link in urdf.iter("link")}
    assert {j.find("parent").get("link") for j in joints.values()} <= links
    assert {j.find("child").get("link") for j in joints.values()} <= links


def _rot(axis, angle):
    x, y, z = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    c, s, k = math.cos(angle), math.sin(angle), 1 - math.cos(angle)
    return np.array(
        [
            [c + x * x * k, x * y * k - z * s, x * z * k + y * s],
            [y * x * k + z * s, c + y * y * k, y * z * k - x * s],
            [z * x * k - y * s, z * y * k + x * s, c + z * z * k],
        ]
    )


def _urdf_tool(urdf, values: dict) -> np.ndarray:
    """The tool's position by walking the URDF's joints from the tool link up to the world."""
    by_child = {j.find("child").get("link"): j for j in urdf.iter("joint")}
    link, t = "tool", np.eye(4)
    while link in by_child:
        j = by_child[link]
        origin = j.find("origin")
        roll, pitch, yaw = map(float, origin.get("rpy").split())
        step = np.eye(4)
        step[:3, :3] = _rot((0, 0, 1), yaw) @ _rot((0, 1, 0), pitch) @ _rot((1, 0, 0), roll)
        step[:3, 3] = [float(v) for v in origin.get("xyz").split()]
        motion = np.eye(4)
        if j.get("type") != "fixed":
            axis = [float(v) for v in j.find("axis").get("xyz").split()]
            q = values[j.get("name")]
            if j.get("type") == "prismatic":
                motion[:3, 3] = np.asarray(axis) * q
            else:
                motion[:3, :3] = _rot(axis, q)
        t = step @ motion @ t
        link = j.find("parent").get("link")
    assert link == "world"
    return t[:3, 3]


@settings(max_examples=40, deadline=None)
@given(
    st.floats(0.10, 0.80),
    st.floats(-2.9, 2.9),
    st.floats(-2.7, 2.7),
    st.floats(-2.9, 2.9),
    st.floats(-3.1, 3.1),
)
def test_the_urdf_is_the_same_arm_as_the_kinematics(urdf, spacing, j1, j2, j3, j4):
    q = np.array([0.2, 0.2 + spacing, j1, j2, j3, j4])
    beta = linkage_angle(ARM, q[0], q[1])
    values = dict(zip(JOINT_NAMES, q), bar1=beta, platform=-beta, bar2=-beta)
    np.testing.assert_allclose(_urdf_tool(urdf, values), KIN.fk(q)[0][0], atol=1e-9)


def test_bad_input_names_the_option(tmp_path):
    with pytest.raises(ConfigError) as err:
        _run("model", "export", "--mjcf", str(tmp_path / "a.xml"), "--payload", "nan")
    assert err.value.field == "--payload"
    with pytest.raises(ConfigError) as err:
        _run("model", "export", "--mjcf", str(tmp_path / "a.xml"), "--payload", "60")
    assert err.value.field == "dynamics.payload_kg"
    with pytest.raises(ConfigError) as err:
        _run("model", "export", "--urdf", str(tmp_path / "no" / "such" / "dir.urdf"))
    assert err.value.field == "--urdf"
    with pytest.raises(ConfigError) as err:
        _run(
            "sim",
            "render",
            "--out",
            str(tmp_path / "x.png"),
            "--joints",
            "0.5",
            "0.52",
            "0",
            "0",
            "0",
            "0",
        )
    assert err.value.field == "--joints"


RENDER = """
import argparse, sys
from armctl import sim_cmd
parser = argparse.ArgumentParser(prog="armctl")
sim_cmd.add_parser(parser.add_subparsers(dest="command", required=True))
args = parser.parse_args(sys.argv[1:])
sys.exit(args.run(args))
"""


def test_render_writes_a_png_headless(tmp_path):
    """In a fresh process (MuJoCo picks its GL backend on import), without a display."""
    out = tmp_path / "twin.png"
    env = {
        k: v for k, v in os.environ.items() if k not in ("DISPLAY", "MUJOCO_GL", "WAYLAND_DISPLAY")
    }
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            RENDER,
            "sim",
            "render",
            "--out",
            str(out),
            "--width",
            "320",
            "--world",
            str(WORLD),
            "--height",
            "240",
            "--joints",
            "0.3",
            "0.8",
            "0.6",
            "-0.4",
            "0.9",
            "0",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert done.returncode == 0, done.stderr
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert (width, height) == (320, 240)
