"""The supervisor's and the recorder's config files, and the shared validators of
common/fields.py used with ConfigError: every problem names the dotted field."""

from __future__ import annotations

import pytest

from common.errors import ConfigError, MessageError
from common.fields import config_positive, config_value, number, text_list
from services.recorder.config import load_recorder_config
from services.supervisor.config import load_supervisor_config


def test_the_packaged_files_load_with_every_value():
    sup = load_supervisor_config()
    assert sup.required_services == ("motor_bridge", "trajectory", "kinematics")
    assert sup.mode_period_s == 1.0 and sup.homing_timeout_s == 180.0 and sup.max_lead_s == 0.5
    rec = load_recorder_config()
    assert rec.output_dir == "logs" and rec.flush_period_s == 0.05 and rec.report_period_s == 1.0


@pytest.mark.parametrize(
    "text, field",
    [
        ("[timing]\nmode_period_s = 0\n", "timing.mode_period_s"),
        ("[timing]\ncommand_timeout_s = 'soon'\n", "timing.command_timeout_s"),
        ("[timing]\nhoming_timeout_s = true\n", "timing.homing_timeout_s"),
        ("[inputs]\nmax_age_s = -1.0\n", "inputs.max_age_s"),
        ("[inputs]\nmax_lead_s = nan\n", "inputs.max_lead_s"),
        ("[services]\nrequired = 'trajectory'\n", "services.required"),
        ("[services]\nrequired = ['trajectory', 3]\n", "services.required[1]"),
        ("[services]\nrequired = ['trajectory', 'a/b']\n", "services.required[1]"),
        ("[services]\nrequired = ['supervisor']\n", "services.required"),
        ("timing = 3\n", "timing"),
    ],
)
def test_supervisor_config_errors_name_the_field(tmp_path, text, field):
    path = tmp_path / "supervisor.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_supervisor_config(path)
    assert err.value.field == field


@pytest.mark.parametrize(
    "text, field",
    [
        ("[output]\ndir = ''\n", "output.dir"),
        ("[output]\ndir = 5\n", "output.dir"),
        ("[flush]\nperiod_s = 0\n", "flush.period_s"),
        ("[rotate]\nmax_size_mb = -5\n", "rotate.max_size_mb"),
        ("[rotate]\nmax_duration_s = inf\n", "rotate.max_duration_s"),
        ("[report]\nperiod_s = [1]\n", "report.period_s"),
    ],
)
def test_recorder_config_errors_name_the_field(tmp_path, text, field):
    path = tmp_path / "recorder.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_recorder_config(path)
    assert err.value.field == field


def test_one_validator_serves_messages_and_config_files():
    with pytest.raises(MessageError, match="speed: expected >= 0"):
        number(0.0)("speed", -1)
    with pytest.raises(ConfigError, match="cycle.rate_hz: expected > 0"):
        config_value({"cycle": {"rate_hz": 0}}, "cycle.rate_hz", config_positive)
    with pytest.raises(ConfigError, match=r"a.names\[1\]: expected a string"):
        config_value({"a": {"names": ["x", 2]}}, "a.names", text_list(error=ConfigError))


def test_config_value_missing_and_default():
    with pytest.raises(ConfigError) as err:
        config_value({"a": {}}, "a.b", config_positive)
    assert err.value.field == "a.b" and err.value.message == "missing"
    assert config_value({}, "a.b", config_positive, default=None) is None
    with pytest.raises(ConfigError) as err:
        config_value({"a": [1]}, "a.b", config_positive)
    assert err.value.field == "a"
