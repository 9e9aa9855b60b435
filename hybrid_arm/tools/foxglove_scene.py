"""The arm as Foxglove sees it: joints -> a tree of link transforms, and the bodies drawn in
those frames. Pure: numbers in, descriptions (and Foxglove message objects) out, no I/O.

Frame tree (every frame's parent first; `prefix` names a second copy, e.g. the commanded ghost):

    A                      frame A of the contract: rail axis at the home end, x along rail, z up
    +- carriage1, carriage2   carriage centres at x = slider1, slider2 (axes of A)
    |  +- linkage1, linkage2  at the lower pivot (height h); z along the bar, up to the gear axis
    +- platform            DH frame {0}: point C, axes of A
       +- link1 +- link2 +- link3 +- tool   DH frames {1}..{4}; tool = frame {4}, origin at P

The serial transforms are computed here from the DH table (Rx(alpha) Tx(a) Rz(theta) Tz(d)),
not taken from `ArmKinematics.frames`, so a test that composes them and compares with `fk`
checks two derivations against each other.

Bodies never change shape: a linkage bar is a fixed-length cylinder in its linkage frame, so
one SceneUpdate (frame-locked entities) draws the arm and only the transforms move it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from foxglove.messages import Color as FoxgloveColor
from foxglove.messages import (
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from common.config import ArmModel
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.rotations import quat_to_matrix

FRAME_A = "A"
CARRIAGES = ("carriage1", "carriage2")
LINKAGES = ("linkage1", "linkage2")
PLATFORM = "platform"
SERIAL = ("link1", "link2", "link3", "tool")  # DH frames {1}..{4}
TOOL = SERIAL[-1]
GHOST_PREFIX = "cmd/"

IDENTITY_Q = (0.0, 0.0, 0.0, 1.0)
Color = tuple[float, float, float, float]

# Drawing sizes (m): the model has lengths, not cross-sections; these only need to look right.
RAIL_SECTION = (0.05, 0.03)  # width (y), height (z)
CARRIAGE_DEPTH = 0.08  # along y
BAR_DIAMETER = 0.02
POST_DIAMETER = 0.03
LINK_DIAMETER = 0.03
HOUSING = (0.05, 0.045)  # joint housings: diameter, length along the joint axis
TOOL_CONE = (0.03, 0.04)  # the approach pointer at P: base diameter, length

COLORS: dict[str, Color] = {
    "rail": (0.55, 0.57, 0.6, 1.0),
    "carriage": (0.2, 0.4, 0.8, 1.0),
    "linkage": (0.95, 0.55, 0.1, 1.0),
    "platform": (0.35, 0.35, 0.38, 1.0),
    "link": (0.85, 0.85, 0.88, 1.0),
    "housing": (0.25, 0.25, 0.28, 1.0),
    "tool": (0.1, 0.75, 0.3, 1.0),
    "ghost": (0.2, 0.85, 0.95, 0.3),
    "mode_ok": (0.9, 0.9, 0.9, 1.0),
    "mode_alarm": (0.95, 0.2, 0.15, 1.0),
}
ALARM_MODES = ("FAULT", "ESTOP")


# ---------------------------------------------------------------------------- transforms
@dataclass(frozen=True)
class LinkTransform:
    """The pose of `child` in `parent`: translation (m) and unit quaternion [x, y, z, w]."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]

    def matrix(self) -> np.ndarray:
        return homogeneous(self.translation, self.rotation)


def homogeneous(translation, quaternion) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = quat_to_matrix(np.asarray(quaternion, dtype=float))
    t[:3, 3] = translation
    return t


def _quat_y(angle: float) -> tuple[float, float, float, float]:
    return (0.0, math.sin(angle / 2), 0.0, math.cos(angle / 2))


