"""The fast batch parser agrees with IKRequest: it accepts exactly what IKRequest accepts."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from common.config import load_arm_model
from common.errors import MessageError
from services.kinematics.ik_requests import parse_poses, validated_request

MODEL = load_arm_model()
scalars = st.sampled_from(
    [0.5, -1.7, 2, 0, math.nan, math.inf, -math.inf, True, False, "x", "", None, 1e-5, 0.0, 3.0]
)


def vectors(n):
    return st.one_of(
        st.lists(st.floats(-1, 1), min_size=n, max_size=n),
        st.lists(scalars, min_size=n - 1, max_size=n + 1),
        scalars,
    )


unit_quats = st.lists(st.floats(-1, 1), min_size=4, max_size=4).map(
    lambda v: (
        (np.array(v) / np.linalg.norm(v)).tolist()
        if np.linalg.norm(v) > 0.1
        else [0.0, 0.0, 0.0, 1.0]
    )
)
GOOD = {
    "position": st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    "orientation": unit_quats,
    "pitch": st.floats(-1.5, 1.5),
    "roll": st.floats(-3, 3),
    "step": st.floats(1e-4, 0.01),
    "seed": st.lists(st.floats(-1, 1), min_size=6, max_size=6),
    "max_solutions": st.integers(1, 9),
}
JUNK = {
    k: vectors(3)
    if k == "position"
    else vectors(4)
    if k == "orientation"
    else vectors(6)
    if k == "seed"
    else scalars
    for k in GOOD
}


@st.composite
def poses(draw):
    """Mostly valid poses with, now and then, a field missing, added or replaced by junk."""
    mode = draw(st.sampled_from(["orientation", "pitch"]))
    keys = ["position", mode] + [
        k for k in ("roll", "step", "seed", "max_solutions") if draw(st.booleans())
    ]
    if draw(st.integers(0, 5)) == 0:
        keys.append("orientation" if mode == "pitch" else "pitch")
    pose = {}
    for k in keys:
        junk = draw(st.integers(0, 4)) == 0
        pose[k] = draw(JUNK[k] if junk else GOOD[k])
    if draw(st.integers(0, 7)) == 0:
        pose.pop(draw(st.sampled_from(sorted(pose))))
    return pose if draw(st.integers(0, 20)) else draw(scalars)


def slow_accepts(d) -> bool:
    try:
        validated_request(d, "", MODEL)
        return True
    except MessageError:
        return False


@given(poses())
def test_fast_path_accepts_exactly_what_ikrequest_accepts(d):
    try:
        batch = parse_poses([d], MODEL, lambda i: "")
        fast = True
    except MessageError:
        fast = False
    assert fast == slow_accepts(d)
    if fast:
        req = validated_request(d, "", MODEL)
        np.testing.assert_array_equal(batch.position[0], req.position)
        assert bool(batch.full[0]) == (req.orientation is not None)
        assert batch.step[0] == (req.step if req.step is not None else MODEL.default_step_m)


@given(st.lists(poses(), min_size=1, max_size=6))
def test_a_bad_pose_in_a_batch_is_named_by_its_index(ds):
    """Refused iff some pose is bad, naming one of the bad poses (structure is checked before
    values)."""
    bad = [i for i, d in enumerate(ds) if not slow_accepts(d)]
    try:
        parse_poses(ds, MODEL)
        assert not bad
    except MessageError as err:
        index = int(err.field.split("]")[0].removeprefix("poses["))
        assert index in bad
        try:
            validated_request(ds[index], f"poses[{index}].", MODEL)
        except MessageError as slow:
            assert slow.field == err.field
