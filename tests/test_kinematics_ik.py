"""IK properties: FK and IK invert each other exactly; the paper's mode; the paper's A and B."""

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from common.config import load_arm_model
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.results import REASON_JOINT_LIMITS, REASON_UNREACHABLE
from hybrid_arm.kinematics.rotations import quat_to_matrix, rotation_angle, wrap_angle

MODEL = load_arm_model()
KIN = ArmKinematics(MODEL)
POS_TOL = 1e-9  # m, FK(IK(pose)) - pose
ROT_TOL = 1e-9  # rad
JOINT_TOL = 1e-6  # m or rad: IK(FK(q)) contains q (rounding near branch merges costs ~1e-8)
A = np.array([0.300, 0.200, 0.400])
B = np.array([0.580, 0.200, 0.400])


@st.composite
def joints(draw, min_abs_sin3=1e-4):
    """Joint vectors within every limit and carriage constraint."""
    lim = MODEL.joints
    spacing = draw(st.floats(MODEL.min_carriage_spacing_m, MODEL.max_carriage_spacing_m))
    s1 = draw(
        st.floats(
            lim["slider1"].min_position,
            min(lim["slider1"].max_position, lim["slider2"].max_position - spacing),
        )
    )
    q = [s1, s1 + spacing] + [
        draw(st.floats(lim[n].min_position, lim[n].max_position))
        for n in ("joint1", "joint2", "joint3", "joint4")
    ]
    assume(abs(math.sin(q[4])) >= min_abs_sin3)
    return np.array(q)


def joint_distance(a, b):
    """Max difference, revolute joints compared on the circle."""
    d = np.abs(a - b)
    d[..., 2:] = np.abs(wrap_angle(a[..., 2:] - b[..., 2:]))
    return d.max(axis=-1)


def assert_exact(result, positions, rotations):
    p, r = KIN.fk(result.joints)
    assert np.all(np.linalg.norm(p - positions[result.pose_index], axis=1) <= POS_TOL)
    assert np.all(rotation_angle(r, rotations[result.pose_index]) <= ROT_TOL)
    assert np.all(KIN.within_limits(result.joints))
    assert np.all(result.joints >= KIN.lower) and np.all(result.joints <= KIN.upper)


@given(joints())
def test_ik_of_fk_contains_q_and_every_solution_is_exact(q):
    p, r = KIN.fk(q[None])
    result = KIN.ik_pose(p, r)
    assert result.reasons[0] == ""
    assert_exact(result, p, r)
    assert joint_distance(result.joints, q).min() <= JOINT_TOL
    assert 1 <= len(result.joints) <= 4


@given(
    st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
        lambda v: np.linalg.norm(v) > 0.1
    ),
    st.floats(-0.3, 1.5),
    st.floats(-0.6, 0.6),
    st.floats(-0.3, 0.8),
)
def test_every_solution_of_an_arbitrary_pose_is_exact(quat, x, y, z):
    p = np.array([[x, y, z]])
    r = quat_to_matrix(np.array([quat]))
    result = KIN.ik_pose(p, r)
    assert_exact(result, p, r)
    assert (len(result.joints) > 0) == (result.reasons[0] == "")


def test_batches_are_vectorized_and_keep_the_order():
    rng = np.random.default_rng(11)
    q = rng.uniform(KIN.lower, KIN.upper, (4000, 6))
    q[:, 1] = q[:, 0] + rng.uniform(
        MODEL.min_carriage_spacing_m, MODEL.max_carriage_spacing_m, len(q)
    )
    q = q[KIN.within_limits(q)]
    p, r = KIN.fk(q)
    result = KIN.ik_pose(p, r)
    assert np.all(result.reasons == "")
    assert_exact(result, p, r)
    bounds = result.bounds()
    for i in range(0, len(q), 97):
        assert joint_distance(result.joints[bounds[i] : bounds[i + 1]], q[i]).min() <= JOINT_TOL


def test_seed_sorts_nearest_first_and_max_solutions_caps(model):
    q = np.array([0.256, 0.542, -1.591, 1.906, -0.652, 2.983])  # a pose with all four solutions
    p, r = KIN.fk(q[None])
    everything = KIN.ik_pose(p, r)
    assert len(everything.joints) == 4
    for target in everything.joints:
        seeded = KIN.ik_pose(p, r, seed=target[None] + 1e-3)
        np.testing.assert_allclose(seeded.joints[0], target, atol=1e-9)
        dist = np.linalg.norm(seeded.joints - (target + 1e-3), axis=1)
        assert np.all(np.diff(dist) >= 0)
    capped = KIN.ik_pose(p, r, seed=q[None], max_solutions=np.array([1]))
    assert len(capped.joints) == 1
    assert joint_distance(capped.joints[0], q) <= JOINT_TOL