def _quat_xz(alpha: float, theta: float) -> tuple[float, float, float, float]:
    """Rx(alpha) Rz(theta) as a quaternion: (sa, 0, 0, ca) * (0, 0, st, ct) with half angles."""
    sa, ca = math.sin(alpha / 2), math.cos(alpha / 2)
    st, ct = math.sin(theta / 2), math.cos(theta / 2)
    return (sa * ct, -sa * st, ca * st, ca * ct)


def _vec(v) -> tuple[float, float, float]:
    return tuple(float(x) for x in v)


def link_transforms(kin: ArmKinematics, joints, prefix: str = "") -> list[LinkTransform]:
    """The frame tree at one joint vector (6,) in contract order, parents before children.

    Raises ValueError when the linkage cannot close (|slider2 - slider1 - e2| > 2 d1): there is
    no arm to draw at such joints.
    """
    q = [float(v) for v in joints]
    if len(q) != 6:
        raise ValueError(f"joints: expected 6 values in contract order, got {len(q)}")
    m = kin.model
    s1, s2 = q[0], q[1]
    half = (s2 - s1 - m.e2_m) / 2  # as in ArmKinematics.platform
    if not abs(half) <= m.d1_m:
        raise ValueError(
            f"joints: the linkage cannot close at slider1 {s1:.4f} m, slider2 {s2:.4f} m"
        )
    lift = math.sqrt(m.d1_m**2 - half**2)
    c = kin.platform(np.array([s1]), np.array([s2]))[0]
    p = prefix
    out = [
        LinkTransform(FRAME_A, p + CARRIAGES[0], (s1, 0.0, 0.0), IDENTITY_Q),
        LinkTransform(FRAME_A, p + CARRIAGES[1], (s2, 0.0, 0.0), IDENTITY_Q),
        # Each bar leans towards the other carriage: Ry(beta) turns z to (sin beta, 0, cos beta).
        LinkTransform(
            p + CARRIAGES[0], p + LINKAGES[0], (0.0, 0.0, m.h_m), _quat_y(math.atan2(half, lift))
        ),
        LinkTransform(
            p + CARRIAGES[1], p + LINKAGES[1], (0.0, 0.0, m.h_m), _quat_y(math.atan2(-half, lift))
        ),
        LinkTransform(FRAME_A, p + PLATFORM, _vec(c), IDENTITY_Q),
    ]
    parent = p + PLATFORM
    for (alpha, a, d), theta, child in zip(kin.dh_table, q[2:], SERIAL):
        # Rx(alpha) Tx(a) Rz(theta) Tz(d): Rx leaves the x offset alone and tilts the z offset.
        translation = (float(a), -math.sin(alpha) * d, math.cos(alpha) * d)
        out.append(LinkTransform(parent, p + child, translation, _quat_xz(alpha, theta)))
        parent = p + child
    return out


def compose(links: list[LinkTransform], root: str = FRAME_A) -> dict[str, np.ndarray]:
    """root -> frame (4, 4) for every frame of `links` (given parents first)."""
    world = {root: np.eye(4)}
    for link in links:
        world[link.child] = world[link.parent] @ link.matrix()
    return world


# ---------------------------------------------------------------------------- bodies
@dataclass(frozen=True)
class Shape:
    """One primitive in its body's frame. Cylinders and cones run along their local z."""

    kind: str  # "box", "cylinder", "sphere" or "text"
    position: tuple[float, float, float]
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    color: Color = (1.0, 1.0, 1.0, 1.0)
    orientation: tuple[float, float, float, float] = IDENTITY_Q
    top_scale: float = 1.0  # cylinders: 0 draws a cone
    text: str = ""


@dataclass(frozen=True)
class Body:
    """A scene entity: shapes that move with one frame."""

    id: str
    frame: str
    shapes: tuple[Shape, ...]


def _z_to(direction: np.ndarray) -> tuple[float, float, float, float]:
    """The shortest rotation taking +z to the unit vector `direction`."""
    x, y, z = direction
    if z < -1 + 1e-12:
        return (1.0, 0.0, 0.0, 0.0)  # antiparallel: half a turn about x
    q = np.array([-y, x, 0.0, 1.0 + z])
    return tuple(float(v) for v in q / np.linalg.norm(q))


