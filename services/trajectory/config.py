"""The trajectory service's configuration (`trajectory.toml`), loaded like the arm model:
packaged defaults overlaid with `--trajectory-config FILE`. Problems are ConfigErrors naming
the dotted field."""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields

from common.config import load_overlaid_toml
from common.errors import ConfigError

ENV_VAR = "TRAJECTORY_CONFIG"


@dataclass(frozen=True)
class TrajectoryConfig:
    rate_hz: float = 500.0
    lead_s: float = 0.06
    tail_s: float = 0.1
    state_timeout_s: float = 0.2
    resume_tolerance_m: float = 0.002
    realtime_priority: int = 10
    supervisor_required: bool = False
    mode_timeout_s: float = 3.0
    supervisor_check_source: bool = True
    max_speed_m_s: float = 1.5
    max_acceleration_m_s2: float = 5.0
    max_jerk_m_s3: float = 50.0
    max_angular_speed_rad_s: float = 3.0
    max_angular_acceleration_rad_s2: float = 10.0
    max_angular_jerk_rad_s3: float = 100.0
    min_sin_joint3: float = 0.035
    min_cos_joint1: float = 0.035
    settle_tolerance_m: float = 0.002
    settle_tolerance_rad: float = 0.01
    settle_timeout_s: float = 1.5
    duck_clearance_m: float = 0.01
    odom_timeout_s: float = 0.5
    rail_margin_m: float = 0.005
    deadman_timeout_s: float = 0.25
    clock_lead_s: float = 0.1
    planning_sample_cap: int = 60_000
    planning_handover_s: float = 0.3

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


# (table, key in the file, field of TrajectoryConfig)
_LAYOUT = [
    ("stream", "rate_hz", "rate_hz"), ("stream", "lead_s", "lead_s"), ("stream", "tail_s", "tail_s"),
    ("stream", "state_timeout_s", "state_timeout_s"), ("stream", "resume_tolerance_m", "resume_tolerance_m"),
    ("stream", "realtime_priority", "realtime_priority"),
    ("supervisor", "required", "supervisor_required"), ("supervisor", "mode_timeout_s", "mode_timeout_s"),
    ("supervisor", "check_source", "supervisor_check_source"),
    *[("cartesian", f.name, f.name) for f in fields(TrajectoryConfig) if f.name.startswith("max_")],
    ("checks", "min_sin_joint3", "min_sin_joint3"), ("checks", "min_cos_joint1", "min_cos_joint1"),
    ("checks", "settle_tolerance_m", "settle_tolerance_m"), ("checks", "settle_tolerance_rad", "settle_tolerance_rad"),
    ("checks", "settle_timeout_s", "settle_timeout_s"),
    ("duck", "clearance_m", "duck_clearance_m"),
    ("hold_pose", "odom_timeout_s", "odom_timeout_s"), ("hold_pose", "rail_margin_m", "rail_margin_m"),
    ("teleop", "deadman_timeout_s", "deadman_timeout_s"),
    ("inputs", "clock_lead_s", "clock_lead_s"),
    ("planning", "sample_cap", "planning_sample_cap"), ("planning", "handover_s", "planning_handover_s"),
]
_MAY_BE_ZERO = {"tail_s", "resume_tolerance_m", "duck_clearance_m", "rail_margin_m", "min_sin_joint3", "min_cos_joint1"}


def trajectory_config_from_dict(data: dict) -> TrajectoryConfig:
    values = {}
    for table, key, name in _LAYOUT:
        where = f"{table}.{key}"
        section = data.get(table, {})
        if key not in section:
            raise ConfigError(where, "missing")
        value = section[key]
        if name in ("supervisor_required", "supervisor_check_source"):
            if not isinstance(value, bool):
                raise ConfigError(where, f"expected true or false, got {value!r}")
        elif name == "realtime_priority":
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 99:
                raise ConfigError(where, f"expected an integer in 0..99, got {value!r}")
        elif name == "planning_sample_cap":
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 10_000_000:
                raise ConfigError(where, f"expected an integer in 1..10000000, got {value!r}")
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(where, f"expected a finite number, got {value!r}")
            if value < 0 or (value == 0 and name not in _MAY_BE_ZERO):
                raise ConfigError(where, f"must be > 0, got {value!r}")
            value = float(value)
        values[name] = value
    config = TrajectoryConfig(**values)
    if config.lead_s < 2 * config.period_s:
        raise ConfigError("stream.lead_s", f"must be at least two periods ({2 * config.period_s:g} s)")
    for name in ("min_sin_joint3", "min_cos_joint1"):
        if getattr(config, name) >= 1:
            raise ConfigError(f"checks.{name}", "must be below 1")
    return config


def load_trajectory_config(path: str | os.PathLike | None = None) -> TrajectoryConfig:
    data = load_overlaid_toml("services.trajectory", "trajectory.toml", path or os.environ.get(ENV_VAR))
    return trajectory_config_from_dict(data)
