"""The arm as a URDF, written from the compiled MuJoCo model so both describe the same arm.

URDF is a tree: the linkage's loop (bar2's foot on carriage2's pivot) cannot be written, so
bar2 hangs from the platform and carriage2 slides on the rail on its own; a viewer gets the
passive joints' angles ("bar1", "platform", "bar2") from the joint states like any other
joint (`hybrid_arm.model.mjcf.linkage_angle`). Each joint's zero is the joint coordinate of
`ArmKinematics` (MuJoCo's `ref` poses are taken out). Capsules become cylinders; the floor
plane is left out. Inertials are MuJoCo's (computed from the shapes and masses).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from common.config import JOINT_NAMES, ArmModel
from hybrid_arm.model.dynamics import Dynamics


def _f(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def _rpy(rot: np.ndarray) -> tuple[float, float, float]:
    """URDF's fixed-axis roll, pitch, yaw of a rotation matrix (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = math.asin(max(-1.0, min(1.0, -rot[2, 0])))
    if abs(rot[2, 0]) < 1 - 1e-12:
        return math.atan2(rot[2, 1], rot[2, 2]), pitch, math.atan2(rot[1, 0], rot[0, 0])
    return math.atan2(-rot[1, 2], rot[1, 1]), pitch, 0.0


def _mat(quat) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, dtype=float))
    return out.reshape(3, 3)


def _axis_rotation(axis, angle: float) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, np.asarray(axis, dtype=float), angle)
    return _mat(quat)


def _origin(parent: ET.Element, pos, rot: np.ndarray) -> None:
    ET.SubElement(parent, "origin", xyz=_f(pos), rpy=_f(_rpy(rot)))


def _geometry(parent: ET.Element, model, g: int) -> bool:
    kind, size = model.geom_type[g], model.geom_size[g]
    pos, rot = model.geom_pos[g], _mat(model.geom_quat[g])
    if kind == mujoco.mjtGeom.mjGEOM_PLANE:
        return False
    _origin(parent, pos, rot)
    geometry = ET.SubElement(parent, "geometry")
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        ET.SubElement(geometry, "box", size=_f(2 * size))
    elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        ET.SubElement(geometry, "sphere", radius=repr(float(size[0])))
    else:  # capsule or cylinder: radius, half length along the geom's z
        length = 2 * size[1] + (2 * size[0] if kind == mujoco.mjtGeom.mjGEOM_CAPSULE else 0)
        ET.SubElement(geometry, "cylinder", radius=repr(float(size[0])), length=repr(float(length)))
    return True


def _link(robot: ET.Element, model, body: int, name: str) -> None:
    link = ET.SubElement(robot, "link", name=name)
    if body and model.body_mass[body] > 0:
        inertial = ET.SubElement(link, "inertial")
        _origin(inertial, model.body_ipos[body], _mat(model.body_iquat[body]))
        ET.SubElement(inertial, "mass", value=repr(float(model.body_mass[body])))
        ixx, iyy, izz = model.body_inertia[body]
        ET.SubElement(
            inertial,
            "inertia",
            ixx=repr(float(ixx)),
            iyy=repr(float(iyy)),
            izz=repr(float(izz)),
            ixy="0",
            ixz="0",
            iyz="0",
        )
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != body:
            continue
        for tag in ("visual", "collision"):
            element = ET.Element(tag, name=model.geom(g).name)
            if _geometry(element, model, g):
                link.append(element)


def _joint(robot: ET.Element, model, body: int, parent: str, arm: ArmModel, dyn: Dynamics) -> None:
    """The joint into `body`, its origin at the joint's zero (MuJoCo's `ref` taken out)."""
    name = model.body(body).name
    pos, rot = np.array(model.body_pos[body]), _mat(model.body_quat[body])
    if model.body_jntnum[body] == 0:
        joint = ET.SubElement(robot, "joint", name=f"{name}_fixed", type="fixed")
        _origin(joint, pos, rot)
    else:
        j = model.body_jntadr[body]
        axis, ref = model.jnt_axis[j], model.qpos0[model.jnt_qposadr[j]]
        prismatic = model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE
        if prismatic:
            pos = pos - rot @ axis * ref
        else:
            rot = rot @ _axis_rotation(axis, -ref)
        jname = model.joint(j).name
        kind = "prismatic" if prismatic else "revolute"
        joint = ET.SubElement(robot, "joint", name=jname, type=kind)
        _origin(joint, pos, rot)
        ET.SubElement(joint, "axis", xyz=_f(axis))
        if jname in JOINT_NAMES:
            lim = arm.joints[jname]
            ET.SubElement(
                joint,
                "limit",
                lower=repr(lim.min_position),
                upper=repr(lim.max_position),
                velocity=repr(lim.max_velocity),
                effort=repr(dyn.axes[jname].peak_effort),
            )
        else:  # a passive joint of the linkage: free within a half turn
            ET.SubElement(
                joint,
                "limit",
                lower=repr(-math.pi / 2),
                upper=repr(math.pi / 2),
                velocity="10",
                effort="0",
            )
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=name)


def build_urdf(model, arm: ArmModel, dyn: Dynamics) -> str:
    """URDF text of the compiled MuJoCo `model` of the arm (`compile_model(build_mjcf(...))`)."""
    robot = ET.Element("robot", name="hybrid_arm")
    robot.append(
        ET.Comment(
            " Generated from the MuJoCo model (hybrid_arm/model). The linkage "
            "loop bar2 -> carriage2 is not expressible in URDF: the passive "
            "joints bar1, platform, bar2 take their angles from the joint "
            "states. "
        )
    )
    _link(robot, model, 0, "world")
    for body in range(1, model.nbody):
        parent = model.body_parentid[body]
        _link(robot, model, body, model.body(body).name)
        _joint(robot, model, body, "world" if parent == 0 else model.body(parent).name, arm, dyn)
    tool = model.site("tool")
    ET.SubElement(robot, "link", name="tool")
    joint = ET.SubElement(robot, "joint", name="tool_fixed", type="fixed")
    _origin(joint, model.site_pos[tool.id], _mat(model.site_quat[tool.id]))
    ET.SubElement(joint, "parent", link=model.body(model.site_bodyid[tool.id]).name)
    ET.SubElement(joint, "child", link="tool")
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"