def cylinder_between(p0, p1, diameter: float, color: Color, top_scale: float = 1.0) -> Shape:
    p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    length = float(np.linalg.norm(p1 - p0))
    axis = (p1 - p0) / length if length > 0 else np.array([0.0, 0.0, 1.0])
    return Shape(
        "cylinder", _vec((p0 + p1) / 2), (diameter, diameter, length), color, _z_to(axis), top_scale
    )


def cylinder_ends(shape: Shape) -> tuple[np.ndarray, np.ndarray]:
    """The centres of a cylinder's bottom and top faces in its body's frame."""
    t = homogeneous(shape.position, shape.orientation)
    half = shape.size[2] / 2
    return (t @ [0, 0, -half, 1])[:3], (t @ [0, 0, half, 1])[:3]


def arm_bodies(model: ArmModel, prefix: str = "", ghost: bool = False) -> list[Body]:
    """Everything that moves, in the frames of `link_transforms(..., prefix)`; with `ghost`, one
    translucent colour (the commanded pose drawn over the measured one)."""

    def color(name: str) -> Color:
        return COLORS["ghost"] if ghost else COLORS[name]

    m = model
    carriage = Shape(
        "box", (0.0, 0.0, m.h_m / 2), (m.carriage_width_m, CARRIAGE_DEPTH, m.h_m), color("carriage")
    )
    bar = Shape(
        "cylinder", (0.0, 0.0, m.d1_m / 2), (BAR_DIAMETER,) * 2 + (m.d1_m,), color("linkage")
    )
    # In the platform frame (at C): the two gear axes (along y) e2 apart, e1 below C; a post up to
    # C.
    gear_mid = np.array([-m.e3_m, -m.e4_m, -m.e1_m])
    gear_q = (math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4))  # Rx(90 deg): axis along y
    gears = tuple(
        Shape(
            "cylinder",
            _vec(gear_mid + [dx, 0.0, 0.0]),
            (m.e2_m, m.e2_m, BAR_DIAMETER),
            color("platform"),
            gear_q,
        )
        for dx in (-m.e2_m / 2, m.e2_m / 2)
    )
    post = cylinder_between(gear_mid, (0.0, 0.0, 0.0), POST_DIAMETER, color("platform"))
    housing = Shape(
        "cylinder", (0.0, 0.0, 0.0), (HOUSING[0], HOUSING[0], HOUSING[1]), color("housing")
    )
    # Each serial link runs from its frame's origin to the next frame's origin (see
    # link_transforms).
    link1 = cylinder_between((0, 0, 0), (m.d2_m, 0, 0), LINK_DIAMETER, color("link"))
    link2 = cylinder_between((0, 0, 0), (m.d3_m, 0, 0), LINK_DIAMETER, color("link"))
    # The wrist runs along the roll axis to P.
    wrist = cylinder_between((0, 0, -m.d4_m), (0, 0, 0), LINK_DIAMETER, color("link"))
    cone = Shape(
        "cylinder",
        (0.0, 0.0, TOOL_CONE[1] / 2),
        (TOOL_CONE[0], TOOL_CONE[0], TOOL_CONE[1]),
        color("tool"),
        top_scale=0.0,
    )
    p = prefix
    return [
        Body(p + CARRIAGES[0], p + CARRIAGES[0], (carriage,)),
        Body(p + CARRIAGES[1], p + CARRIAGES[1], (carriage,)),
        Body(p + LINKAGES[0], p + LINKAGES[0], (bar,)),
        Body(p + LINKAGES[1], p + LINKAGES[1], (bar,)),
        Body(p + PLATFORM, p + PLATFORM, gears + (post,)),
        Body(p + SERIAL[0], p + SERIAL[0], (housing, link1)),
        Body(p + SERIAL[1], p + SERIAL[1], (housing, link2)),
        Body(p + SERIAL[2], p + SERIAL[2], (housing,)),
        Body(p + TOOL, p + TOOL, (wrist, cone)),
    ]


