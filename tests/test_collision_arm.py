"""The arm's capsules (hybrid_arm.collision.geometry) and their distances to obstacles and to
each other (hybrid_arm.collision.checker), against the kinematics and python-fcl."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.config import load_arm_model
from common.errors import ConfigError
from hybrid_arm.collision import distance as D
from hybrid_arm.collision.checker import ArmChecker, ObstacleArrays
from hybrid_arm.collision.geometry import BODIES, SELF_PAIRS, collision_geometry_from_dict
from hybrid_arm.collision.messages import obstacle_from_dict
from hybrid_arm.kinematics.core import ArmKinematics
from tests.test_collision_distance import (
    along,
    box_point_distance,
    cylinder_point_distance,
    fcl_capsule,
    quat_matrix,
    refined_min,
    rot_to,
)

fcl = pytest.importorskip("fcl")
MODEL = load_arm_model()
CHECKER = ArmChecker(MODEL)
KIN = ArmKinematics(MODEL)
HOME = np.array([0.045, 0.55, 0.0, 0.0, 0.0, 0.0])
LO, HI = (np.array(v) for v in MODEL.limits_array())


@st.composite
def joints(draw):
    """A configuration within the joint limits and the carriage constraints."""
    s1 = draw(st.floats(LO[0], HI[1] - MODEL.min_carriage_spacing_m))
    spacing = draw(st.floats(MODEL.min_carriage_spacing_m, MODEL.max_carriage_spacing_m))
    s2 = min(s1 + spacing, HI[1])
    rest = [draw(st.floats(LO[k], HI[k])) for k in range(2, 6)]
    return np.array([s1, s2, *rest])


@given(joints())
def test_the_capsules_follow_the_kinematics(q):
    a, b = (v[0] for v in CHECKER.arm.segments(q))
    i = {name: k for k, name in enumerate(BODIES)}
    frames = KIN.frames(q)
    p = frames[4][0, :3, 3]
    assert np.allclose(b[i["tool"]], p) and np.allclose(b[i["link4"]], p)
    assert np.allclose(a[i["link2"]], frames[0][0, :3, 3]) and np.allclose(
        b[i["platform"]], frames[0][0, :3, 3]
    )
    assert np.allclose(b[i["link2"]], a[i["link3"]]) and np.allclose(b[i["link3"]], a[i["link4"]])
    for bar, s in (("bar1", q[0]), ("bar2", q[1])):  # each bar is d1 long, from its pivot
        assert np.allclose(a[i[bar]], [s, 0.0, MODEL.h_m])
        assert np.linalg.norm(b[i[bar]] - a[i[bar]]) == pytest.approx(MODEL.d1_m)
    assert abs(b[i["bar2"]][0] - b[i["bar1"]][0] - MODEL.e2_m) < 1e-12  # the gear axes, e2 apart
    assert np.linalg.norm(b[i["tool"]] - a[i["tool"]]) == pytest.approx(
        CHECKER.geometry.tool_length_m
    )


def test_home_and_the_papers_tracking_points_are_free():
    assert (CHECKER.self_distances(HOME) > CHECKER.geometry.self_margin_m).all()
    for point in ((0.30, 0.20, 0.40), (0.58, 0.20, 0.40)):
        result = KIN.ik_pitch(np.array([point]), np.array([0.0]), step=0.01)
        assert len(result.joints)
        free = CHECKER.self_distances(result.joints) > CHECKER.geometry.self_margin_m
        assert free.all(axis=1).any(), f"no self-collision-free solution at {point}"


OBSTACLES = (
    obstacle_from_dict(
        {
            "id": "table",
            "shape": "box",
            "center": [0.9, 0.1, 0.5],
            "size": [0.3, 0.8, 0.06],
            "rotation": [0, 0, 0.2588190451, 0.9659258263],
        }
    ),
    obstacle_from_dict(
        {
            "id": "pipe",
            "shape": "cylinder",
            "center": [0.4, 0.0, 0.7],
            "axis": [0.2, 1, 0.1],
            "radius": 0.04,
            "length": 2.0,
        }
    ),
    obstacle_from_dict(
        {"id": "floor", "shape": "halfspace", "point": [0, 0, -0.05], "normal": [0, 0.1, 1]}
    ),
    obstacle_from_dict(
        {"id": "post", "shape": "box", "center": [0.3, 0.4, 0.3], "size": [0.05, 0.05, 0.6]}
    ),
)


def dense_distance(p0, p1, ob):
    """The segment's distance to a box or cylinder by the independent dense search."""
    center = np.array(ob.center)
    if ob.shape == "box":
        rot = np.eye(3) if ob.rotation is None else quat_matrix(ob.rotation)
        half = np.array(ob.size) / 2
        return refined_min(lambda t: box_point_distance(along(p0, p1)(t), center, rot, half))
    axis, radius, half_length = np.array(ob.axis), ob.radius, ob.length / 2
    return refined_min(
        lambda t: cylinder_point_distance(along(p0, p1)(t), center, axis, radius, half_length)
    )


