"""The supervisor's configuration (`supervisor.toml`): packaged defaults overlaid with
`--supervisor-config FILE` or $SUPERVISOR_CONFIG. Problems are ConfigErrors naming the field."""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

from common.config import load_overlaid_toml
from common.errors import ConfigError

ENV_VAR = "SUPERVISOR_CONFIG"


@dataclass(frozen=True)
class SupervisorConfig:
    required_services: tuple[str, ...] = ("motor_bridge", "trajectory", "kinematics")
    mode_period_s: float = 1.0
    command_timeout_s: float = 5.0
    homing_timeout_s: float = 180.0
    first_state_wait_s: float = 1.0     # for the first joint state before the first mode
    max_age_s: float = 1.0              # stamped inputs: the window around the receiver's clock
    max_lead_s: float = 0.5


def _seconds(data: dict, key: str, section: str = "timing") -> float:
    value = data.get(section, {}).get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{section}.{key}", f"expected a number of seconds > 0, got {value!r}")
    return float(value)


def supervisor_config_from_dict(data: dict) -> SupervisorConfig:
    required = data.get("services", {}).get("required")
    if not isinstance(required, list) or not all(isinstance(n, str) and n and "/" not in n for n in required):
        raise ConfigError("services.required", f"expected a list of service names, got {required!r}")
    if "supervisor" in required:
        raise ConfigError("services.required", "the supervisor cannot watch itself (the bridge watches it)")
    timing = (_seconds(data, k) for k in ("mode_period_s", "command_timeout_s", "homing_timeout_s",
                                          "first_state_wait_s"))
    window = (_seconds(data, k, "inputs") for k in ("max_age_s", "max_lead_s"))
    return SupervisorConfig(tuple(required), *timing, *window)


def load_supervisor_config(path: str | os.PathLike | None = None) -> SupervisorConfig:
    data = load_overlaid_toml("services.supervisor", "supervisor.toml", path or os.environ.get(ENV_VAR))
    return supervisor_config_from_dict(data)
