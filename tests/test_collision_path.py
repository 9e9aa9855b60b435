"""The path checker (hybrid_arm.collision.checker): the first colliding sample with its body,
obstacle, time and clearance, and the step bound that lets samples stand for the whole path."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.config import load_arm_model
from hybrid_arm.collision.checker import ArmChecker, check_path, default_resolution, densify
from hybrid_arm.collision.messages import obstacle_from_dict
from hybrid_arm.collision.world import World
from hybrid_arm.kinematics.core import ArmKinematics
from tests.test_collision_arm import HOME, joints

MODEL = load_arm_model()
CHECKER = ArmChecker(MODEL)
KIN = ArmKinematics(MODEL)
DT = 0.002  # the trajectory's streaming period (500 Hz)
TABLE = obstacle_from_dict(
    {"id": "table", "shape": "box", "center": [1.0, 0.0, 0.50], "size": [0.30, 0.80, 0.06]}
)


def travel(q0, q1, speed_m_s=0.5, dt=DT):
    """A straight joint-space move at constant slider speed, sampled every dt."""
    n = max(int(np.ceil(np.max(np.abs(q1[:2] - q0[:2])) / (speed_m_s * dt))), 1)
    return q0 + np.linspace(0, 1, n + 1)[:, None] * (q1 - q0)


def test_a_path_into_the_table_is_refused_with_body_obstacle_time_and_clearance():
    start = HOME
    path = travel(start, start + [0.9, 0.9, 0, 0, 0, 0])  # along the rail at full height
    hit = check_path(CHECKER, World((TABLE,), 1), path, DT)
    assert hit is not None and hit.obstacle == "table" and not hit.self_collision
    assert hit.clearance_m < CHECKER.geometry.margin_m
    assert hit.index * DT <= hit.time_s < (hit.index + 1) * DT  # a sample, or a point after it
    before = CHECKER.obstacle_distances(path[: hit.index], (TABLE,))
    assert (before >= CHECKER.geometry.margin_m).all()  # the first one
    assert hit.body in hit.message() and "'table'" in hit.message() and "mm" in hit.message()


def test_the_split_passes_under_the_table():
    low = HOME + [-0.0, 0.25, 0, 0, 0, 0]  # the carriages apart: the platform drops
    path = np.vstack([travel(HOME, low), travel(low, low + [0.8, 0.8, 0, 0, 0, 0])[1:]])
    assert check_path(CHECKER, World((TABLE,), 1), path, DT) is None
    assert check_path(CHECKER, World((), 0), path, DT) is None


def test_world_frame_obstacles_follow_the_base():
    moving = obstacle_from_dict({**TABLE.to_dict(), "frame": "world", "center": [1.6, 0.0, 0.5]})
    path = travel(HOME, HOME + [0.5, 0.5, 0, 0, 0, 0])
    assert check_path(CHECKER, World((moving,), 1), path, DT) is None  # 0.6 m further on
    assert check_path(CHECKER, World((moving,), 1), path, DT, base_x_m=0.6) is not None


def test_a_folded_wrist_is_a_self_collision():
    folded = HOME + [0, 0, 0, 0, -np.pi / 2, 0]  # the roll axis back along link 3, onto link 2
    hit = CHECKER.check_path((), folded[None], DT)
    assert hit is not None and hit.self_collision and hit.body in ("link4", "tool")
    assert "the arm's" in hit.message()


def test_a_thin_pipe_between_coarse_samples_is_not_missed():
    pipe = obstacle_from_dict(
        {
            "id": "wire",
            "shape": "cylinder",
            "center": [0.70, 0.0, 0.46],
            "axis": [0, 1, 0],
            "radius": 0.005,
            "length": 2.0,
        }
    )
    coarse = travel(HOME, HOME + [0.9, 0.9, 0, 0, 0, 0], dt=0.2)  # 0.1 m a sample
    samples = CHECKER.obstacle_distances(coarse, (pipe,)).min(axis=(1, 2))
    assert len(coarse) <= 10
    hit = CHECKER.check_path((pipe,), coarse, 0.2)
    assert hit is not None and hit.obstacle == "wire"
    assert samples[hit.index] > hit.clearance_m  # found between samples


def test_densify_adds_points_only_where_a_step_sweeps_more_than_the_resolution():
    q = np.array([HOME, HOME + [0.001, 0.001, 0, 0, 0, 0], HOME + [0.101, 0.101, 0, 0, 0, 0]])
    dense, times, owner = densify(q, 0.1, CHECKER.sweep, 0.01)
    steps = CHECKER.sweep(np.diff(dense, axis=0))
    assert (steps <= 0.01 + 1e-12).all() and np.allclose(dense[-1], q[-1])
    assert owner[1] == 1 and times[1] == pytest.approx(0.1) and len(dense) > 20


@settings(max_examples=50)
@given(joints(), st.lists(st.floats(-0.05, 0.05), min_size=6, max_size=6).map(np.array))
def test_lever_arms_bound_how_far_every_body_moves(q, dq):
    end = q + dq
    lo, hi = (np.array(v) for v in MODEL.limits_array())
    if not (KIN.within_limits(end)[0] and (end >= lo).all() and (end <= hi).all()):
        return
    path = q + np.linspace(0, 1, 201)[:, None] * dq
    a, b = CHECKER.arm.segments(path)
    rail_len = lambda x: np.linalg.norm(np.diff(x, axis=0), axis=-1).sum(axis=0)  # noqa: E731
    assert (rail_len(a) <= CHECKER.sweep(dq) + 1e-12).all()
    assert (rail_len(b) <= CHECKER.sweep(dq) + 1e-12).all()


@st.composite
def smooth_paths(draw):
    """q(t) = centre + A sin(w t + phase) within the joint limits and accelerations."""
    centre = draw(joints())
    lo, hi = (np.array(v) for v in MODEL.limits_array())
    w = draw(st.floats(1.0, 6.0))
    amax = CHECKER.max_acceleration / w**2
    room = np.minimum(centre - lo, hi - centre)
    amp = np.array([draw(st.floats(0, 1)) for _ in range(6)]) * np.minimum(amax, room)
    amp[1] = amp[0]  # the sliders together: the spacing stays within the carriage constraints
    phase = draw(st.floats(0, 6.28))
    return centre, amp, w, phase


@settings(max_examples=30, deadline=None)
@given(smooth_paths(), st.tuples(st.floats(0.0, 1.2), st.floats(-0.5, 0.5), st.floats(0.0, 0.8)))
def test_samples_at_the_bound_stand_for_the_whole_path(path, where):
    centre, amp, w, phase = path
    post = obstacle_from_dict(
        {"id": "post", "shape": "box", "center": list(where), "size": [0.04, 0.04, 0.3]}
    )
    dt, fine = 0.02, 0.02 / 40
    t_coarse, t_fine = np.arange(0, 1.0 + 1e-9, dt), np.arange(0, 1.0 + 1e-9, fine)
    q = lambda t: centre + amp * np.sin(w * t[:, None] + phase)  # noqa: E731
    margin, self_margin = 0.02, 0.005
    hit = CHECKER.check_path((post,), q(t_coarse), dt, margin, self_margin)
    d_obs = CHECKER.obstacle_distances(q(t_fine), (post,)).min()
    d_self = CHECKER.self_distances(q(t_fine)).min()
    resolution = default_resolution(margin, self_margin)
    floor_obs, floor_self = CHECKER.guaranteed_clearance(margin, self_margin, resolution, dt)
    if hit is None:
        assert d_obs >= floor_obs - 1e-12 and d_self >= floor_self - 1e-12
    if d_obs < 0 or d_self < 0:  # a real contact somewhere: the check must have said so
        assert hit is not None


def test_at_the_streaming_rate_the_defaults_leave_no_contact_between_samples():
    geo = CHECKER.geometry
    resolution = default_resolution(geo.margin_m, geo.self_margin_m)
    floor_obs, floor_self = CHECKER.guaranteed_clearance(
        geo.margin_m, geo.self_margin_m, resolution, DT
    )
    assert floor_obs > geo.margin_m / 2 and floor_self > geo.self_margin_m / 2 - 1e-4


def test_free_and_nearest_for_many_configurations_and_one():
    low = HOME + [0.0, 0.25, 0, 0, 0, 0]
    q = np.array([HOME + [0.9, 0.9, 0, 0, 0, 0], low + [0.8, 0.8, 0, 0, 0, 0], HOME, low])
    mask = CHECKER.free(q, (TABLE,))
    assert mask.tolist() == [False, True, True, True]  # only the full height under the table
    assert CHECKER.free(q[:1], ()).tolist() == [True]
    folded = HOME + [0, 0, 0, 0, -np.pi / 2, 0]
    assert CHECKER.free(folded[None], ()).tolist() == [False]  # itself
    near = CHECKER.nearest(q[0], World((TABLE,), 1))
    assert near.obstacle == "table" and near.clearance_m < CHECKER.geometry.margin_m
    assert near.clearance_m == pytest.approx(CHECKER.obstacle_distances(q[0], (TABLE,)).min())
    assert CHECKER.nearest(HOME, ()) is None
