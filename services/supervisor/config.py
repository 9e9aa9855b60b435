"""The supervisor's configuration (`supervisor.toml`): packaged defaults overlaid with
`--supervisor-config FILE` or $SUPERVISOR_CONFIG. Problems are ConfigErrors naming the field.
Every value comes from the file (the packaged one holds them all): the dataclass has no
defaults of its own to disagree with it."""

from __future__ import annotations

import os
from dataclasses import dataclass

from common.config import load_overlaid_toml
from common.errors import ConfigError
from common.fields import config_positive, config_value, text_list

ENV_VAR = "SUPERVISOR_CONFIG"


@dataclass(frozen=True)
class SupervisorConfig:
    required_services: tuple[str, ...]
    mode_period_s: float
    command_timeout_s: float
    homing_timeout_s: float
    first_state_wait_s: float  # for the first joint state before the first mode
    max_age_s: float  # stamped inputs: the window around the receiver's clock
    max_lead_s: float


_SECONDS = {
    "mode_period_s": "timing.mode_period_s",
    "command_timeout_s": "timing.command_timeout_s",
    "homing_timeout_s": "timing.homing_timeout_s",
    "first_state_wait_s": "timing.first_state_wait_s",
    "max_age_s": "inputs.max_age_s",
    "max_lead_s": "inputs.max_lead_s",
}
_service_names = text_list(error=ConfigError)


def supervisor_config_from_dict(data: dict) -> SupervisorConfig:
    required = config_value(data, "services.required", _service_names)
    for i, name in enumerate(required):
        if not name or "/" in name:
            raise ConfigError(f"services.required[{i}]", f"expected a service name, got {name!r}")
    if "supervisor" in required:
        raise ConfigError(
            "services.required", "the supervisor cannot watch itself (the bridge watches it)"
        )
    seconds = {name: config_value(data, path, config_positive) for name, path in _SECONDS.items()}
    return SupervisorConfig(required_services=required, **seconds)


def load_supervisor_config(path: str | os.PathLike | None = None) -> SupervisorConfig:
    data = load_overlaid_toml(
        "services.supervisor", "supervisor.toml", path or os.environ.get(ENV_VAR)
    )
    return supervisor_config_from_dict(data)
