"""Hostile input against every key of the contract on a running `armctl up --sim --record` stack.

A corpus (empty, random bytes, truncated msgpack, wrong types, 1000-deep nesting, NaN/Inf/huge
numbers, unicode, 10 MB, stamps far in the past and the future, floods of thousands) goes to
every queryable and every subscription. Asserted: each query gets a named error (never
`internal`) or a normal refusal; each bad publication is dropped and counted (a `dropped_inputs`
warning naming the key); no traceback in any log; every service still alive; the drives' states
and positions, and the mode, unchanged; a good request works afterwards. Nothing in the corpus
is a valid command that would move or enable the arm.
"""

from __future__ import annotations

import math
import random
import threading
import time

import msgpack
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.keys import Keys
from common.messages import ERROR_CODES, ErrorReply, Fault, JointState, ModeState, unpack
from common.session import session_config
from tests.conftest import armctl_stack

pytestmark = pytest.mark.timeout(300)
KEYS = Keys()
QUERY_TIMEOUT_S = 10.0
RNG = random.Random(19)
DEEP = b"\x91" * 999 + b"\x90"  # msgpack: a list of a list of ... 1000 deep, built as bytes
HUGE_TEXT = "é" * 1_000_000


def _p(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


#: Payloads that are not a map at all, or not msgpack: refused by every key.
NOT_A_MAP = [
    b"",
    b"\x00",
    b"\xc1",
    b"\xff" * 64,
    bytes(RNG.randrange(256) for _ in range(512)),
    _p({"position": [1.0, 2.0, 3.0]})[:-3],  # truncated msgpack
    _p(0),
    _p(-1),
    _p(2**64 - 1),
    _p(1.5),
    _p(float("nan")),
    _p(None),
    _p(True),
    _p("enable"),
    _p([]),
    _p([1, 2, 3]),
    _p(["a"] * 6),
    DEEP,
    b'{"request": "enable"}',
    _p(b"\x00" * 16),
    _p(HUGE_TEXT),
    b"\x92" * 1000,  # msgpack arrays nested but truncated
]

#: Bad values for any one field.
BAD_VALUES = [
    None,
    "x",
    HUGE_TEXT,
    -1,
    2**63,
    2**64 - 1,
    -(2**63),
    float("nan"),
    float("inf"),
    -float("inf"),
    1e308,
    -1e308,
    [],
    [float("nan")] * 6,
    [1e308] * 6,
    ["a"] * 6,
    [[1.0]] * 6,
    {"a": 1},
    True,
    b"\x00\x01",
    list(range(100_000)),
]


def _bad_maps(fields: dict, valid: dict | None = None) -> list[bytes]:
    """Maps that keep `fields` except that one field at a time takes each bad value (but for the
    values `valid` lists as acceptable for that field: those would be real commands)."""
    out = []
    for name in fields:
        for bad in BAD_VALUES:
            if any(
                bad is v or (type(bad) is type(v) and bad == v) for v in (valid or {}).get(name, ())
            ):
                continue
            out.append(_p({**fields, name: bad}))
    return out


NOW = time.time_ns()
HOUR_NS = 3600 * 10**9
GOOD_IK = {"position": [0.3, 0.2, 0.4], "pitch": 0.0}

#: Queryables: key -> payloads that must each be refused with a named error (or a normal refusal).
QUERIES = {
    KEYS.ik: NOT_A_MAP
    + _bad_maps({"position": [0.3, 0.2, 0.4], "pitch": 0.0, "step": 0.001})
    + _bad_maps(
        {"position": [0.3, 0.2, 0.4], "orientation": [0.0, 0.0, 0.0, 1.0], "max_solutions": 4}
    )
    + [
        _p({"poses": [GOOD_IK] * 200_000}),
        _p({"poses": []}),
        _p({"poses": "x"}),
        _p({"position": [0.3, 0.2, 0.4]}),
        _p({**GOOD_IK, "orientation": [0, 0, 0, 1]}),
    ],
    KEYS.fk: NOT_A_MAP
    + _bad_maps({"joints": [0.3, 0.5, 0.0, 0.0, 0.0, 0.0]})
    + [_p({"joints": [[0.0] * 6] * 200_000})],
    KEYS.motion_goal: NOT_A_MAP
    + _bad_maps({"type": "joint", "joints": [0.3, 0.5, 0, 0, 0, 0], "speed_scale": 0.5})
    + _bad_maps({"type": "linear", "position": [0.3, 0.2, 0.4]})
    + _bad_maps({"type": "duck", "under_height": 0.3, "travel": 0.1})
    + [
        _p({"type": "joint", "joints": [0.3, 0.5, 0, 0, 0, 0], "speed_scale": s})
        for s in (1e-5, 1e-12, 0.0, -1)
    ],
    KEYS.motion_cancel: NOT_A_MAP + _bad_maps({"goal_id": "g"}),
    KEYS.mode_request: NOT_A_MAP
    + _bad_maps({"request": "enable"})
    + [_p({"request": "enable" * 1000})],
    **{KEYS.cmd(what): NOT_A_MAP for what in ("enable", "disable", "quick_stop", "fault_reset")},
    KEYS.cmd("home"): NOT_A_MAP
    + [_p({"axes": bad}) for bad in BAD_VALUES if bad is not None]
    + [_p({"axes": ["slider9"]})],
    **{
        KEYS.sim(name): NOT_A_MAP
        + _bad_maps({"axis": "joint1", **extra}, valid={k: (True,) for k in extra})
        for name, extra in (
            ("emcy", {"code": 0x1000}),
            ("heartbeat", {"lost": False}),
            ("freeze_encoder", {"frozen": False}),
            ("bus_off", {"off": False}),
        )
    },
}
QUERIES[KEYS.sim("emcy")] += [_p({"axis": "joint1", "code": 0x10000})]  # not a 16-bit EMCY code
QUERIES = {
    **QUERIES,
}

STAMPS = [-1, 0, NOW - 24 * HOUR_NS, NOW + HOUR_NS, 2**63 - 1, 2**64 - 1]
POSE6 = [0.3, 0.5, 0.0, 0.0, 0.0, 0.0]

#: Subscriptions: key -> payloads that must each be dropped (and counted) by the subscriber.
PUBLICATIONS = {
    KEYS.cmd_joints: NOT_A_MAP
    + _bad_maps({"stamp_ns": NOW, "seq": 1, "position": POSE6, "velocity": [0.0] * 6})
    + [_p({"stamp_ns": s, "seq": 7, "position": POSE6, "velocity": [0.0] * 6}) for s in STAMPS]
    + [
        _p({"stamp_ns": NOW, "seq": 1, "position": [0.0] * 1_250_000, "velocity": [0.0] * 6})
    ],  # 10 MB
    KEYS.base_odom: NOT_A_MAP
    + _bad_maps({"stamp_ns": NOW, "x": 0.0, "vx": 0.0})
    + [_p({"stamp_ns": s, "x": 0.0, "vx": 0.0}) for s in STAMPS],
    KEYS.teleop_jog: NOT_A_MAP
    + _bad_maps({"stamp_ns": NOW, "frame": "joint", "velocity": [0.0] * 6})
    + [_p({"stamp_ns": s, "frame": "joint", "velocity": [0.1] * 6}) for s in STAMPS],
    KEYS.state_joints: NOT_A_MAP
    + [_p({"drive_state": "FAULT"}), _p({"drive_state": [1, 2, 3, 4, 5, 6]})]
    + _bad_maps(
        {
            "stamp_ns": NOW,
            "cycle": 1,
            "position": POSE6,
            "velocity": [0.0] * 6,
            "effort": [0.0] * 6,
            "drive_state": ["FAULT"] * 6,
        }
    ),
    KEYS.mode: NOT_A_MAP + _bad_maps({"stamp_ns": NOW, "mode": "TELEOP", "since_ns": NOW}),
    # a well-formed fault from anyone is taken (the access rules decide who may publish): only bad
    # severities
    KEYS.fault: NOT_A_MAP
    + [
        _p({"stamp_ns": NOW, "source": "x", "code": "c", "message": "m", "severity": bad})
        for bad in BAD_VALUES
    ],
}
#: Which publication keys have a subscriber that must report its drops (others are only robust).
COUNTED = (KEYS.cmd_joints, KEYS.base_odom, KEYS.teleop_jog, KEYS.state_joints)
FLOOD = 3000


class Watch:
    """The latest joint state and mode, and every fault, from the stack."""

    def __init__(self, session: zenoh.Session):
        self.joints: JointState | None = None
        self.mode: ModeState | None = None
        self.faults: list[Fault] = []
        self.lock = threading.Lock()
        self.got_state = threading.Event()
        self.subs = [
            session.declare_subscriber(KEYS.state_joints, self._on_state),
            session.declare_subscriber(KEYS.mode, self._on_mode),
            session.declare_subscriber(KEYS.fault, self._on_fault),
        ]

    def _on_state(self, sample):
        try:
            state = JointState.from_bytes(sample.payload.to_bytes())
        except Exception:
            return  # our own hostile publications on this key
        with self.lock:
            self.joints = state
        self.got_state.set()

    def _on_mode(self, sample):
        try:
            self.mode = ModeState.from_bytes(sample.payload.to_bytes())
        except Exception:
            pass

    def _on_fault(self, sample):
        try:
            fault = Fault.from_bytes(sample.payload.to_bytes())
        except Exception:
            return
        with self.lock:
            self.faults.append(fault)

    def fresh_state(self, timeout_s: float = 5.0) -> JointState:
        self.got_state.clear()
        assert self.got_state.wait(timeout_s), "no arm/state/joints"
        return self.joints

    def dropped_keys(self) -> set[str]:
        with self.lock:
            return {f.message.split(":")[0] for f in self.faults if f.code == "dropped_inputs"}

    def close(self):
        for sub in self.subs:
            sub.undeclare()


def _query(session, key: str, payload: bytes) -> tuple[str, object]:
    """('ok', reply) or ('err', ErrorReply); fails when nothing answers."""
    replies = list(session.get(key, payload=payload, timeout=QUERY_TIMEOUT_S))
    assert replies, f"no reply on {key} to {payload[:40]!r}"
    reply = replies[0]
    if reply.ok is not None:
        return "ok", unpack(reply.ok.payload.to_bytes())
    return "err", ErrorReply.from_bytes(reply.err.payload.to_bytes())


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    out = tmp_path_factory.mktemp("fuzz-logs")
    with armctl_stack("--record", str(out)) as (ep, proc, lines):
        session = zenoh.open(session_config(connect=[ep], mode="client"))
        watch = Watch(session)
        try:
            yield session, watch, lines, proc
        finally:
            watch.close()
            session.close()


def _assert_refused(key: str, payload: bytes, kind: str, reply) -> None:
    if kind == "err":
        assert reply.error in ERROR_CODES and reply.error != "internal", (key, payload[:60], reply)
        assert len(reply.message) <= 1100, (key, "an error echoed its input whole")
    else:  # a normal reply: only a refusal or an empty answer is acceptable from hostile input
        if key == KEYS.motion_goal:
            assert not (isinstance(reply, dict) and reply.get("goal_id")), (
                key,
                payload[:60],
                reply,
            )
        assert not (isinstance(reply, dict) and (reply.get("homed") or reply.get("drive_state"))), (
            key,
            reply,
        )


def test_hostile_queries_get_named_errors(stack):
    session, watch, lines, _ = stack
    before = watch.fresh_state()
    for key, corpus in QUERIES.items():
        for payload in corpus:
            kind, reply = _query(session, key, payload)
            _assert_refused(key, payload, kind, reply)
    after = watch.fresh_state()
    assert after.drive_state == before.drive_state
    assert max(abs(a - b) for a, b in zip(after.position, before.position)) < 1e-5


_objects = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**64), 2**64 - 1)
    | st.floats()
    | st.text(max_size=20)
    | st.binary(max_size=20),
    lambda children: (
        st.lists(children, max_size=8) | st.dictionaries(st.text(max_size=12), children, max_size=6)
    ),
    max_leaves=30,
)