def rail_body(model: ArmModel) -> Body:
    """The rail: a long box on the rail axis from the home end (x = 0) to rail_length."""
    w, h = RAIL_SECTION
    return Body(
        "rail",
        FRAME_A,
        (
            Shape(
                "box",
                (model.rail_length_m / 2, 0.0, 0.0),
                (model.rail_length_m, w, h),
                COLORS["rail"],
            ),
        ),
    )


def mode_body(model: ArmModel, mode: str, reason: str = "") -> Body:
    """The supervisor's mode as a label over the rail's home end (red in FAULT and ESTOP)."""
    text = f"mode {mode}" + (f" ({reason})" if reason else "")
    color = COLORS["mode_alarm"] if mode in ALARM_MODES else COLORS["mode_ok"]
    return Body(
        "mode", FRAME_A, (Shape("text", (0.0, -0.15, 0.05), (0.0, 0.0, 0.0), color, text=text),)
    )


# ---------------------------------------------------------------------------- Foxglove messages
def timestamp(ns: int):
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return Timestamp(sec, nsec)


def frame_transforms(links: list[LinkTransform], stamp_ns: int):
    """foxglove.FrameTransforms of a frame tree."""
    ts = timestamp(stamp_ns)
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=ts,
                parent_frame_id=t.parent,
                child_frame_id=t.child,
                translation=Vector3(x=t.translation[0], y=t.translation[1], z=t.translation[2]),
                rotation=Quaternion(
                    x=t.rotation[0], y=t.rotation[1], z=t.rotation[2], w=t.rotation[3]
                ),
            )
            for t in links
        ]
    )


def _pose(shape: Shape):
    (x, y, z), (qx, qy, qz, qw) = shape.position, shape.orientation
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def scene_entity(body: Body, stamp_ns: int):
    """A frame-locked foxglove.SceneEntity: it follows its frame as new transforms arrive."""
    cubes, cylinders, spheres, texts = [], [], [], []
    for s in body.shapes:
        color = FoxgloveColor(r=s.color[0], g=s.color[1], b=s.color[2], a=s.color[3])
        size = Vector3(x=s.size[0], y=s.size[1], z=s.size[2])
        if s.kind == "box":
            cubes.append(CubePrimitive(pose=_pose(s), size=size, color=color))
        elif s.kind == "cylinder":
            # Foxglove's scales default to 0 (a point); 1 is a plain cylinder face.
            cylinders.append(
                CylinderPrimitive(
                    pose=_pose(s), size=size, bottom_scale=1.0, top_scale=s.top_scale, color=color
                )
            )
        elif s.kind == "sphere":
            spheres.append(SpherePrimitive(pose=_pose(s), size=size, color=color))
        elif s.kind == "text":
            texts.append(
                TextPrimitive(
                    pose=_pose(s),
                    billboard=True,
                    font_size=14.0,
                    scale_invariant=True,
                    color=color,
                    text=s.text,
                )
            )
        else:
            raise ValueError(f"shape kind: {s.kind!r} is not box, cylinder, sphere or text")
    return SceneEntity(
        timestamp=timestamp(stamp_ns),
        frame_id=body.frame,
        id=body.id,
        frame_locked=True,
        cubes=cubes,
        cylinders=cylinders,
        spheres=spheres,
        texts=texts,
    )


def scene_update(bodies: list[Body], stamp_ns: int):
    return SceneUpdate(entities=[scene_entity(b, stamp_ns) for b in bodies])


def scene_clear(stamp_ns: int):
    """A SceneUpdate deleting every entity of its topic (the ghost, once setpoints stop)."""
    return SceneUpdate(
        deletions=[
            SceneEntityDeletion(timestamp=timestamp(stamp_ns), type=SceneEntityDeletionType.All)
        ]
    )
