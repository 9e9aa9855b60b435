"""The kinematics service against a real router on loopback: good queries, batches, bad input."""

import math
import threading

import msgpack
import numpy as np
import pytest
import zenoh

from armctl.client import query
from common.errors import RemoteError
from common.keys import Keys
from common.messages import ENCODING, JointState
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.rotations import matrix_to_quat, quat_to_matrix, rotation_angle

KEYS = Keys()
A = [0.300, 0.200, 0.400]
GOOD_IK = {"position": A, "pitch": 0.0, "max_solutions": 3}
Q = [0.256, 0.542, -1.591, 1.906, -0.652, 2.983]
pytestmark = pytest.mark.usefixtures("kinematics_service")


@pytest.fixture(scope="module")
def kin(model):
    return ArmKinematics(model)


def raw_query(session, key, payload: bytes):
    """Send raw bytes; return ('ok', decoded) or ('err', decoded)."""
    for reply in session.get(key, payload=payload, encoding=ENCODING, timeout=5.0):
        if reply.ok is not None:
            return "ok", msgpack.unpackb(reply.ok.payload.to_bytes())
        return "err", msgpack.unpackb(reply.err.payload.to_bytes())
    raise AssertionError(f"no reply on {key}")


def assert_good_answer_still_comes(client):
    reply = query(client, KEYS.ik, GOOD_IK)
    assert len(reply["solutions"]) == 3 and reply["reason"] == ""


def test_full_pose_query_returns_every_exact_solution(client, kin):
    p, r = kin.fk(np.array([Q]))
    reply = query(
        client, KEYS.ik, {"position": p[0].tolist(), "orientation": matrix_to_quat(r)[0].tolist()}
    )
    sols = np.array(reply["solutions"])
    assert reply["reason"] == "" and len(sols) == 4
    p2, r2 = kin.fk(sols)
    assert np.abs(p2 - p).max() <= 1e-9 and rotation_angle(r2, r).max() <= 1e-9
    assert np.abs(sols - Q).max(axis=1).min() <= 1e-6