@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
@given(
    obj=_objects, key=st.sampled_from([k for k in QUERIES if "/cmd/" not in k and "/sim/" not in k])
)
def test_generated_requests_never_crash_a_service(stack, obj, key):
    """Hypothesis's objects as whole payloads (maps among them): a named error or a normal reply."""
    session, _, _, _ = stack
    try:
        payload = _p(obj)
    except (OverflowError, ValueError):
        return
    kind, reply = _query(session, key, payload)
    if kind == "err":
        assert reply.error != "internal", (key, obj, reply)


def test_hostile_publications_and_floods_are_dropped_and_counted(stack):
    session, watch, lines, _ = stack
    before = watch.fresh_state()
    pubs = {key: session.declare_publisher(key) for key in PUBLICATIONS}
    try:
        for key, corpus in PUBLICATIONS.items():
            for payload in corpus:
                pubs[key].put(payload)
        for key in (
            KEYS.cmd_joints,
            KEYS.base_odom,
            KEYS.teleop_jog,
        ):  # floods: thousands in a second
            for i in range(FLOOD):
                pubs[key].put(NOT_A_MAP[i % len(NOT_A_MAP)] or b"\x00")
    finally:
        for pub in pubs.values():
            pub.undeclare()
    deadline = time.monotonic() + 10.0
    while not set(COUNTED) <= watch.dropped_keys() and time.monotonic() < deadline:
        watch.fresh_state()  # wait on the stack's own stream, not a sleep
    assert set(COUNTED) <= watch.dropped_keys(), (
        f"no dropped_inputs warning for {set(COUNTED) - watch.dropped_keys()}"
    )
    after = watch.fresh_state()
    assert after.drive_state == before.drive_state
    assert max(abs(a - b) for a, b in zip(after.position, before.position)) < 1e-5
    assert watch.mode is None or watch.mode.mode == "OFF", watch.mode
    errors = [
        f for f in watch.faults if f.code != "dropped_inputs" and f.severity in ("error", "fatal")
    ]
    assert not errors, errors


def test_after_the_fuzz_every_service_alive_no_traceback_and_a_good_request_works(stack):
    session, watch, lines, proc = stack
    alive = {
        str(r.ok.key_expr).rsplit("/", 1)[-1]
        for r in session.liveliness().get(KEYS.alive("*"), timeout=5.0)
        if r.ok is not None
    }
    assert {"motor_bridge", "kinematics", "trajectory", "supervisor", "recorder"} <= alive, alive
    assert proc.poll() is None
    kind, reply = _query(session, KEYS.ik, _p(GOOD_IK))
    assert kind == "ok" and reply["solutions"], reply
    kind, reply = _query(session, KEYS.mode_request, _p({"request": "enable"}))
    assert kind == "ok" and reply["mode"] == "READY", reply
    kind, reply = _query(session, KEYS.mode_request, _p({"request": "disable"}))
    assert kind == "ok" and reply["mode"] == "OFF", reply
    text = "".join(lines.all)
    assert "Traceback" not in text, text[text.index("Traceback") - 500 :][:3000]
    assert "internal error" not in text
    assert all(math.isfinite(v) for v in watch.fresh_state().position)