@given(joints(), st.floats(-0.2, 0.2))
def test_moving_both_carriages_translates_the_tool_along_x(q, shift):
    moved = q + [shift, shift, 0, 0, 0, 0]
    (p0,), (r0,) = KIN.fk(q[None])
    (p1,), (r1,) = KIN.fk(moved[None])
    np.testing.assert_allclose(p1 - p0, [shift, 0, 0], atol=1e-12)
    assert rotation_angle(r0, r1) <= 1e-12


@given(joints(min_abs_sin3=0.0), st.floats(-math.pi, math.pi))
def test_joint4_alone_never_moves_the_end_point(q, roll):
    turned = q.copy()
    turned[5] = roll
    np.testing.assert_allclose(KIN.fk(turned[None])[0], KIN.fk(q[None])[0], atol=1e-12)


def test_vertical_approach_returns_the_redundant_family():
    q = np.array([0.300, 0.700, 0.3, 0.9, 0.0, 0.2])  # theta3 = 0: roll axis straight down
    p, r = KIN.fk(q[None])
    result = KIN.ik_pose(p, r)
    assert len(result.joints) > 10
    assert_exact(result, p, r)
    assert joint_distance(result.joints, q).min() <= JOINT_TOL


@given(st.floats(-1.2, 1.2), st.floats(-math.pi, math.pi))
def test_paper_mode_at_a_and_b_gives_exact_families(pitch, roll):
    result = KIN.ik_pitch(np.array([A, B]), pitch, roll)
    if len(result.joints) == 0:
        return
    p, r = KIN.fk(result.joints)
    assert np.all(np.linalg.norm(p - np.array([A, B])[result.pose_index], axis=1) <= POS_TOL)
    approach = r[:, :, 2]
    np.testing.assert_allclose(np.arcsin(np.clip(approach[:, 2], -1, 1)), pitch, atol=1e-7)
    assert np.all(KIN.within_limits(result.joints))
    # slider1 runs on the 1 mm grid
    np.testing.assert_allclose(
        result.joints[:, 0] / 1e-3, np.round(result.joints[:, 0] / 1e-3), atol=1e-6
    )


def test_paper_points_a_and_b_are_reachable_with_the_default_model():
    for pitch in (0.0, math.radians(30), math.radians(-30)):
        result = KIN.ik_pitch(np.array([A, B]), pitch)
        assert list(result.reasons) == ["", ""]
        counts = np.bincount(result.pose_index, minlength=2)
        assert np.all(counts > 50)  # a whole family along slider1
        # both elbow branches appear for each point
        for i in range(2):
            theta2 = result.for_pose(i)[:, 3]
            assert (theta2 > 0).any() and (theta2 < 0).any()
    # and each family member, read back as a full pose, is found again by the full-pose IK
    one = KIN.ik_pitch(A[None], 0.0).joints[::50]
    p, r = KIN.fk(one)
    full = KIN.ik_pose(p, r)
    for i, q in enumerate(one):
        assert joint_distance(full.for_pose(i), q).min() <= JOINT_TOL


def test_paper_mode_step_and_ordering_by_seed():
    coarse = KIN.ik_pitch(A[None], 0.0, step=0.01)
    fine = KIN.ik_pitch(A[None], 0.0, step=0.001)
    assert 5 < len(coarse.joints) < len(fine.joints) / 5
    np.testing.assert_allclose(
        coarse.joints[:, 0] / 0.01, np.round(coarse.joints[:, 0] / 0.01), atol=1e-6
    )
    seed = fine.joints[len(fine.joints) // 2]
    seeded = KIN.ik_pitch(A[None], 0.0, seed=seed[None], max_solutions=np.array([3]))
    assert len(seeded.joints) == 3
    np.testing.assert_allclose(seeded.joints[0], seed, atol=1e-12)


def test_reasons_tell_unreachable_from_joint_limits():
    far = KIN.ik_pitch(np.array([[0.5, 2.0, 0.3]]), 0.0)
    assert far.reasons[0] == REASON_UNREACHABLE and len(far.joints) == 0
    # straight up needs joint3 at 180 deg, past its 170 deg limit
    up = KIN.ik_pitch(np.array([[0.5, 0.1, 0.5]]), math.pi / 2)
    assert up.reasons[0] == REASON_JOINT_LIMITS and len(up.joints) == 0


@pytest.mark.parametrize("pitch", [math.pi / 2, -math.pi / 2])
def test_paper_mode_at_vertical_pitch_has_one_joint3_branch(pitch):
    result = KIN.ik_pitch(np.array([[0.5, 0.1, 0.35]]), pitch)
    assert len(np.unique(np.round(result.joints[:, 4], 9))) <= 1
