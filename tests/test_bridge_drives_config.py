"""bridge.toml for drives other than ours (issue 12): identity, units, commissioning writes,
CiA 402 options and an optional EDS, each refused at load with the axis and field named, so a
bad file never reaches a drive. Pure: no bus."""

import math
import subprocess
import sys

import canopen
import pytest

from common.config import load_overlaid_toml
from common.errors import ConfigError
from services.motor_bridge.commissioning import interpolation_period, unit_mismatch
from services.motor_bridge.config import bridge_config_from_dict
from services.motor_bridge.protocol import codecs
from tests.conftest import REPO


def config_with(**axes):
    """The packaged bridge.toml with per-axis tables laid over it."""
    data = load_overlaid_toml("services.motor_bridge", "bridge.toml", None)
    for name, table in axes.items():
        data["axes"][name].update(table)
    return bridge_config_from_dict(data)


def test_the_packaged_config_accepts_any_identity_and_homes_the_joints_with_37():
    config = config_with()
    for axis in config.axes.values():
        assert axis.drive.expected_identity == {}
    assert {config.axes[n].homing_method for n in ("joint1", "joint2", "joint3", "joint4")} == {37}


@pytest.mark.parametrize(
    "axis, table, field",
    [
        ("joint1", {"homing_method": 36}, "axes.joint1.homing_method"),
        ("joint2", {"identity": {"vendor_id": "ACME"}}, "axes.joint2.identity.vendor_id"),
        ("joint2", {"identity": {"product_code": 1.5}}, "axes.joint2.identity.product_code"),
        ("slider1", {"position_unit": "furlong"}, "axes.slider1.position_unit"),
        ("joint3", {"velocity_unit": "m/s"}, "axes.joint3.velocity_unit"),  # a joint turns
        ("joint4", {"quick_stop_option": 9}, "axes.joint4.quick_stop_option"),
        ("slider2", {"abort_connection_option": -1}, "axes.slider2.abort_connection_option"),
        ("joint1", {"commissioning": [[0x6092, 1, "u64", 1]]}, "axes.joint1.commissioning[0].type"),
        (
            "joint1",
            {"commissioning": [[0x6092, 1, "u8", 300]]},
            "axes.joint1.commissioning[0].value",
        ),
        ("joint1", {"interpolation_period": "yes"}, "axes.joint1.interpolation_period"),
        (
            "slider1",
            {"quick_stop_deceleration_m_s2": -5.0},
            "axes.slider1.quick_stop_deceleration_m_s2",
        ),
    ],
)
def test_bad_drive_settings_name_the_axis_and_field(axis, table, field):
    with pytest.raises(ConfigError) as info:
        config_with(**{axis: table})
    assert info.value.field == field, str(info.value)


def test_an_identity_as_hex_text_and_units_that_convert():
    config = config_with(
        slider1={
            "identity": {"vendor_id": "0xACE", "product_code": 0x402402},
            "position_unit": "um",
            "velocity_unit": "um/s",
        },
        joint1={"position_unit": "0.001deg", "velocity_unit": "rpm"},
    )
    s1, j1 = config.axes["slider1"], config.axes["joint1"]
    assert s1.drive.expected_identity == {1: 0xACE, 2: 0x402402}
    assert codecs.position_to_counts(s1, 0.25) == 250_000
    assert codecs.velocity_to_counts(s1, 0.1) == 100_000
    assert codecs.position_to_counts(j1, math.pi / 2) == 90_000
    # rpm of the motor: 1 rad/s at the joint through 50:1 is 50 / (2 pi) rev/s of the motor.
    assert codecs.velocity_to_counts(j1, 1.0) == round(50 / (2 * math.pi) * 60)


def test_the_drives_unit_objects_are_checked_against_the_configured_units():
    s1 = config_with(slider1={"position_unit": "um", "velocity_unit": "um/s"}).axes["slider1"].drive
    micrometre, per_second = 0xFA010000, 0xFA010300
    assert unit_mismatch(s1, "axes.slider1", 0x60A8, micrometre, False) is None
    assert unit_mismatch(s1, "axes.slider1", 0x60A9, per_second, True) is None
    problem = unit_mismatch(s1, "axes.slider1", 0x60A8, 0xFD010000, False)  # mm
    assert (
        "0x60A8" in problem and "0xFD010000" in problem and "axes.slider1.position_unit" in problem
    )
    counts = config_with().axes["slider1"].drive
    assert "position_unit" in unit_mismatch(counts, "axes.slider1", 0x60A8, micrometre, False)
    assert unit_mismatch(counts, "axes.slider1", 0x60A8, 0x00B50000, False) is None  # increments


