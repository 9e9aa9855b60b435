"""FK against hand-worked cases, the Jacobian against finite differences."""

import dataclasses
import math

import numpy as np
import pytest

from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.rotations import matrix_to_quat, quat_to_matrix, rotation_angle

# A 3-4-5 linkage: half span 0.8 d1 = 0.3144, lift 0.6 d1 = 0.2358 above the pivots.
S1 = 0.1
S2 = S1 + 0.060 + 2 * 0.3144
C = np.array([0.1 + (0.060 + 2 * 0.3144) / 2, 0.0, 0.060 + 0.050 + 0.2358])
D2, D3, D4 = 0.160, 0.145, 0.118
DEG = math.pi / 180


@pytest.fixture(scope="module")
def kin(model):
    return ArmKinematics(model)


def fk1(kin, q):
    p, r = kin.fk(np.array([q]))
    return p[0], r[0]


def test_platform_height_and_position_follow_the_split(kin):
    p = kin.platform(np.array([S1]), np.array([S2]))[0]
    np.testing.assert_allclose(p, C, atol=1e-12)


def test_all_zero_serial_joints_point_the_roll_axis_down(kin):
    p, r = fk1(kin, [S1, S2, 0, 0, 0, 0])
    np.testing.assert_allclose(p, C + [D2 + D3, 0, -D4], atol=1e-12)
    np.testing.assert_allclose(r, [[1, 0, 0], [0, -1, 0], [0, 0, -1]], atol=1e-12)


def test_joint3_at_90_deg_points_the_tool_outward_along_the_arm(kin):
    p, r = fk1(kin, [S1, S2, 0, 0, 90 * DEG, 0])
    np.testing.assert_allclose(p, C + [D2 + D3 + D4, 0, 0], atol=1e-12)
    np.testing.assert_allclose(r[:, 2], [1, 0, 0], atol=1e-12)  # approach
    np.testing.assert_allclose(r[:, 0], [0, 0, 1], atol=1e-12)  # tool x up at roll 0


def test_joint1_and_joint2_turn_counter_clockwise_about_vertical_axes(kin):
    p, r = fk1(kin, [S1, S2, 90 * DEG, 0, 90 * DEG, 0])
    np.testing.assert_allclose(p, C + [0, D2 + D3 + D4, 0], atol=1e-12)
    p, r = fk1(kin, [S1, S2, 90 * DEG, -90 * DEG, 90 * DEG, 0])
    np.testing.assert_allclose(p, C + [D3 + D4, D2, 0], atol=1e-12)
    np.testing.assert_allclose(r[:, 2], [1, 0, 0], atol=1e-12)


def test_joint4_rolls_the_tool_about_its_approach_axis(kin):
    _, r = fk1(kin, [S1, S2, 0, 0, 90 * DEG, 90 * DEG])
    np.testing.assert_allclose(r[:, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(r[:, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(r[:, 1], [0, 0, -1], atol=1e-12)


def test_offsets_e3_e4_move_point_c(model):
    kin = ArmKinematics(dataclasses.replace(model, e3_m=0.01, e4_m=0.02))
    p, _ = kin.fk(np.array([[S1, S2, 0, 0, 90 * DEG, 0]]))
    np.testing.assert_allclose(p[0], C + [0.01 + D2 + D3 + D4, 0.02, 0], atol=1e-12)


def test_fk_is_vectorized_and_matches_row_by_row(kin):
    rng = np.random.default_rng(3)
    q = rng.uniform(kin.lower, kin.upper, (50, 6))
    q[:, 1] = q[:, 0] + rng.uniform(0.1, 0.8, 50)
    p, r = kin.fk(q)
    for i in range(0, 50, 7):
        pi, ri = fk1(kin, q[i])
        np.testing.assert_array_equal(p[i], pi)
        np.testing.assert_array_equal(r[i], ri)


def test_constraints_name_what_the_carriages_allow(kin, model):
    limits, carriage = kin.constraint_masks(
        np.array(
            [
                [0.3, 0.3 + model.min_carriage_spacing_m, 0, 0, 0, 0],  # touching the minimum gap
                [0.3, 0.3 + model.min_carriage_spacing_m - 1e-3, 0, 0, 0, 0],  # carriages too close
                [0.3, 0.3 + model.max_carriage_spacing_m + 1e-3, 0, 0, 0, 0],  # linkage too flat
                [0.5, 0.3, 0, 0, 0, 0],  # out of order
                [0.3, 0.6, 3.1, 0, 0, 0],  # joint1 past 170 deg
            ]
        )
    )
    assert carriage.tolist() == [True, False, False, False, True]
    assert limits.tolist() == [True, True, True, True, False]


def test_quaternion_round_trip_including_half_turns():
    rng = np.random.default_rng(5)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q = np.vstack(
        [
            q,
            [
                [1, 0, 0, 0],
                [0, 1, 0, 0],
                [0, 0, 1, 0],
                [0.7071067811865476, 0.7071067811865476, 0, 0],
            ],
        ]
    )
    r = quat_to_matrix(q)
    assert np.all(rotation_angle(quat_to_matrix(matrix_to_quat(r)), r) < 1e-12)


def test_jacobian_matches_finite_differences(kin):
    q = np.array([0.3, 0.8, 0.4, -0.7, 1.2, 0.5])
    jac = kin.jacobian(q)[0]
    eps = 1e-6
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = eps
        (p1,), (r1,) = kin.fk(q + dq)
        (p0,), (r0,) = kin.fk(q - dq)
        np.testing.assert_allclose((p1 - p0) / (2 * eps), jac[:3, j], atol=1e-7)
        # omega from the skew part of dR R^T
        w = (r1 - r0) / (2 * eps) @ kin.fk(q)[1][0].T
        np.testing.assert_allclose([w[2, 1], w[0, 2], w[1, 0]], jac[3:, j], atol=1e-7)


def test_manipulability_vanishes_when_the_approach_is_vertical(kin):
    generic = kin.manipulability(np.array([0.3, 0.8, 0.4, -0.7, 1.2, 0.5]))[0]
    singular = kin.manipulability(np.array([0.3, 0.8, 0.4, -0.7, 0.0, 0.5]))[0]
    assert generic > 1e-4
    assert singular < 1e-12
