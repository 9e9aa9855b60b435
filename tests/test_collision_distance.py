"""Signed distances of hybrid_arm.collision.distance against python-fcl and against an
independent dense search, on random shapes (hypothesis).

What python-fcl 0.7 gives as a reference (measured, docs/world.md): capsule-capsule is its
closed form, exact: compared to 1e-9 m. Capsule-box and capsule-cylinder go through GJK with a
tolerance python-fcl does not expose: its answers are upper bounds (distances between real
points), median 2e-8 m above the truth but up to 1.2 cm (a bar 0.9 m from a thin post). So
there the checks are: never above fcl's, and equal to 1e-9 m to a dense search refined by
golden section (written here, sharing no code). fcl's signed distances inside boxes are
wrong (it said +0.1 m for a capsule 0.05 m deep) and its half-space distance crashes the
process, so penetration and half-spaces are checked against their definitions only.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from hybrid_arm.collision import distance as D

fcl = pytest.importorskip("fcl")

EXACT_M = 1e-9
coord = st.floats(-1.0, 1.0, allow_nan=False)
point = st.tuples(coord, coord, coord).map(np.array)
size = st.floats(0.02, 0.5)
unit = (
    st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
    .filter(lambda v: np.linalg.norm(v) > 0.1)
    .map(lambda v: np.array(v) / np.linalg.norm(v))
)
quat = (
    st.tuples(*[st.floats(-1, 1)] * 4)
    .filter(lambda v: np.linalg.norm(v) > 0.1)
    .map(lambda v: np.array(v) / np.linalg.norm(v))
)


def col(v):
    return np.asarray(v, dtype=float).reshape(3, 1)


def rot_to(v):
    """A rotation taking z to the unit vector v (fcl's capsules and cylinders lie along z)."""
    z = np.array([0.0, 0.0, 1.0])
    c, cos = np.cross(z, v), float(z @ v)
    s = np.linalg.norm(c)
    if s < 1e-12:
        return np.eye(3) if cos > 0 else np.diag([1.0, -1.0, -1.0])
    k = c / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - cos) * kx @ kx


