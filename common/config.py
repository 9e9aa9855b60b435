"""The arm model configuration: one TOML file, SI units, validated on load.

`load_arm_model()` reads the packaged defaults (`common/arm_model.toml`) and lays over them the
file named by `path` or by the environment variable `ARM_MODEL_CONFIG`, so a file need only
hold what it changes. Every problem is a `ConfigError` naming the dotted field.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from common.errors import ConfigError
from common.fields import config_number, config_positive, config_value, table

JOINT_NAMES = ("slider1", "slider2", "joint1", "joint2", "joint3", "joint4")
PRISMATIC = frozenset({"slider1", "slider2"})
ENV_VAR = "ARM_MODEL_CONFIG"

_UNITS = {True: ("m", "m_s", "m_s2", "m_s3"), False: ("rad", "rad_s", "rad_s2", "rad_s3")}


@dataclass(frozen=True)
class JointLimits:
    """Limits of one joint in SI units (m or rad, per second, ...)."""

    name: str
    prismatic: bool
    min_position: float
    max_position: float
    max_velocity: float
    max_acceleration: float
    max_jerk: float


@dataclass(frozen=True)
class ArmModel:
    """Geometry and limits of the arm. Lengths in m, angles in rad."""

    d1_m: float = 0.393
    d2_m: float = 0.160
    d3_m: float = 0.145
    d4_m: float = 0.118
    rail_length_m: float = 1.212
    h_m: float = 0.060
    e1_m: float = 0.050
    e2_m: float = 0.060
    e3_m: float = 0.0
    e4_m: float = 0.0
    carriage_width_m: float = 0.090
    carriage_min_gap_m: float = 0.010
    min_link_angle_rad: float = math.radians(10.0)
    joints: dict[str, JointLimits] = field(default_factory=dict)
    max_batch: int = 100_000
    min_step_m: float = 1e-4
    default_step_m: float = 1e-3

    @property
    def min_carriage_spacing_m(self) -> float:
        """Smallest slider2 - slider1 (centre to centre) the carriages allow."""
        return self.carriage_width_m + self.carriage_min_gap_m

    @property
    def max_carriage_spacing_m(self) -> float:
        """Largest slider2 - slider1 before the linkage is flatter than min_link_angle_rad."""
        return self.e2_m + 2.0 * self.d1_m * math.cos(self.min_link_angle_rad)

    def limits_array(self) -> tuple[list[float], list[float]]:
        """(lower, upper) position limits in joint order."""
        return (
            [self.joints[n].min_position for n in JOINT_NAMES],
            [self.joints[n].max_position for n in JOINT_NAMES],
        )

    def as_dict(self) -> dict:
        """A plain dict of the model, for recording alongside logs."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "joints"}
        d["joints"] = {n: vars(j).copy() for n, j in self.joints.items()}
        return d


def _number(data: dict, path: str, positive: bool = False) -> float:
    return config_value(data, path, config_positive if positive else config_number)


def _joint(name: str, data: dict) -> JointLimits:
    where = f"joints.{name}"
    prismatic = name in PRISMATIC
    pos, vel, acc, jerk = _UNITS[prismatic]
    limits = JointLimits(
        name=name,
        prismatic=prismatic,
        min_position=_number(data, f"{where}.min_position_{pos}"),
        max_position=_number(data, f"{where}.max_position_{pos}"),
        max_velocity=_number(data, f"{where}.max_velocity_{vel}", positive=True),
        max_acceleration=_number(data, f"{where}.max_acceleration_{acc}", positive=True),
        max_jerk=_number(data, f"{where}.max_jerk_{jerk}", positive=True),
    )
    if limits.min_position >= limits.max_position:
        raise ConfigError(f"{where}.min_position_{pos}", "must be below max_position")
    if not prismatic and (
        limits.min_position < -math.pi - 1e-12 or limits.max_position > math.pi + 1e-12
    ):
        raise ConfigError(f"{where}", "revolute limits must lie within [-pi, pi]")
    return limits


_GEOMETRY = ("d1_m", "d2_m", "d3_m", "d4_m", "rail_length_m", "h_m", "e1_m", "e2_m", "e3_m", "e4_m")


def arm_model_from_dict(data: dict) -> ArmModel:
    """Build and validate an ArmModel from the TOML structure."""
    geometry = {
        k: _number(data, f"geometry.{k}", positive=k.startswith("d") or k == "rail_length_m")
        for k in _GEOMETRY
    }
    carriage = dict(
        carriage_width_m=_number(data, "carriage.width_m", positive=True),
        carriage_min_gap_m=_number(data, "carriage.min_gap_m"),
        min_link_angle_rad=_number(data, "carriage.min_link_angle_rad"),
    )
    joints_table = config_value(data, "joints", table)
    for name in joints_table:
        if name not in JOINT_NAMES:
            raise ConfigError(
                f"joints.{name}", f"unknown joint; expected one of {', '.join(JOINT_NAMES)}"
            )
    joints = {name: _joint(name, data) for name in JOINT_NAMES}
    model = ArmModel(
        **geometry,
        **carriage,
        joints=joints,
        max_batch=int(_number(data, "ik.max_batch", positive=True)),
        min_step_m=_number(data, "ik.min_step_m", positive=True),
        default_step_m=_number(data, "ik.default_step_m", positive=True),
    )
    _check_consistency(model)
    return model


def _check_consistency(m: ArmModel) -> None:
    if not 0.0 <= m.min_link_angle_rad < math.pi / 2:
        raise ConfigError("carriage.min_link_angle_rad", "must be in [0, pi/2)")
    if m.carriage_min_gap_m < 0:
        raise ConfigError("carriage.min_gap_m", "must be >= 0")
    if m.min_carriage_spacing_m < m.e2_m:
        raise ConfigError(
            "carriage.width_m", "width + min_gap must be at least e2_m (links would cross)"
        )
    if m.min_carriage_spacing_m >= m.max_carriage_spacing_m:
        raise ConfigError("carriage.width_m", "carriages leave no room for the split")
    half = m.carriage_width_m / 2
    for name in PRISMATIC:
        j = m.joints[name]
        if j.min_position < half - 1e-12 or j.max_position > m.rail_length_m - half + 1e-12:
            raise ConfigError(
                f"joints.{name}",
                f"carriage centre range must lie within "
                f"[{half:g}, {m.rail_length_m - half:g}] m (rail minus half a carriage)",
            )
    if m.default_step_m < m.min_step_m:
        raise ConfigError("ik.default_step_m", "must be >= ik.min_step_m")


def _merged(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        out[key] = (
            _merged(base[key], value)
            if isinstance(value, dict) and isinstance(base.get(key), dict)
            else value
        )
    return out


def load_overlaid_toml(package: str, name: str, path: str | os.PathLike | None) -> dict:
    """A packaged TOML file's tables, with the file at `path` (if any) laid over them."""
    data = tomllib.loads(resources.files(package).joinpath(name).read_text())
    if path:
        try:
            data = _merged(data, tomllib.loads(Path(path).read_text()))
        except OSError as exc:
            raise ConfigError(str(path), f"cannot read: {exc.strerror}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(str(path), f"not valid TOML: {exc}") from exc
    return data


def load_arm_model(path: str | os.PathLike | None = None) -> ArmModel:
    """The packaged defaults, overlaid with `path` or $ARM_MODEL_CONFIG when given."""
    return arm_model_from_dict(
        load_overlaid_toml("common", "arm_model.toml", path or os.environ.get(ENV_VAR))
    )
