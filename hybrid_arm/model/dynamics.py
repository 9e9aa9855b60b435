"""The `[dynamics]` section of the arm model: masses, payload, friction, transmissions, brakes.

Read from the same TOML as the geometry (`common/arm_model.toml`, overlaid by a file or
$ARM_MODEL_CONFIG) and validated on load: every problem is a `ConfigError` naming the dotted
field. Pure: no MuJoCo here.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace

from common.config import ENV_VAR, JOINT_NAMES, PRISMATIC, ArmModel, load_overlaid_toml
from common.errors import ConfigError

BODY_NAMES = ("carriage", "bar", "platform", "link1", "link2", "link3", "link4")
#: Which size keys each body's collision shape takes.
BODY_SIZES = {"carriage": ("height_m", "depth_m"), "platform": ("depth_m",)}


@dataclass(frozen=True)
class BodyDynamics:
    """One rigid body: its mass and the size of its collision shape (radius, or box sizes)."""

    mass_kg: float
    radius_m: float = 0.0
    height_m: float = 0.0
    depth_m: float = 0.0


@dataclass(frozen=True)
class AxisDynamics:
    """One axis's motor and transmission. Torques at the motor shaft; friction at the joint."""

    name: str
    prismatic: bool
    gear_ratio: float
    lead_m: float  # belt travel per pulley turn (carriages); 0 for joints
    rotor_inertia_kg_m2: float
    rated_torque_nm: float
    peak_torque_nm: float
    viscous: float  # N s/m or N m s/rad at the joint
    coulomb: float  # N or N m at the joint
    brake: bool  # a holding brake, engaged while the drive is disabled
    brake_torque_nm: float

    @property
    def motor_rad_per_unit(self) -> float:
        """Motor shaft radians per m (carriage) or rad (joint) of the axis."""
        return 2 * math.pi * self.gear_ratio / self.lead_m if self.prismatic else self.gear_ratio

    @property
    def armature(self) -> float:
        """The rotor's inertia reflected to the joint (kg or kg m^2)."""
        return self.rotor_inertia_kg_m2 * self.motor_rad_per_unit**2

    @property
    def peak_effort(self) -> float:
        """Largest force (N) or torque (N m) the motor can put on the joint."""
        return self.peak_torque_nm * self.motor_rad_per_unit


@dataclass(frozen=True)
class Dynamics:
    gravity_m_s2: float
    timestep_s: float
    payload_kg: float
    payload_offset_m: tuple[float, float, float]
    payload_radius_m: float
    rail_section_m: float
    floor_below_rail_m: float
    end_stop_length_m: float
    equality_time_constant_s: float
    bodies: dict[str, BodyDynamics] = field(default_factory=dict)
    axes: dict[str, AxisDynamics] = field(default_factory=dict)

    def with_payload(
        self,
        kg: float,
        offset_m: tuple[float, float, float] | None = None,
    ) -> Dynamics:
        return replace(self, payload_kg=kg, payload_offset_m=offset_m or self.payload_offset_m)

    def without_friction(self) -> Dynamics:
        """The same arm with no joint friction (for statics, where friction leaves a band)."""
        axes = {n: replace(a, viscous=0.0, coulomb=0.0) for n, a in self.axes.items()}
        return replace(self, axes=axes)

    def without_brakes(self) -> Dynamics:
        return replace(self, axes={n: replace(a, brake=False) for n, a in self.axes.items()})


def _number(
    table: dict, key: str, where: str, *, positive: bool = False, minimum: float | None = None
) -> float:
    path = f"{where}.{key}"
    if key not in table:
        raise ConfigError(path, "missing")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(path, f"expected a finite number, got {value!r}")
    if positive and value <= 0:
        raise ConfigError(path, f"must be > 0, got {value!r}")
    if minimum is not None and value < minimum:
        raise ConfigError(path, f"must be >= {minimum:g}, got {value!r}")
    return float(value)


def _table(data: dict, key: str, where: str) -> dict:
    value = data.get(key)
    if not isinstance(value, dict):
        raise ConfigError(f"{where}.{key}", "missing" if value is None else "expected a table")
    return value


def _body(name: str, table: dict) -> BodyDynamics:
    where = f"dynamics.bodies.{name}"
    sizes = BODY_SIZES.get(name, ("radius_m",))
    return BodyDynamics(
        mass_kg=_number(table, "mass_kg", where, positive=True),
        **{k: _number(table, k, where, positive=True) for k in sizes},
    )


def _axis(name: str, table: dict) -> AxisDynamics:
    where = f"dynamics.axes.{name}"
    prismatic = name in PRISMATIC
    friction_keys = (
        ("viscous_n_s_m", "coulomb_n") if prismatic else ("viscous_nm_s_rad", "coulomb_nm")
    )
    brake = table.get("brake")
    if not isinstance(brake, bool):
        raise ConfigError(
            f"{where}.brake",
            "missing" if brake is None else f"expected true or false, got {brake!r}",
        )
    axis = AxisDynamics(
        name=name,
        prismatic=prismatic,
        gear_ratio=_number(table, "gear_ratio", where, positive=True),
        lead_m=_number(table, "lead_m", where, positive=True) if prismatic else 0.0,
        rotor_inertia_kg_m2=_number(table, "rotor_inertia_kg_m2", where, minimum=0.0),
        rated_torque_nm=_number(table, "rated_torque_nm", where, positive=True),
        peak_torque_nm=_number(table, "peak_torque_nm", where, positive=True),
        viscous=_number(table, friction_keys[0], where, minimum=0.0),
        coulomb=_number(table, friction_keys[1], where, minimum=0.0),
        brake=brake,
        brake_torque_nm=_number(table, "brake_torque_nm", where, positive=brake, minimum=0.0),
    )
    if axis.peak_torque_nm < axis.rated_torque_nm:
        raise ConfigError(f"{where}.peak_torque_nm", "must be >= rated_torque_nm")
    return axis