def test_interpolation_period_is_the_cycle_period_in_milliseconds_where_exact():
    assert interpolation_period(0.002) == (2, -3)
    assert interpolation_period(0.01) == (10, -3)
    assert interpolation_period(0.0025) == (25, -4)  # 400 Hz
    assert interpolation_period(1 / 350) == (
        29,
        -4,
    )  # 2.857 ms: the nearest 0.1 ms that fits a byte


def test_the_master_node_id_must_not_be_a_drives():
    data = load_overlaid_toml("services.motor_bridge", "bridge.toml", None)
    data["cycle"]["master_node_id"] = 3
    with pytest.raises(ConfigError, match="cycle.master_node_id"):
        bridge_config_from_dict(data)
    data["cycle"].update(master_node_id=127, drive_watchdog_ms=15)
    with pytest.raises(ConfigError, match="cycle.drive_watchdog_ms"):
        bridge_config_from_dict(data)


def _eds(tmp_path, drop=()):
    """An EDS of the simulated drive (canopen writes it), without the objects in `drop`."""
    from services.motor_bridge.sim.dictionary import drive_object_dictionary

    od = drive_object_dictionary(3)
    for index in drop:
        del od.indices[index]
        del od.names[next(n for n, o in od.names.items() if o.index == index)]
    path = tmp_path / "drive.eds"
    canopen.export_od(od, str(path), doc_type="eds")
    return path


def test_an_eds_names_the_objects_and_must_hold_every_one_the_bridge_uses(tmp_path):
    good = _eds(tmp_path)
    config = config_with(joint1={"eds": str(good)})
    names = config.axes["joint1"].drive.object_names
    assert names[(0x6098, 0)] and (0x1016, 1) in names
    broken = tmp_path / "broken.eds"
    broken.write_text("[FileInfo]\nthis is not = an EDS\n[1000\n")
    with pytest.raises(ConfigError) as info:
        config_with(joint1={"eds": str(broken)})
    assert info.value.field == "axes.joint1.eds" and "does not parse" in str(info.value)
    lacking = _eds(tmp_path, drop=(0x1016,))
    with pytest.raises(ConfigError, match=r"axes.joint1.eds: .* lacks 0x1016:1"):
        config_with(joint1={"eds": str(lacking)})
    with pytest.raises(ConfigError, match="axes.joint1.eds: no such file"):
        config_with(joint1={"eds": str(tmp_path / "missing.eds")})


def test_the_bridge_refuses_a_bad_drive_setting_before_it_touches_a_bus(router, tmp_path):
    cfg = tmp_path / "bridge.toml"
    cfg.write_text("[axes.joint2]\nhoming_method = 99\n")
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
    assert out.returncode == 2, out.stderr[-2000:]
    assert "axes.joint2.homing_method" in out.stderr


def test_the_simulated_drives_shipped_eds_holds_everything_the_bridge_uses():
    """services/motor_bridge/sim/hybrid_arm_drive.eds, named relative to the package."""
    config = config_with(**{n: {"eds": "sim/hybrid_arm_drive.eds"} for n in ("slider1", "joint1")})
    for name in ("slider1", "joint1"):
        names = config.axes[name].drive.object_names
        assert names[(0x1016, 1)] and names[(0x6007, 0)] and names[(0x60C2, 1)], names
        # Naming a drive's EDS names that drive: its [DeviceInfo] identity is expected...
        assert config.axes[name].drive.expected_identity == {1: 0x5E1, 2: 0x402}
    # ... unless the axis gives one.
    config = config_with(
        joint1={"eds": "sim/hybrid_arm_drive.eds", "identity": {"vendor_id": 0xACE}}
    )
    assert config.axes["joint1"].drive.expected_identity == {1: 0xACE}


def test_a_can_interface_that_cannot_be_opened_is_one_line_and_exit_3(router):
    """No SocketCAN here (or no adapter, or the link down): the README promises one line, not a
    traceback."""
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.motor_bridge",
            "--connect",
            router,
            "--interface",
            "socketcan",
            "--channel",
            "nosuchcan0",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 3, out.stderr[-2000:]
    assert (
        "cannot open CAN socketcan channel nosuchcan0" in out.stderr
        and "is the interface up?" in out.stderr
    )
    assert "Traceback" not in out.stderr, out.stderr[-2000:]