def quat_matrix(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def fcl_capsule(p0, p1, r):
    return fcl.CollisionObject(
        fcl.Capsule(r, float(np.linalg.norm(p1 - p0))),
        fcl.Transform(rot_to((p1 - p0) / np.linalg.norm(p1 - p0)), (p0 + p1) / 2),
    )


def fcl_distance(a, b):
    return fcl.distance(a, b, fcl.DistanceRequest(), fcl.DistanceResult())


def refined_min(f, n=2001, steps=120):
    """min over t in [0, 1] of a convex f: dense samples, then golden section around the best."""
    t = np.linspace(0, 1, n)
    values = f(t)
    k = int(np.argmin(values))
    lo, hi = t[max(k - 1, 0)], t[min(k + 1, n - 1)]
    ratio = (math.sqrt(5) - 1) / 2
    for _ in range(steps):
        x1, x2 = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
        if f(np.array([x1]))[0] < f(np.array([x2]))[0]:
            hi = x2
        else:
            lo = x1
    return min(float(values[k]), float(f(np.array([(lo + hi) / 2]))[0]))


def box_point_distance(points, center, rot, half):
    local = (points - center) @ rot
    out = np.maximum(np.abs(local) - half, 0.0)
    return np.sqrt((out * out).sum(axis=-1))


def cylinder_point_distance(points, center, axis, radius, half_length):
    rel = points - center
    z = rel @ axis
    rho = np.linalg.norm(rel - z[:, None] * axis, axis=1)
    dz, dr = np.maximum(np.abs(z) - half_length, 0), np.maximum(rho - radius, 0)
    return np.sqrt(dz * dz + dr * dr)


def along(p0, p1):
    return lambda t: p0 + t[:, None] * (p1 - p0)


@settings(max_examples=100)
@given(point, point, point, point, size, size)
def test_capsule_capsule_equals_fcl(p0, p1, q0, q1, r1, r2):
    assume(np.linalg.norm(p1 - p0) > 1e-3 and np.linalg.norm(q1 - q0) > 1e-3)
    mine = D.segment_segment(col(p0), col(p1), col(q0), col(q1))[0] - r1 - r2
    assert abs(mine - fcl_distance(fcl_capsule(p0, p1, r1), fcl_capsule(q0, q1, r2))) <= EXACT_M
    t = np.linspace(0, 1, 401)[:, None]
    a, b = p0 + t * (p1 - p0), q0 + t * (q1 - q0)
    dense = np.min(np.linalg.norm(a[:, None] - b[None], axis=-1)) - r1 - r2
    step = max(np.linalg.norm(p1 - p0), np.linalg.norm(q1 - q0)) / 400
    assert dense - step <= mine <= dense + EXACT_M  # sampled: an upper bound, one step coarse


@settings(max_examples=100)
@given(point, point, size, point, st.tuples(size, size, size).map(np.array), quat)
def test_capsule_box_against_fcl_and_a_dense_search(p0, p1, r, center, half, q):
    assume(np.linalg.norm(p1 - p0) > 1e-3)
    rot = quat_matrix(q)
    mine = D.segment_box(col(p0), col(p1), col(center), rot[:, :, None], col(half))[0]
    dense = refined_min(lambda t: box_point_distance(along(p0, p1)(t), center, rot, half))
    if dense > 1e-6:
        assert abs(mine - dense) <= EXACT_M
    if mine - r > 1e-3:  # separated: fcl's GJK, an upper bound
        ref = fcl_distance(
            fcl_capsule(p0, p1, r),
            fcl.CollisionObject(fcl.Box(*(2 * half)), fcl.Transform(rot, center)),
        )
        assert ref - (mine - r) >= -EXACT_M  # GJK's answer: a real distance, never below


@settings(max_examples=100)
@given(point, point, size, point, unit, size, size)
def test_capsule_cylinder_against_fcl_and_a_dense_search(
    p0, p1, r, center, axis, radius, half_length
):
    assume(np.linalg.norm(p1 - p0) > 1e-3)
    mine = D.segment_cylinder(col(p0), col(p1), col(center), col(axis), radius, half_length)[0]
    dense = refined_min(
        lambda t: cylinder_point_distance(along(p0, p1)(t), center, axis, radius, half_length)
    )
    if dense > 1e-6:
        assert abs(mine - dense) <= EXACT_M
    if mine - r > 1e-3:
        ref = fcl_distance(
            fcl_capsule(p0, p1, r),
            fcl.CollisionObject(
                fcl.Cylinder(radius, 2 * half_length), fcl.Transform(rot_to(axis), center)
            ),
        )
        assert ref - (mine - r) >= -EXACT_M  # GJK's answer: a real distance, never below


@given(point, point, point, unit)
def test_capsule_halfspace_is_the_nearer_end(p0, p1, plane_point, normal):
    mine = D.segment_halfspace(col(p0), col(p1), col(plane_point), col(normal))[0]
    dense = np.min((along(p0, p1)(np.linspace(0, 1, 1001)) - plane_point) @ normal)
    assert abs(mine - dense) <= EXACT_M  # signed: a linear function's minimum is at an end


def _box_overlap(u, p0, p1, center, rot, half):
    """How far the segment must move along unit u (world frame) to leave the box: the box's
    support along u less the segment's lowest point along u (the test's own support functions)."""
    return np.abs(rot.T @ u) @ half + u @ center - min(p0 @ u, p1 @ u)


fraction = st.floats(-0.99, 0.99)


@settings(max_examples=50)
@given(
    st.tuples(fraction, fraction, fraction).map(np.array),
    unit,
    st.floats(0, 1),
    st.floats(0.01, 1),
    point,
    st.tuples(size, size, size).map(np.array),
    quat,
    st.lists(unit, min_size=8, max_size=8),
)
def test_box_penetration_is_the_least_translation(
    inside, direction, back, ahead, center, half, q, directions
):
    rot = quat_matrix(q)
    through = center + rot @ (half * inside)  # a point of the box on the segment
    p0, p1 = through - back * direction, through + ahead * direction
    args = (col(center), rot[:, :, None], col(half))
    depth = -D.segment_box(col(p0), col(p1), *args)[0]
    assert depth > 0
    for u in directions:
        overlap = _box_overlap(u, p0, p1, center, rot, half)
        assert depth <= overlap + EXACT_M  # no direction is shorter than the depth
        moved = (depth - EXACT_M) * u  # ...and moving less than it never separates
        assert D.segment_box(col(p0 + moved), col(p1 + moved), *args)[0] <= 1e-12
    axes = [rot[:, i] for i in range(3)] + [np.cross(p1 - p0, rot[:, i]) for i in range(3)]
    axes = [a / np.linalg.norm(a) for a in axes if np.linalg.norm(a) > 1e-9]
    best = min(
        ((_box_overlap(s * a, p0, p1, center, rot, half), s * a) for a in axes for s in (1, -1)),
        key=lambda pair: pair[0],
    )
    assert best[0] == pytest.approx(depth, abs=EXACT_M)
    out = best[1] * (depth + EXACT_M)  # moving the depth along the best axis frees it
    assert D.segment_box(col(p0 + out), col(p1 + out), *args)[0] > 0


def test_crossing_capsules_penetrate_by_both_radii():
    got = D.segment_segment(col([-1, 0, 0]), col([1, 0, 0]), col([0, -1, 0]), col([0, 1, 0]))[0]
    assert got == 0.0 and got - 0.1 - 0.2 == pytest.approx(-0.3)
    one = D.segment_segment(
        col([0, 0, 0]), col([1, 0, 0]), col([0.5, 0.25, 0]), col([0.5, 0.25, 0])
    )[0]
    assert one == pytest.approx(0.25)  # a degenerate segment is a point


@settings(max_examples=100)
@given(point, point, point, unit, size, size)
def test_cylinder_penetration_is_the_deepest_points_depth(
    p0, p1, center, axis, radius, half_length
):
    assume(np.linalg.norm(p1 - p0) > 1e-3)
    mine = D.segment_cylinder(col(p0), col(p1), col(center), col(axis), radius, half_length)[0]
    pts = along(p0, p1)(np.linspace(0, 1, 4001))
    rel = pts - center
    z = rel @ axis
    rho = np.linalg.norm(rel - z[:, None] * axis, axis=1)
    deepest = np.max(np.minimum(half_length - np.abs(z), radius - rho))
    if deepest > 1e-6:  # the core enters: minus the deepest point's depth
        assert mine < 0 and -mine >= deepest - EXACT_M and -mine <= deepest + 1e-3
    elif deepest < -1e-6:
        assert mine > 0


def test_broadcasting_many_segments_against_many_obstacles():
    rng = np.random.default_rng(7)
    p0, p1 = rng.uniform(-1, 1, (3, 50, 1)), rng.uniform(-1, 1, (3, 50, 1))
    centers, half = rng.uniform(-0.5, 0.5, (3, 4)), rng.uniform(0.05, 0.3, (3, 4))
    rot = np.broadcast_to(np.eye(3)[:, :, None, None], (3, 3, 1, 4))
    many = D.segment_box(p0, p1, centers[:, None], rot, half[:, None])
    assert many.shape == (50, 4)
    for i in (0, 17, 49):
        for j in range(4):
            one = D.segment_box(
                p0[:, i], p1[:, i], centers[:, j : j + 1], np.eye(3)[:, :, None], half[:, j : j + 1]
            )
            assert many[i, j] == pytest.approx(one[0], abs=1e-15)
