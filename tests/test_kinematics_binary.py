"""arm/ik with byte arrays (services/kinematics/binary.py): the same answers as the list form,
pose for pose, and every bad array refused naming the field. Pure: the handlers, no network."""

import math

import msgpack
import numpy as np
import pytest

from bench._util import random_joints
from common.config import load_arm_model
from common.errors import MessageError, TooLargeError
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.rotations import matrix_to_quat
from services.kinematics.handlers import KinematicsHandlers

MODEL = load_arm_model()
HANDLERS = KinematicsHandlers(MODEL)
KIN = ArmKinematics(MODEL)
F64 = "<f8"


def binary(arrays: dict, **extra) -> dict:
    request = {
        "arrays": {k: np.asarray(v, dtype=F64).tobytes() for k, v in arrays.items()},
        **extra,
    }
    out = msgpack.unpackb(HANDLERS.ik(msgpack.packb(request, use_bin_type=True)))
    rows = np.frombuffer(out["solutions"], dtype=F64).reshape(-1, 6)
    ends = np.cumsum(np.frombuffer(out["counts"], dtype="<u4"))
    return [
        (rows[e - c : e], r)
        for e, c, r in zip(ends, np.frombuffer(out["counts"], dtype="<u4"), out["reasons"])
    ]


def as_lists(poses: list[dict]) -> list:
    out = msgpack.unpackb(HANDLERS.ik(msgpack.packb({"poses": poses})))["results"]
    return [(np.array(r["solutions"]).reshape(-1, 6), r["reason"]) for r in out]


def assert_same(got, expected):
    assert len(got) == len(expected)
    for (rows, reason), (want, why) in zip(got, expected):
        assert reason == why
        np.testing.assert_array_equal(rows, want)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_full_poses_answer_as_the_list_form_does(seed):
    q = random_joints(KIN, 300, np.random.default_rng(seed))
    position, rotation = KIN.fk(q)
    quat = matrix_to_quat(rotation)
    position[::7] += 5.0  # some unreachable: empty, with a reason
    got = binary({"position": position, "orientation": quat}, max_solutions=3)
    assert_same(
        got,
        as_lists(
            [
                {"position": p, "orientation": o, "max_solutions": 3}
                for p, o in zip(position.tolist(), quat.tolist())
            ]
        ),
    )
    assert any(rows.size == 0 and reason for rows, reason in got)


def test_the_papers_mode_answers_as_the_list_form_does():
    position = np.array([[0.30, 0.20, 0.40], [0.58, 0.20, 0.40], [0.45, 0.25, 0.35]])
    pitch, roll = np.array([0.0, 0.1, -0.2]), np.array([0.0, 0.0, 0.3])
    got = binary({"position": position, "pitch": pitch, "roll": roll}, step=0.005)
    assert_same(
        got,
        as_lists(
            [
                {"position": p, "pitch": a, "roll": b, "step": 0.005}
                for p, a, b in zip(position.tolist(), pitch.tolist(), roll.tolist())
            ]
        ),
    )
    assert all(len(rows) > 10 for rows, _ in got)


@pytest.mark.parametrize(
    "arrays, extra, field",
    [
        ({"position": [[0.3, 0.2, 0.4]]}, {}, "arrays.orientation"),  # neither
        (
            {"position": [[0.3, 0.2, 0.4]], "pitch": [0.0], "orientation": [[0, 0, 0, 1]]},
            {},
            "arrays.orientation",
        ),
        ({"position": [[0.3, 0.2, math.nan]], "pitch": [0.0]}, {}, "arrays.position[0]"),
        (
            {"position": [[0.3, 0.2, 0.4]] * 2, "orientation": [[0, 0, 0, 1], [0, 0, 0.5, 0.5]]},
            {},
            "arrays.orientation[1]",
        ),
        ({"position": [[0.3, 0.2, 0.4]] * 2, "pitch": [0.0]}, {}, "arrays.pitch"),  # wrong count
        ({"position": [[0.3, 0.2, 0.4]], "pitch": [2.0]}, {}, "arrays.pitch[0]"),
        (
            {"position": [[0.3, 0.2, 0.4]], "orientation": [[0, 0, 0, 1]], "roll": [0.0]},
            {},
            "arrays.roll",
        ),
        ({"position": [[0.3, 0.2, 0.4]], "pitch": [0.0]}, {"step": 1e-6}, "step"),
        ({"position": [[0.3, 0.2, 0.4]], "pitch": [0.0]}, {"max_solutions": 0}, "max_solutions"),
    ],
)
def test_bad_arrays_are_refused_naming_the_field(arrays, extra, field):
    with pytest.raises(MessageError) as err:
        binary(arrays, **extra)
    assert err.value.field == field, str(err.value)


def test_arrays_that_are_not_bytes_of_float64_rows_are_refused():
    for bad, field in (
        ({"position": [0.3, 0.2, 0.4], "pitch": b"\0" * 8}, "arrays.position"),
        ({"position": b"\0" * 20, "pitch": b"\0" * 8}, "arrays.position"),
        ("not a map", "arrays"),
    ):
        with pytest.raises(MessageError) as err:
            HANDLERS.ik(msgpack.packb({"arrays": bad}, use_bin_type=True))
        assert err.value.field == field


def test_more_poses_than_the_batch_maximum_are_too_large_before_decoding():
    n = MODEL.max_batch + 1
    request = {"arrays": {"position": bytes(24 * n), "pitch": bytes(8 * n)}}
    with pytest.raises(TooLargeError, match="arrays.position"):
        HANDLERS.ik(msgpack.packb(request, use_bin_type=True))