def dynamics_from_dict(data: dict) -> Dynamics:
    """Build and validate the `[dynamics]` table (the whole TOML's `data["dynamics"]`)."""
    if not isinstance(data, dict):
        raise ConfigError("dynamics", "missing")
    w = "dynamics"
    offset = data.get("payload_offset_m")
    if (
        not isinstance(offset, list)
        or len(offset) != 3
        or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in offset
        )
    ):
        raise ConfigError(
            f"{w}.payload_offset_m", f"expected 3 finite numbers (m, tool frame), got {offset!r}"
        )
    bodies_t, axes_t = _table(data, "bodies", w), _table(data, "axes", w)
    for group, names, table in (("bodies", BODY_NAMES, bodies_t), ("axes", JOINT_NAMES, axes_t)):
        for name in table:
            if name not in names:
                raise ConfigError(
                    f"{w}.{group}.{name}", f"unknown; expected one of {', '.join(names)}"
                )
    dyn = Dynamics(
        gravity_m_s2=_number(data, "gravity_m_s2", w, minimum=0.0),
        timestep_s=_number(data, "timestep_s", w, positive=True),
        payload_kg=_number(data, "payload_kg", w, minimum=0.0),
        payload_offset_m=tuple(float(v) for v in offset),
        payload_radius_m=_number(data, "payload_radius_m", w, positive=True),
        rail_section_m=_number(data, "rail_section_m", w, positive=True),
        floor_below_rail_m=_number(data, "floor_below_rail_m", w, positive=True),
        end_stop_length_m=_number(data, "end_stop_length_m", w, positive=True),
        equality_time_constant_s=_number(data, "equality_time_constant_s", w, positive=True),
        bodies={n: _body(n, _table(bodies_t, n, f"{w}.bodies")) for n in BODY_NAMES},
        axes={n: _axis(n, _table(axes_t, n, f"{w}.axes")) for n in JOINT_NAMES},
    )
    return dyn


def check_dynamics(arm: ArmModel, dyn: Dynamics) -> None:
    """Consistency of the dynamics with the geometry: a rate of at least 2 kHz, a closed chain
    no stiffer than the integrator can follow, and motors (and brakes) that hold the arm with
    its payload where the load is worst."""
    if dyn.timestep_s > 0.0005 + 1e-12:
        raise ConfigError("dynamics.timestep_s", "must be <= 0.0005 (the twin steps at >= 2 kHz)")
    if dyn.equality_time_constant_s < 2 * dyn.timestep_s:
        raise ConfigError(
            "dynamics.equality_time_constant_s", "must be >= 2 timesteps (MuJoCo's stability limit)"
        )
    if dyn.floor_below_rail_m <= dyn.rail_section_m:
        raise ConfigError("dynamics.floor_below_rail_m", "the floor must lie below the rail beam")
    load = worst_carriage_load_n(arm, dyn)
    for name in PRISMATIC:
        axis = dyn.axes[name]
        if axis.peak_effort < load:
            raise ConfigError(
                "dynamics.payload_kg",
                f"{name}'s motor cannot hold the arm at its flattest linkage: "
                f"{load:.0f} N needed, {axis.peak_effort:.0f} N peak",
            )
        if axis.brake and axis.brake_torque_nm * axis.motor_rad_per_unit < load:
            raise ConfigError(f"dynamics.axes.{name}.brake_torque_nm", f"cannot hold {load:.0f} N")
    pitch = worst_pitch_torque_nm(arm, dyn)
    if dyn.axes["joint3"].peak_effort < pitch:
        raise ConfigError(
            "dynamics.payload_kg",
            f"joint3's motor cannot hold the payload level: "
            f"{pitch:.1f} N m needed, {dyn.axes['joint3'].peak_effort:.1f} N m peak",
        )


def mass_above_carriages_kg(dyn: Dynamics) -> float:
    """What the carriages lift: platform, the serial links, the payload."""
    b = dyn.bodies
    return b["platform"].mass_kg + sum(b[f"link{k}"].mass_kg for k in range(1, 5)) + dyn.payload_kg


def worst_carriage_load_n(arm: ArmModel, dyn: Dynamics) -> float:
    """Horizontal force each carriage must hold at the flattest linkage (virtual work: point C
    rises half / (2 lift) per metre of one carriage; each bar's centre half as much)."""
    half = (arm.max_carriage_spacing_m - arm.e2_m) / 2
    lift = math.sqrt(arm.d1_m**2 - half**2)
    mass = mass_above_carriages_kg(dyn) + dyn.bodies["bar"].mass_kg
    return mass * dyn.gravity_m_s2 * half / (2 * lift)


def worst_pitch_torque_nm(arm: ArmModel, dyn: Dynamics) -> float:
    """Joint 3's gravity torque with the roll axis horizontal (tool and payload at full lever)."""
    ox, oy, oz = dyn.payload_offset_m
    payload_lever = math.hypot(arm.d4_m + oz, math.hypot(ox, oy))
    tool = dyn.bodies["link4"].mass_kg * arm.d4_m
    return dyn.gravity_m_s2 * (dyn.payload_kg * payload_lever + tool)


def load_dynamics(arm: ArmModel, path: str | os.PathLike | None = None) -> Dynamics:
    """The `[dynamics]` of the packaged model overlaid with `path` or $ARM_MODEL_CONFIG, checked
    against the geometry `arm` (which should come from the same file)."""
    data = load_overlaid_toml("common", "arm_model.toml", path or os.environ.get(ENV_VAR))
    dyn = dynamics_from_dict(data.get("dynamics"))
    check_dynamics(arm, dyn)
    return dyn
