"""The arm as a MuJoCo model (MJCF), generated from the arm model and its `[dynamics]`.

Tree (frame A: x along the rail from its home end, z up, the rail axis at z = 0):

    world: floor, the mobile base, rail beam, end stops, obstacles
      carriage1 (slide "slider1")
        bar1 (hinge "bar1" about y at the lower pivot, height h)
          platform (hinge "platform" about y at upper gear axis 1)
            bar2 (hinge "bar2" about y at upper gear axis 2, e2 further along x)
            link1 (hinge "joint1" about z at point C) ... link4 (hinge "joint4"), site "tool" at P
      carriage2 (slide "slider2")

The loop closes with a `connect` equality (bar2's foot on carriage2's pivot) and the 1:1 meshed
gears with a joint equality (bar2 turns against the platform as the platform turns against
bar1: "bar2" = "platform"), which keeps the platform parallel to the rail. The serial part is
Table I in modified DH: each link's body is at Tx(a) Rx(alpha) of its parent, its hinge about
local z. Every joint's value (qpos) is the joint's coordinate of `ArmKinematics`: carriages
in frame A's x (the slides' `ref`), bar angles about y from vertical.

Each line of the XML remembers the configuration fields its values came from, so a model
MuJoCo rejects names the field (`compile_model`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from common.config import JOINT_NAMES, ArmModel
from common.errors import ConfigError
from hybrid_arm.model.dynamics import Dynamics

#: Where the model's reference configuration (qpos0) stands: the simulated drives' power-up pose.
HOME_JOINTS = (0.40, 0.80, 0.0, 0.0, 0.0, 0.0)
PASSIVE_JOINTS = ("bar1", "platform", "bar2")
#: Clearance between shapes that touch by construction (carriage on the rail, stops at the ends).
CLEARANCE_M = 0.002
OBSTACLE_PREFIX = "obstacle_"


@dataclass(frozen=True)
class Obstacle:
    """A fixed shape in frame A, turned by `quat_wxyz`: a box (size = half extents), a cylinder
    along its z (size = (radius, half length)) or a plane whose z is the normal, the solid
    behind it (size = MuJoCo's: half extents for drawing, 0 = infinite, grid spacing)."""

    name: str
    kind: str
    position_m: tuple[float, float, float]
    size_m: tuple[float, ...]
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Mjcf:
    xml: str
    fields: dict[int, tuple[str, ...]] = field(default_factory=dict)  # XML line -> source fields


class ModelError(ConfigError):
    """MuJoCo refused the generated model; `field` names the configuration value behind it."""


def linkage_angle(arm: ArmModel, slider1: float, slider2: float) -> float:
    """bar1's angle from vertical (about +y) with the carriages at slider1, slider2."""
    half = (slider2 - slider1 - arm.e2_m) / 2
    return math.atan2(half, math.sqrt(arm.d1_m**2 - half**2))


def _f(*values: float) -> str:
    return " ".join(repr(float(v)) for v in values)


def _quat_y(angle: float) -> str:
    return _f(math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0)


_QUAT_X90 = _f(math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)


class _Lines:
    def __init__(self) -> None:
        self.lines: list[str] = []
        self.fields: dict[int, tuple[str, ...]] = {}

    def add(self, text: str, *fields: str) -> None:
        self.lines.append(text)
        if fields:
            self.fields[len(self.lines)] = fields


def _el(tag: str, attrs: dict, open_: bool = False) -> str:
    """One XML element on one line: `<tag a="v" .../>`, or just its start tag when `open_`."""
    text = " ".join(f'{k}="{v}"' for k, v in attrs.items())
    return f"<{tag} {text}{'>' if open_ else '/>'}"


def _axis_joint(
    out: _Lines, dyn: Dynamics, arm: ArmModel, name: str, kind: str, extra: dict
) -> None:
    a, lim = dyn.axes[name], arm.joints[name]
    out.add(
        _el(
            "joint",
            dict(
                name=name,
                type=kind,
                **extra,
                range=_f(lim.min_position, lim.max_position),
                limited="false" if kind == "slide" else "true",
                armature=repr(a.armature),
                damping=repr(a.viscous),
                frictionloss=repr(a.coulomb),
                solreffriction=_f(2 * dyn.timestep_s, 1.0),
            ),
        ),
        f"dynamics.axes.{name}",
        f"joints.{name}",
    )


def _box(name: str, pos, size, material: str, **extra) -> str:
    return _el(
        "geom",
        dict(name=name, type="box", pos=_f(*pos), size=_f(*size), **extra, material=material),
    )


def _world(out: _Lines, arm: ArmModel, dyn: Dynamics, obstacles) -> None:
    rail, sec = arm.rail_length_m, dyn.rail_section_m
    floor = _f(rail / 2, 0, -dyn.floor_below_rail_m)
    out.add(
        _el(
            "geom",
            dict(name="floor", type="plane", pos=floor, size=_f(rail, 1.0, 0.05), material="floor"),
        ),
        "dynamics.floor_below_rail_m",
    )
    out.add(
        _box("rail", (rail / 2, 0, -sec / 2), (rail / 2, sec / 2, sec / 2), "rail"),
        "dynamics.rail_section_m",
        "geometry.rail_length_m",
    )
    base = dyn.floor_below_rail_m - sec  # the mobile base under the rail, down to the floor
    out.add(
        _box("base", (rail / 2, 0, -sec - base / 2), (rail / 2, 2 * sec, base / 2), "base"),
        "dynamics.floor_below_rail_m",
    )
    stop_len, top = dyn.end_stop_length_m, 0.8 * dyn.bodies["carriage"].height_m
    beyond = CLEARANCE_M + stop_len / 2
    for name, x in (("end_stop_home", -beyond), ("end_stop_far", rail + beyond)):
        size = (stop_len / 2, sec / 2, (top + sec) / 2)
        out.add(_box(name, (x, 0, (top - sec) / 2), size, "rail"), "dynamics.end_stop_length_m")
    for ob in obstacles:
        if len(ob.size_m) != {"box": 3, "cylinder": 2, "plane": 3}.get(ob.kind):
            raise ConfigError(
                f"obstacles.{ob.name}",
                "expected a box (3 half sizes), a cylinder "
                "(radius, half length) or a plane (3 sizes)",
            )
        out.add(
            _el(
                "geom",
                dict(
                    name=f"{OBSTACLE_PREFIX}{ob.name}",
                    type=ob.kind,
                    pos=_f(*ob.position_m),
                    size=_f(*ob.size_m),
                    quat=_f(*ob.quat_wxyz),
                    material="floor" if ob.kind == "plane" else "obstacle",
                ),
            ),
            f"obstacles.{ob.name}",
        )


def _carriage(out: _Lines, arm: ArmModel, dyn: Dynamics, index: int, x: float) -> None:
    c = dyn.bodies["carriage"]
    out.add(
        _el("body", dict(name=f"carriage{index}", pos=_f(x, 0, 0)), open_=True),
        "dynamics.bodies.carriage",
    )
    _axis_joint(out, dyn, arm, f"slider{index}", "slide", dict(axis="1 0 0", ref=repr(x)))
    out.add(
        _box(
            f"carriage{index}",
            (0, 0, c.height_m / 2 + CLEARANCE_M / 2),
            (arm.carriage_width_m / 2, c.depth_m / 2, c.height_m / 2),
            "carriage",
            mass=repr(c.mass_kg),
        ),
        "dynamics.bodies.carriage",
        "carriage.width_m",
    )


def _capsule(name: str, fromto, radius: float, mass: float, material: str) -> str:
    return _el(
        "geom",
        dict(
            name=name,
            type="capsule",
            fromto=_f(*fromto),
            size=repr(radius),
            mass=repr(mass),
            material=material,
        ),
    )


def _serial(out: _Lines, arm: ArmModel, dyn: Dynamics) -> None:
    b = dyn.bodies
    l3 = arm.d4_m / 2  # where the pitch body ends and the roll body begins, on the roll axis

    def link(k: int, pos: str, turned: bool, fromto: tuple) -> None:
        body = b[f"link{k}"]
        attrs = dict(name=f"link{k}", pos=pos, **(dict(quat=_QUAT_X90) if turned else {}))
        out.add(_el("body", attrs, open_=True), f"dynamics.bodies.link{k}")
        _axis_joint(out, dyn, arm, f"joint{k}", "hinge", dict(axis="0 0 1"))
        out.add(
            _capsule(f"link{k}", fromto, body.radius_m, body.mass_kg, "link"),
            f"dynamics.bodies.link{k}",
            "geometry",
        )

    link(1, _f(arm.e2_m / 2 + arm.e3_m, arm.e4_m, arm.e1_m), False, (0, 0, 0, arm.d2_m, 0, 0))
    link(2, _f(arm.d2_m, 0, 0), False, (0, 0, 0, arm.d3_m, 0, 0))
    link(3, _f(arm.d3_m, 0, 0), True, (0, 0, 0, 0, -l3, 0))
    link(4, _f(0, 0, 0), True, (0, 0, l3, 0, 0, arm.d4_m - b["link4"].radius_m))
    out.add(_el("site", dict(name="tool", pos=_f(0, 0, arm.d4_m), size="0.01")))
    if dyn.payload_kg > 0:
        ox, oy, oz = dyn.payload_offset_m
        out.add(
            _el("body", dict(name="payload", pos=_f(ox, oy, arm.d4_m + oz)), open_=True),
            "dynamics.payload_kg",
        )
        out.add(
            _el(
                "geom",
                dict(
                    name="payload",
                    type="sphere",
                    size=repr(dyn.payload_radius_m),
                    mass=repr(dyn.payload_kg),
                    material="payload",
                ),
            ),
            "dynamics.payload_kg",
            "dynamics.payload_radius_m",
        )
        out.add("</body>")
    out.add("</body></body></body></body>")


def _bar(out: _Lines, name: str, pos, beta: float, length: float, bar) -> None:
    """A parallel bar's body, hinge about y (at `beta` from vertical in the reference pose) and
    capsule of `length` along its z (negative: hanging down); the body is left open."""
    out.add(
        _el("body", dict(name=name, pos=_f(*pos), quat=_quat_y(beta)), open_=True),
        "dynamics.bodies.bar",
    )
    out.add(_el("joint", dict(name=name, type="hinge", axis="0 1 0", ref=repr(beta))))
    out.add(
        _capsule(name, (0, 0, 0, 0, 0, length), bar.radius_m, bar.mass_kg, "bar"),
        "dynamics.bodies.bar",
        "geometry.d1_m",
    )


def _linkage(out: _Lines, arm: ArmModel, dyn: Dynamics, beta: float) -> None:
    bar, plat = dyn.bodies["bar"], dyn.bodies["platform"]
    top = arm.e1_m - dyn.bodies["link1"].radius_m - CLEARANCE_M  # below link1's capsule
    bottom = -2 * bar.radius_m
    _bar(out, "bar1", (0, 0, arm.h_m), beta, arm.d1_m, bar)
    out.add(
        _el("body", dict(name="platform", pos=_f(0, 0, arm.d1_m), quat=_quat_y(-beta)), open_=True),
        "dynamics.bodies.platform",
    )
    out.add(_el("joint", dict(name="platform", type="hinge", axis="0 1 0", ref=repr(-beta))))
    out.add(
        _box(
            "platform",
            (arm.e2_m / 2, 0, (top + bottom) / 2),
            (arm.e2_m / 2 + bar.radius_m + CLEARANCE_M, plat.depth_m / 2, (top - bottom) / 2),
            "carriage",
            mass=repr(plat.mass_kg),
        ),
        "dynamics.bodies.platform",
        "geometry.e1_m",
    )
    _bar(out, "bar2", (arm.e2_m, 0, 0), -beta, -arm.d1_m, bar)
    out.add(_el("site", dict(name="bar2_foot", pos=_f(0, 0, -arm.d1_m), size="0.005")))
    out.add("</body>")
    _serial(out, arm, dyn)
    out.add("</body></body>")


_HEAD = """<mujoco model="hybrid_arm">
<compiler angle="radian" autolimits="true" inertiafromgeom="true"/>
<visual><global offwidth="1280" offheight="960"/></visual>
<asset>
<texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.27 0.3" rgb2="0.32 0.34 0.37"
 width="256" height="256"/>
<material name="floor" texture="grid" texrepeat="8 8"/>
<material name="rail" rgba="0.55 0.57 0.6 1"/>
<material name="base" rgba="0.3 0.3 0.32 1"/>
<material name="carriage" rgba="0.2 0.45 0.75 1"/>
<material name="bar" rgba="0.85 0.55 0.15 1"/>
<material name="link" rgba="0.8 0.8 0.82 1"/>
<material name="payload" rgba="0.3 0.7 0.3 1"/>
<material name="obstacle" rgba="0.6 0.35 0.3 0.8"/>
</asset>"""


def build_mjcf(arm: ArmModel, dyn: Dynamics, obstacles: tuple[Obstacle, ...] = ()) -> Mjcf:
    """The MJCF text of the arm at its home pose (qpos0), with `obstacles` in the world."""
    out = _Lines()
    for line in _HEAD.splitlines():
        out.add(line)
    out.add(
        f'<option timestep="{dyn.timestep_s!r}" integrator="implicitfast" '
        f'gravity="{_f(0, 0, -dyn.gravity_m_s2)}"/>',
        "dynamics.timestep_s",
        "dynamics.gravity_m_s2",
    )
    out.add("<worldbody>")
    out.add('<light name="sun" pos="0.6 -1.5 2.0" dir="0 0.6 -1" directional="true"/>')
    out.add(
        _el(
            "camera",
            dict(
                name="overview", pos=_f(arm.rail_length_m / 2, -1.9, 0.9), xyaxes="1 0 0 0 0.45 0.9"
            ),
        )
    )
    _world(out, arm, dyn, obstacles)
    s1, s2 = HOME_JOINTS[:2]
    _carriage(out, arm, dyn, 1, s1)
    _linkage(out, arm, dyn, linkage_angle(arm, s1, s2))
    out.add("</body>")
    _carriage(out, arm, dyn, 2, s2)
    out.add(f'<site name="pivot2" pos="{_f(0, 0, arm.h_m)}" size="0.005"/>')
    out.add("</body>")
    out.add("</worldbody>")
    solref = f'solref="{_f(dyn.equality_time_constant_s, 1.0)}"'
    out.add("<equality>")
    out.add(
        f'<connect name="linkage_closure" site1="bar2_foot" site2="pivot2" {solref}/>',
        "dynamics.equality_time_constant_s",
    )
    out.add(
        f'<joint name="gear_1to1" joint1="bar2" joint2="platform" polycoef="0 1 0 0 0" {solref}/>',
        "dynamics.equality_time_constant_s",
    )
    for name in JOINT_NAMES:  # holding brakes: the joint held where it stood, while active
        if dyn.axes[name].brake:
            out.add(
                f'<joint name="brake_{name}" joint1="{name}" polycoef="0 0 0 0 0" '
                f'active="false" {solref}/>',
                f"dynamics.axes.{name}.brake",
            )
    out.add("</equality>")
    out.add('<contact><exclude body1="bar2" body2="carriage2"/></contact>')
    out.add("<actuator>")
    for name in JOINT_NAMES:
        a = dyn.axes[name]
        out.add(
            f'<motor name="{name}" joint="{name}" gear="{a.motor_rad_per_unit!r}" '
            f'ctrlrange="{_f(-a.peak_torque_nm, a.peak_torque_nm)}" ctrllimited="true"/>',
            f"dynamics.axes.{name}",
        )
    out.add("</actuator>")
    out.add("</mujoco>")
    return Mjcf(xml="\n".join(out.lines) + "\n", fields=dict(out.fields))


_LINE = re.compile(r"line (\d+)")


def compile_model(mjcf: Mjcf):
    """The MjModel of `mjcf`; a model MuJoCo rejects raises ModelError with MuJoCo's message and
    the configuration field(s) the offending element came from."""
    import mujoco

    try:
        return mujoco.MjModel.from_xml_string(mjcf.xml)
    except ValueError as exc:
        message = " ".join(str(exc).split())
        match = _LINE.search(message)
        fields = mjcf.fields.get(int(match.group(1)), ()) if match else ()
        raise ModelError(
            ", ".join(fields) or "model", f"MuJoCo rejected the model: {message}"
        ) from exc
