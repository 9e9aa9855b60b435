"""The kinematics service against costly and hostile requests (issue 19 items 4 and 15): work
capped before it starts, long work off Zenoh's threads, a small request not stuck behind a
large one, arm/state/tool flowing meanwhile. A real service process on the loopback router."""

from __future__ import annotations

import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st

from common.config import load_arm_model
from common.errors import MessageError
from common.keys import Keys
from common.messages import ENCODING, Fault, unpack
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.rotations import matrix_to_quat, quat_to_matrix
from services.kinematics.budget import RequestCaps
from services.kinematics.decode import unpack_batch
from tests.conftest import start_module, stop_process, wait_alive

KEYS = Keys("h19kin/arm")
MODEL = load_arm_model()
A = [0.300, 0.200, 0.400]
FINEST = {"position": A, "pitch": 0.0, "step": MODEL.min_step_m}
JOINTS = [0.256, 0.542, -1.591, 1.906, -0.652, 2.983]
_P, _R = ArmKinematics(MODEL).fk(np.array([JOINTS]))
FULL = {"position": _P[0].tolist(), "orientation": matrix_to_quat(_R)[0].tolist()}  # 4 solutions
#: The issue's own measurement was 1.1 GB for the 500-pose request; an idle service is ~60 MB.
MAX_PEAK_RSS_MB = 400


@pytest.fixture(scope="module")
def service(router, client, tmp_path_factory):
    log = tmp_path_factory.mktemp("kin") / "kinematics.log"
    proc = start_module("services.kinematics", router, "--root", KEYS.root, log_path=log)
    wait_alive(client, KEYS.alive("kinematics"), proc=proc)
    yield proc, log
    assert stop_process(proc) == 0, log.read_text()
    assert "Traceback" not in log.read_text(), log.read_text()


def ask(session, key, request, timeout_s=30.0):
    """('ok' | 'err', decoded reply)."""
    payload = request if isinstance(request, bytes) else msgpack.packb(request)
    for reply in session.get(key, payload=payload, encoding=ENCODING, timeout=timeout_s):
        if reply.ok is not None:
            return "ok", msgpack.unpackb(reply.ok.payload.to_bytes())
        raw = reply.err.payload.to_bytes()
        try:
            return "err", msgpack.unpackb(raw)
        except ValueError:  # Zenoh's own error (a timeout), not the service's
            return "zenoh", raw
    raise AssertionError(f"no reply on {key}")


class TokenWatch:
    """Whether the service's liveliness token went while watched. Watch only while this process
    does no long GIL-holding work itself (decoding a 20 MB reply): the router of these tests
    runs in this process, and its link to the client can then miss a 400 ms lease."""

    def __init__(self, session):
        self.lost = threading.Event()
        self.sub = session.liveliness().declare_subscriber(
            KEYS.alive("kinematics"),
            lambda s: self.lost.set() if s.kind == zenoh.SampleKind.DELETE else None,
        )

    def close(self) -> bool:
        self.sub.undeclare()
        return self.lost.is_set()


def peak_rss_mb(proc) -> float:
    with open(f"/proc/{proc.pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM")) / 1024