def test_paper_mode_query_with_seed_sorts_nearest_first(client, kin):
    family = query(client, KEYS.ik, {"position": A, "pitch": 0.0, "roll": 0.1})
    assert len(family["solutions"]) > 100
    seed = family["solutions"][len(family["solutions"]) // 3]
    seeded = query(
        client,
        KEYS.ik,
        {"position": A, "pitch": 0.0, "roll": 0.1, "seed": seed, "max_solutions": 5},
    )
    assert len(seeded["solutions"]) == 5
    np.testing.assert_allclose(seeded["solutions"][0], seed, atol=1e-12)
    coarse = query(client, KEYS.ik, {"position": A, "pitch": 0.0, "step": 0.01})
    assert len(coarse["solutions"]) < len(family["solutions"]) / 5


def test_unreachable_pose_is_a_normal_reply_with_a_reason(client):
    reply = query(client, KEYS.ik, {"position": [0.5, 3.0, 0.3], "orientation": [0, 0, 0, 1]})
    assert reply == {"solutions": [], "reason": "unreachable"}


def test_mixed_batch_keeps_the_order(client, kin):
    p, r = kin.fk(np.array([Q]))
    full = {"position": p[0].tolist(), "orientation": matrix_to_quat(r)[0].tolist()}
    poses = [GOOD_IK, full, {"position": [0.5, 3.0, 0.3], "pitch": 0.0}, full, GOOD_IK]
    reply = query(client, KEYS.ik, {"poses": poses})
    counts = [len(res["solutions"]) for res in reply["results"]]
    assert counts == [3, 4, 0, 4, 3]
    assert reply["results"][2]["reason"] == "unreachable"
    assert reply["results"][1] == reply["results"][3]


def test_fk_single_and_batch(client, kin):
    single = query(client, KEYS.fk, {"joints": Q})
    p, r = kin.fk(np.array([Q]))
    np.testing.assert_allclose(single["position"], p[0], atol=1e-12)
    assert rotation_angle(quat_to_matrix(np.array(single["orientation"])), r[0]) < 1e-12
    assert single["within_limits"] is True
    off_limits = list(Q)
    off_limits[2] = 3.1
    batch = query(client, KEYS.fk, {"joints": [Q, off_limits]})
    assert batch["within_limits"] == [True, False]
    assert len(batch["position"]) == 2 and len(batch["orientation"][1]) == 4


BAD_IK = [
    (b"\xc1\xc1", "bad_request", "payload"),
    (b"", "bad_request", "payload"),
    (msgpack.packb([1, 2, 3]), "bad_request", "payload"),
    (msgpack.packb({"pitch": 0}), "bad_request", "position"),
    (msgpack.packb({"position": "here", "pitch": 0}), "bad_request", "position"),
    (msgpack.packb({"position": [1, 2], "pitch": 0}), "bad_request", "position"),
    (msgpack.packb({"position": [0.3, math.nan, 0.4], "pitch": 0}), "bad_request", "position[1]"),
    (msgpack.packb({"position": [0.3, 0.2, math.inf], "pitch": 0}), "bad_request", "position[2]"),
    (msgpack.packb({"position": A, "pitch": "flat"}), "bad_request", "pitch"),
    (
        msgpack.packb({"position": A, "pitch": 0, "orientation": [0, 0, 0, 1]}),
        "bad_request",
        "orientation",
    ),
    (msgpack.packb({"position": A}), "bad_request", "orientation"),
    (msgpack.packb({"position": A, "orientation": [0, 0, 1]}), "bad_request", "orientation"),
    (msgpack.packb({"position": A, "orientation": [0, 0, 0, 3]}), "bad_request", "orientation"),
    (msgpack.packb({"position": A, "pitch": 0, "seed": [0, 0]}), "bad_request", "seed"),
    (msgpack.packb({"position": A, "pitch": 0, "step": 1e-7}), "bad_request", "step"),
    (
        msgpack.packb({"position": A, "pitch": 0, "max_solutions": -1}),
        "bad_request",
        "max_solutions",
    ),
    (msgpack.packb({"poses": "all of them"}), "bad_request", "poses"),
    (msgpack.packb({"poses": []}), "bad_request", "poses"),
    (
        msgpack.packb({"poses": [GOOD_IK, GOOD_IK, {"position": [1, 2], "pitch": 0}]}),
        "bad_request",
        "poses[2].position",
    ),
    (msgpack.packb({"poses": [GOOD_IK] * 51}), "too_large", "poses"),
]


@pytest.mark.parametrize("payload, code, field", BAD_IK)
def test_bad_ik_requests_get_an_error_naming_the_field_and_the_service_lives_on(
    client, payload, code, field
):
    kind, err = raw_query(client, KEYS.ik, payload)
    assert kind == "err"
    assert err["error"] == code
    assert err["message"].startswith(field + ":"), err["message"]
    assert_good_answer_still_comes(client)


BAD_FK = [
    ({"joint": Q}, "joints"),
    ({"joints": Q[:5]}, "joints"),
    ({"joints": [*Q[:5], math.nan]}, "joints[5]"),
    ({"joints": [Q, Q[:3]]}, "joints[1]"),
    ({"joints": [0.1, 1.1, 0, 0, 0, 0]}, "joints"),  # linkage cannot close
    ({"joints": [Q] * 51}, "joints"),
]


@pytest.mark.parametrize("request_, field", BAD_FK)
def test_bad_fk_requests_name_the_field(client, request_, field):
    with pytest.raises(RemoteError) as err:
        query(client, KEYS.fk, request_)
    assert err.value.message.startswith(field + ":"), err.value.message
    assert query(client, KEYS.fk, {"joints": Q})["within_limits"] is True


def test_tool_state_follows_the_measured_joints(client, kin):
    got = threading.Event()
    received = []

    def on_tool(sample: zenoh.Sample) -> None:
        received.append(msgpack.unpackb(sample.payload.to_bytes()))
        got.set()

    sub = client.declare_subscriber(KEYS.state_tool, on_tool)
    try:
        # A bad state is dropped, the next good one is answered.
        client.put(
            KEYS.state_joints, msgpack.packb({"stamp_ns": 1, "position": [0, 0]}), encoding=ENCODING
        )
        state = JointState(
            stamp_ns=123456789,
            cycle=7,
            position=Q,
            velocity=[0] * 6,
            effort=[0] * 6,
            drive_state=["OPERATION ENABLED"] * 6,
        )
        # The subscription reaches the service through the router asynchronously: put until heard.
        for _ in range(100):
            client.put(KEYS.state_joints, state.to_bytes(), encoding=ENCODING)
            if got.wait(0.1):
                break
        assert got.is_set(), "no arm/state/tool within 10 s"
    finally:
        sub.undeclare()
    tool = received[0]
    p, r = kin.fk(np.array([Q]))
    assert tool["stamp_ns"] == 123456789
    np.testing.assert_allclose(tool["position"], p[0], atol=1e-12)
    assert rotation_angle(quat_to_matrix(np.array(tool["orientation"])), r[0]) < 1e-12


def test_service_under_another_root_answers_there(router, client, tmp_path):
    from tests.conftest import start_module, stop_process, wait_alive

    keys = Keys("robot7/arm")
    proc = start_module(
        "services.kinematics", router, "--root", "robot7/arm", log_path=tmp_path / "k.log"
    )
    try:
        wait_alive(client, keys.alive("kinematics"), proc=proc)
        assert query(client, keys.ik, GOOD_IK)["reason"] == ""
    finally:
        assert stop_process(proc) == 0


def test_a_bad_arm_model_stops_the_service_with_the_field_named(router, tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "arm.toml"
    bad.write_text("[geometry]\nd1_m = 'long'\n")
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.kinematics",
            "--connect",
            router,
            "--arm-config",
            str(bad),
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    assert "geometry.d1_m" in out.stderr