@settings(max_examples=20)
@given(joints())
def test_distances_to_a_world_match_fcl_body_by_body(q):
    got = CHECKER.obstacle_distances(q, OBSTACLES)[0]
    assert got.shape == (len(BODIES), len(OBSTACLES))
    a, b = (v[0] for v in CHECKER.arm.segments(q))
    arrays = ObstacleArrays.of(OBSTACLES)
    for j, ob in enumerate(OBSTACLES):  # each column is its obstacle's, alone
        alone = CHECKER.obstacle_distances(q, (ob,))[0, :, 0]
        assert np.array_equal(alone, got[:, j]) and arrays.ids[j] == ob.id
    for k, r in enumerate(CHECKER.radii):
        for ob in OBSTACLES[:2] + OBSTACLES[3:]:
            col = OBSTACLES.index(ob)
            if got[k, col] < 1e-3:
                continue
            if ob.shape == "box":
                rot = np.eye(3) if ob.rotation is None else quat_matrix(ob.rotation)
                other = fcl.CollisionObject(
                    fcl.Box(*ob.size), fcl.Transform(rot, np.array(ob.center))
                )
            else:
                other = fcl.CollisionObject(
                    fcl.Cylinder(ob.radius, ob.length),
                    fcl.Transform(rot_to(np.array(ob.axis)), np.array(ob.center)),
                )
            ref = fcl.distance(
                fcl_capsule(a[k], b[k], r), other, fcl.DistanceRequest(), fcl.DistanceResult()
            )
            assert ref >= got[k, col] - 1e-9  # fcl's GJK: an upper bound (test_collision_distance)
            assert got[k, col] == pytest.approx(dense_distance(a[k], b[k], ob) - r, abs=1e-9)
        floor = OBSTACLES[2]
        n = np.array(floor.normal)
        assert got[k, 2] == pytest.approx(
            min((a[k] - floor.point) @ n, (b[k] - floor.point) @ n) - r, abs=1e-12
        )


@settings(max_examples=60)
@given(joints())
def test_self_distances_equal_fcl(q):
    got = CHECKER.self_distances(q)[0]
    a, b = (v[0] for v in CHECKER.arm.segments(q))
    rail_a, rail_b, rail_r = CHECKER.arm.rail
    for (first, second), value in zip(SELF_PAIRS, got):
        k = BODIES.index(second)
        if first == "rail":
            one = fcl_capsule(rail_a, rail_b, rail_r)
        else:
            j = BODIES.index(first)
            one = fcl_capsule(a[j], b[j], CHECKER.radii[j])
        ref = fcl.distance(
            one,
            fcl_capsule(a[k], b[k], CHECKER.radii[k]),
            fcl.DistanceRequest(),
            fcl.DistanceResult(),
        )
        assert value == pytest.approx(ref, abs=1e-9), (first, second)


def test_many_configurations_at_once_equal_one_at_a_time():
    rng = np.random.default_rng(3)
    q = np.column_stack(
        [rng.uniform(0.05, 0.5, 700), np.zeros(700), rng.uniform(-2.5, 2.5, (700, 4))]
    )
    q[:, 1] = q[:, 0] + rng.uniform(MODEL.min_carriage_spacing_m, MODEL.max_carriage_spacing_m, 700)
    many, self_many = CHECKER.obstacle_distances(q, OBSTACLES), CHECKER.self_distances(q)
    for i in (0, 99, 450, 699):
        assert np.array_equal(many[i], CHECKER.obstacle_distances(q[i], OBSTACLES)[0])
        assert np.allclose(self_many[i], CHECKER.self_distances(q[i])[0], atol=1e-15)
    assert D.dot(np.ones((3, 2)), np.ones((3, 2))).tolist() == [3.0, 3.0]


@pytest.mark.parametrize(
    "table, field",
    [
        ({"tool_radius_m": -0.01}, "collision.tool_radius_m"),
        ({"bar_radius_m": 0.0}, "collision.bar_radius_m"),
        ({"margin_m": float("nan")}, "collision.margin_m"),
        ({"radius": 0.1}, "collision.radius"),
        ({"tool_length_m": 0.5}, "collision.tool_length_m"),
        ({"carriage_radius_m": 0.2}, "collision.carriage_radius_m"),
    ],
)
def test_bad_collision_geometry_names_the_field(table, field):
    with pytest.raises(ConfigError) as err:
        collision_geometry_from_dict(table, MODEL)
    assert err.value.field == field


def test_the_margin_is_configurable():
    geo = collision_geometry_from_dict({"margin_m": 0.05, "tool_radius_m": 0.04}, MODEL)
    assert geo.margin_m == 0.05 and geo.tool_radius_m == 0.04 and geo.bar_radius_m == 0.015


def test_the_collision_table_of_an_arm_model_file_overrides_the_defaults(tmp_path):
    from hybrid_arm.collision.world import load_collision_geometry

    assert load_collision_geometry(MODEL) == CHECKER.geometry  # no [collision] table: defaults
    path = tmp_path / "arm.toml"
    path.write_text("[collision]\nmargin_m = 0.03\n")
    assert load_collision_geometry(MODEL, path).margin_m == 0.03
    path.write_text("[collision]\nmargin_m = -1\n")
    with pytest.raises(ConfigError) as err:
        load_collision_geometry(MODEL, path)
    assert err.value.field == "collision.margin_m"