def maximal_poses() -> list[dict]:
    """As many finest-step poses in the paper's mode as the default caps allow."""
    caps = RequestCaps()
    per_pose = int(
        ArmKinematics(MODEL).candidate_counts(
            np.array([A]),
            np.array([False]),
            np.full((1, 4), np.nan),
            np.array([0.0]),
            MODEL.min_step_m,
        )[0]
    )
    return [FINEST] * (min(caps.max_candidates, caps.max_solutions) // per_pose)


@pytest.mark.parametrize(
    "request_, field",
    [
        ({"position": A, "pitch": 0.0, "max_solutions": 2**63}, "max_solutions"),
        (
            {"poses": [FULL, {"position": A, "pitch": 0.0, "max_solutions": 2**63}]},
            "poses[1].max_solutions",
        ),
        ({"poses": [{**FULL, "max_solutions": 2**64 - 1}]}, "poses[0].max_solutions"),
    ],
)
def test_max_solutions_beyond_int64_is_a_bad_request_naming_the_field(
    service, client, request_, field
):
    kind, reply = ask(client, KEYS.ik, request_)
    assert kind == "err" and reply["error"] == "bad_request", reply
    assert reply["message"].startswith(field + ":"), reply["message"]


def test_500_poses_at_the_finest_step_are_refused_too_large_before_any_work(service, client):
    proc, log = service
    watch = TokenWatch(client)
    started = time.monotonic()
    kind, reply = ask(client, KEYS.ik, {"poses": [FINEST] * 500})
    took_s = time.monotonic() - started
    assert not watch.close(), "the service lost its session"
    assert kind == "err" and reply["error"] == "too_large", reply
    assert reply["message"].startswith("poses:") and "candidates" in reply["message"], reply[
        "message"
    ]
    assert took_s < 2.0, f"{took_s:.2f} s: the work was done before refusing"
    assert peak_rss_mb(proc) < MAX_PEAK_RSS_MB
    kind, one = ask(client, KEYS.ik, FINEST)  # one pose at the finest step is fine
    assert kind == "ok" and len(one["solutions"]) > 1000


def test_a_single_pose_over_the_caps_names_step(service, client):
    poses = {"position": A, "pitch": 0.0, "step": MODEL.min_step_m}
    kind, reply = ask(client, KEYS.ik, {"poses": [poses] * 1000})
    assert kind == "err" and reply["error"] == "too_large"
    kind, reply = ask(client, KEYS.ik, {**poses, "step": MODEL.min_step_m / 2})
    assert (
        kind == "err" and reply["error"] == "bad_request" and reply["message"].startswith("step:")
    )


def test_a_small_request_is_answered_while_a_maximal_one_runs_and_the_tool_pose_keeps_coming(
    service, client
):
    proc, log = service
    poses = maximal_poses()
    payload = msgpack.packb({"poses": poses})
    tool_times: list[float] = []
    tool_sub = client.declare_subscriber(
        KEYS.state_tool, lambda s: tool_times.append(time.monotonic())
    )
    stop = threading.Event()
    state = msgpack.packb(
        {
            "stamp_ns": time.time_ns(),
            "cycle": 1,
            "position": JOINTS,
            "velocity": [0.0] * 6,
            "effort": [0.0] * 6,
            "drive_state": ["OPERATION ENABLED"] * 6,
        }
    )

    def publish_states():  # the bridge's stream, at 200 Hz
        pub = client.declare_publisher(KEYS.state_joints, encoding=ENCODING)
        while not stop.wait(0.005):
            pub.put(state)
        pub.undeclare()

    states = threading.Thread(target=publish_states)
    states.start()
    big_done, big = threading.Event(), {}

    def on_big(reply):  # decoded later: 20 MB of msgpack would hold this client's GIL
        big["t"] = time.monotonic()
        big["reply"] = reply.ok.payload.to_bytes() if reply.ok is not None else None
        big_done.set()

    watch = TokenWatch(client)
    try:
        sent = time.monotonic()
        client.get(KEYS.ik, handler=on_big, payload=payload, encoding=ENCODING, timeout=60.0)
        kind, small = ask(client, KEYS.ik, FULL)
        small_at = time.monotonic()
        assert kind == "ok" and len(small["solutions"]) == 4
        assert big_done.wait(60), "no reply to the maximal request"
    finally:
        stop.set()
        states.join()
        tool_sub.undeclare()
        lost = watch.close()
    assert not lost, "the service lost its session"
    assert big["reply"] is not None and len(msgpack.unpackb(big["reply"])["results"]) == len(poses)
    assert small_at < big["t"], "the small request waited for the maximal one"
    during = [t for t in tool_times if sent <= t <= big["t"]]
    gaps = np.diff([sent, *during, big["t"]])
    print(
        f"maximal request {big['t'] - sent:.2f} s, small reply after {small_at - sent:.3f} s, "
        f"{len(during)} tool poses, longest gap {gaps.max() * 1000:.0f} ms "
        f"ending {[*during, big['t']][int(np.argmax(gaps))] - sent:.2f} s after the request"
    )
    assert len(during) >= 2, "no arm/state/tool while the maximal request ran"
    assert gaps.max() < 0.25, f"arm/state/tool stalled {gaps.max() * 1000:.0f} ms"
    assert peak_rss_mb(proc) < MAX_PEAK_RSS_MB


def test_a_flood_of_maximal_requests_is_answered_busy_not_queued_without_bound(service, client):
    payload = msgpack.packb({"poses": maximal_poses()})
    replies, lock, done = [], threading.Lock(), threading.Event()
    n = 9

    def on_reply(reply):
        with lock:
            replies.append(
                "ok"
                if reply.ok is not None
                else msgpack.unpackb(reply.err.payload.to_bytes())["error"]
            )
            if len(replies) == n:
                done.set()

    for _ in range(n):
        client.get(KEYS.ik, handler=on_reply, payload=payload, encoding=ENCODING, timeout=60.0)
    assert done.wait(60), f"only {len(replies)} of {n} answered"
    assert set(replies) <= {"ok", "busy"} and "busy" in replies and "ok" in replies, replies
    assert ask(client, KEYS.ik, FULL)[0] == "ok"


class _Counting(ArmKinematics):
    """The core, recording how many candidates its solvers made."""

    made = 0

    def _finish(self, parts, n, seed, max_solutions):
        self.made = sum(p[0].shape[1] for p in parts)
        return super()._finish(parts, n, seed, max_solutions)


def test_the_cost_is_counted_exactly_before_the_work():
    kin = _Counting(MODEL)
    rng = np.random.default_rng(7)
    n = 200
    position = np.column_stack(
        [rng.uniform(-0.2, 1.4, n), rng.uniform(-0.6, 0.6, n), rng.uniform(0.0, 0.9, n)]
    )
    pitch = rng.uniform(-np.pi / 2, np.pi / 2, n)
    pitch[:5] = [np.pi / 2, -np.pi / 2, 0.0, 1e-12, -np.pi / 2 + 1e-12]
    step = rng.choice([MODEL.min_step_m, 1e-3, 7e-3], n)
    counted = kin.candidate_counts(
        position, np.zeros(n, bool), np.full((n, 4), np.nan), pitch, step
    )
    kin.ik_pitch(position, pitch, 0.0, step=step)
    assert counted.sum() == kin.made and counted.max() > 1000
    # Full poses: four each, and the vertical approach axis (the redundant case) as a family.
    quats = np.array([[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0], *matrix_to_quat(_R).tolist()])
    p3 = np.array([A, A, _P[0]])
    counted = kin.candidate_counts(p3, np.ones(3, bool), quats, np.full(3, np.nan), 1e-3)
    kin.ik_pose(p3, quat_to_matrix(quats), step=np.full(3, 1e-3))
    assert counted[2] == 4 and counted.sum() == kin.made and counted[0] > 4


def test_a_bad_joint_state_is_dropped_and_reported_as_dropped_inputs(service, client):
    proc, log = service
    got, faults = threading.Event(), []

    def on_fault(sample):
        fault = Fault.from_bytes(sample.payload.to_bytes())
        if fault.code == "dropped_inputs" and fault.source == "kinematics":
            faults.append(fault)
            got.set()

    sub = client.declare_subscriber(KEYS.fault, on_fault)
    try:
        bad = msgpack.packb(
            {
                "stamp_ns": time.time_ns(),
                "cycle": 1,
                "position": JOINTS,
                "velocity": [0.0] * 6,
                "effort": [0.0] * 6,
                "drive_state": "OPERATION ENABLED",
            }
        )
        for payload in (bad, b"\xc1", msgpack.packb([1, 2, 3])):
            client.put(KEYS.state_joints, payload, encoding=ENCODING)
        assert got.wait(10), "no dropped_inputs warning"
    finally:
        sub.undeclare()
    assert faults[0].severity == "warning" and KEYS.state_joints in faults[0].message
    assert proc.poll() is None


def test_a_full_batch_of_max_batch_poses_is_answered_whole(service, client):
    """The largest batch the contract allows (8.7 MB, decoded a pose at a time) from the bulk
    lane, one solution per pose (a 6 MB reply). Replies keep Zenoh's drop congestion control
    (docs/kinematics.md: with BLOCK a slow reader could stall the service's link), so on a
    congested link a multi-MB reply can be lost whole: a lost one is asked again (up to three
    times) and counted."""
    kin = ArmKinematics(MODEL)
    q = np.tile(JOINTS, (MODEL.max_batch, 1))
    q[:, 2] += np.linspace(-0.3, 0.3, MODEL.max_batch)
    p, r = kin.fk(q)
    payload = msgpack.packb(
        {
            "poses": [
                {"position": a, "orientation": b, "max_solutions": 1}
                for a, b in zip(p.tolist(), matrix_to_quat(r).tolist())
            ]
        }
    )
    lost = 0
    for _attempt in range(3):
        try:
            kind, reply = ask(client, KEYS.ik, payload, timeout_s=60.0)
        except AssertionError:  # no reply at all: dropped on the way
            kind, reply = "lost", None
        if kind in ("ok", "err"):
            break
        lost += 1
    print(f"{lost} maximal replies lost on the way")
    assert kind == "ok" and len(reply["results"]) == MODEL.max_batch, (kind, lost)
    assert all(len(res["solutions"]) == 1 for res in reply["results"][:: MODEL.max_batch // 100])


_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=4),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=3), c, max_size=3),
    max_leaves=20,
)


@given(
    st.one_of(
        st.dictionaries(st.sampled_from(["poses", "x", "joints"]), _VALUES, max_size=3), _VALUES
    ),
    st.binary(max_size=3),
)
def test_a_batch_decoded_a_pose_at_a_time_equals_unpack(obj, tail):
    payload = msgpack.packb(obj, use_bin_type=True) + tail

    def outcome(decode):
        try:
            return "ok", decode(payload)
        except MessageError as exc:
            return exc.code, str(exc)

    whole, walked = outcome(unpack), outcome(lambda p: unpack_batch(p, "poses", 2))
    if walked[0] == "too_large":  # refused at the array's header, whatever follows it
        assert walked[1].startswith("poses:") and isinstance(obj, dict) and len(obj["poses"]) > 2
    else:
        assert repr(walked) == repr(whole)
