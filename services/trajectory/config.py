"""The trajectory service's configuration (`trajectory.toml`), loaded like the arm model:
packaged defaults overlaid with `--trajectory-config FILE`. Problems are ConfigErrors naming
the dotted field."""

from __future__ import annotations

import os
from dataclasses import dataclass

from common.config import load_overlaid_toml
from common.errors import ConfigError
from common.fields import config_positive, config_value, flag, integer, number

ENV_VAR = "TRAJECTORY_CONFIG"


@dataclass(frozen=True)
class TrajectoryConfig:
    """Every value comes from the file (the packaged one holds them all): no defaults here to
    disagree with it."""

    rate_hz: float
    lead_s: float
    tail_s: float
    state_timeout_s: float
    resume_tolerance_m: float
    realtime_priority: int
    supervisor_required: bool
    mode_timeout_s: float
    supervisor_check_source: bool
    max_speed_m_s: float
    max_acceleration_m_s2: float
    max_jerk_m_s3: float
    max_angular_speed_rad_s: float
    max_angular_acceleration_rad_s2: float
    max_angular_jerk_rad_s3: float
    min_sin_joint3: float
    min_cos_joint1: float
    settle_tolerance_m: float
    settle_tolerance_rad: float
    settle_timeout_s: float
    duck_clearance_m: float
    odom_timeout_s: float
    rail_margin_m: float
    deadman_timeout_s: float
    clock_lead_s: float
    planning_sample_cap: int
    planning_handover_s: float

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


_positive = config_positive
_at_least_zero = number(0.0, error=ConfigError)
_flag = flag(error=ConfigError)
_CARTESIAN = (
    "max_speed_m_s",
    "max_acceleration_m_s2",
    "max_jerk_m_s3",
    "max_angular_speed_rad_s",
    "max_angular_acceleration_rad_s2",
    "max_angular_jerk_rad_s3",
)
# field of TrajectoryConfig -> (dotted path in the file, check)
_LAYOUT = {
    "rate_hz": ("stream.rate_hz", _positive),
    "lead_s": ("stream.lead_s", _positive),
    "tail_s": ("stream.tail_s", _at_least_zero),
    "state_timeout_s": ("stream.state_timeout_s", _positive),
    "resume_tolerance_m": ("stream.resume_tolerance_m", _at_least_zero),
    "realtime_priority": ("stream.realtime_priority", integer(0, 99, error=ConfigError)),
    "supervisor_required": ("supervisor.required", _flag),
    "mode_timeout_s": ("supervisor.mode_timeout_s", _positive),
    "supervisor_check_source": ("supervisor.check_source", _flag),
    **{name: (f"cartesian.{name}", _positive) for name in _CARTESIAN},
    "min_sin_joint3": ("checks.min_sin_joint3", _at_least_zero),
    "min_cos_joint1": ("checks.min_cos_joint1", _at_least_zero),
    "settle_tolerance_m": ("checks.settle_tolerance_m", _positive),
    "settle_tolerance_rad": ("checks.settle_tolerance_rad", _positive),
    "settle_timeout_s": ("checks.settle_timeout_s", _positive),
    "duck_clearance_m": ("duck.clearance_m", _at_least_zero),
    "odom_timeout_s": ("hold_pose.odom_timeout_s", _positive),
    "rail_margin_m": ("hold_pose.rail_margin_m", _at_least_zero),
    "deadman_timeout_s": ("teleop.deadman_timeout_s", _positive),
    "clock_lead_s": ("inputs.clock_lead_s", _positive),
    "planning_sample_cap": ("planning.sample_cap", integer(1, 10_000_000, error=ConfigError)),
    "planning_handover_s": ("planning.handover_s", _positive),
}


def trajectory_config_from_dict(data: dict) -> TrajectoryConfig:
    config = TrajectoryConfig(
        **{name: config_value(data, path, check) for name, (path, check) in _LAYOUT.items()}
    )
    if config.lead_s < 2 * config.period_s:
        raise ConfigError(
            "stream.lead_s", f"must be at least two periods ({2 * config.period_s:g} s)"
        )
    for name in ("min_sin_joint3", "min_cos_joint1"):
        if getattr(config, name) >= 1:
            raise ConfigError(f"checks.{name}", "must be below 1")
    return config


def load_trajectory_config(path: str | os.PathLike | None = None) -> TrajectoryConfig:
    data = load_overlaid_toml(
        "services.trajectory", "trajectory.toml", path or os.environ.get(ENV_VAR)
    )
    return trajectory_config_from_dict(data)
