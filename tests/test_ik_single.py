"""The single-pose scalar solver agrees with the vectorized core: same solutions, order, reasons."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from common.config import load_arm_model
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.rotations import matrix_to_quat, quat_to_matrix
from hybrid_arm.kinematics.single import solve_full_pose
from tests.test_kinematics_ik import joints

MODEL = load_arm_model()
KIN = ArmKinematics(MODEL)
LOWER, UPPER = KIN.lower.tolist(), KIN.upper.tolist()


def both(position, quat, seed=None, cap=None):
    scalar = solve_full_pose(MODEL, LOWER, UPPER, position, quat, seed, cap)
    vec = KIN.ik_pose(
        np.array([position]),
        quat_to_matrix(np.array([quat])),
        seed=None if seed is None else np.array([seed]),
        max_solutions=None if cap is None else np.array([cap]),
    )
    return scalar, vec


def assert_same(scalar, vec):
    assert scalar is not None
    sols, reason = scalar
    assert reason == vec.reasons[0]
    assert len(sols) == len(vec.joints)
    if sols:
        np.testing.assert_allclose(np.array(sols), vec.joints, atol=1e-12)


@given(joints(), st.booleans(), st.integers(1, 4))
def test_scalar_matches_vectorized_on_reachable_poses(q, seeded, cap):
    p, r = KIN.fk(q[None])
    quat = matrix_to_quat(r)[0].tolist()
    seed = (q + 0.01).tolist() if seeded else None
    assert_same(*both(p[0].tolist(), quat, seed, cap if seeded else None))


@given(
    st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1),
    st.floats(-0.3, 1.5),
    st.floats(-0.6, 0.6),
    st.floats(-0.3, 0.8),
)
def test_scalar_matches_vectorized_on_arbitrary_poses_including_the_reasons(quat, x, y, z):
    quat = (np.array(quat) / np.linalg.norm(quat)).tolist()
    scalar, vec = both([x, y, z], quat)
    if scalar is None:  # vertical approach: the vectorized core's redundant family
        assert abs(quat_to_matrix(np.array(quat))[2, 2]) > 1 - 1e-12
        return
    assert_same(scalar, vec)
