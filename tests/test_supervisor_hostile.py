"""The supervisor alone on a real Zenoh router, against hostile and surprising inputs (issue 19,
items 9, 11 and 13). The test plays the rest of the stack as a peer: the required services'
liveliness tokens and a bridge that answers `arm/cmd/**` (counting each command) and publishes
`arm/state/joints`. The supervisor is the real service in its own process."""

from __future__ import annotations

import os
import random
import signal
import threading
import time
from pathlib import Path

import msgpack
import pytest
import zenoh

from armctl.client import query
from common.errors import RemoteError
from common.keys import Keys
from common.messages import ENCODING, Fault, JointState, ModeState, MotionStatus, pack
from common.session import session_config
from tests.conftest import endpoint, free_port, start_module, stop_process, wait_alive

KEYS = Keys("arm")
ENABLED, DISABLED, QUICK_STOPPED = "OPERATION ENABLED", "SWITCH ON DISABLED", "QUICK STOP ACTIVE"
REQUIRED = ("motor_bridge", "trajectory", "kinematics")
STATE_PERIOD_S = 0.01
BRIDGES: list[StandInBridge] = []  # closed by the `net` fixture, whatever a test left


class StandInBridge:
    """The bridge as the supervisor sees it: drive commands answered (and counted), joint states
    published every STATE_PERIOD_S with the drives' states and the latched `fault`."""

    def __init__(
        self, session: zenoh.Session, drive_state: str = DISABLED, fault: str | None = None
    ):
        self.session, self.drive_state, self.fault = session, drive_state, fault
        self.cond = threading.Condition()
        self.commands: list[str] = []
        self.running = threading.Event()
        self.pub = session.declare_publisher(KEYS.state_joints, encoding=ENCODING)
        names = ("enable", "disable", "quick_stop", "fault_reset", "home")
        self.handles = [
            session.declare_queryable(KEYS.cmd(n), lambda q, n=n: self._command(n, q))
            for n in names
        ]
        self.handles.append(
            session.declare_queryable(KEYS.motion_cancel, lambda q: self._command("cancel", q))
        )
        self.tokens = [session.liveliness().declare_token(KEYS.alive(n)) for n in REQUIRED]
        self.thread = threading.Thread(target=self._publish, daemon=True)
        self.running.set()
        self.thread.start()
        BRIDGES.append(self)

    def _command(self, name: str, q: zenoh.Query) -> None:
        with self.cond:
            self.commands.append(name)
            if name == "enable":
                self.drive_state = ENABLED
            elif name in ("disable", "quick_stop"):
                self.drive_state = DISABLED
            elif name == "fault_reset":
                self.drive_state, self.fault = DISABLED, None
            self.cond.notify_all()
        q.reply(q.key_expr, pack({}), encoding=ENCODING)

    def _publish(self) -> None:
        cycle = 0
        while self.running.is_set():
            cycle += 1
            with self.cond:
                msg = JointState(
                    stamp_ns=time.time_ns(),
                    cycle=cycle,
                    position=[0.1] * 6,
                    velocity=[0.0] * 6,
                    effort=[0.0] * 6,
                    drive_state=[self.drive_state] * 6,
                    fault=self.fault,
                )
            self.pub.put(msg.to_bytes(), encoding=ENCODING)
            time.sleep(STATE_PERIOD_S)  # the publication rate, not a synchronization

    def close(self) -> None:
        if not self.running.is_set():
            return
        self.running.clear()
        self.thread.join(2)
        for h in self.handles + self.tokens + [self.pub]:
            h.undeclare()


class Watch:
    """arm/mode and arm/fault as a client sees them."""

    def __init__(self, session: zenoh.Session):
        self.cond = threading.Condition()
        self.mode: ModeState | None = None
        self.faults: list[Fault] = []
        self.subs = [
            session.declare_subscriber(KEYS.mode, self._on_mode),
            session.declare_subscriber(KEYS.fault, self._on_fault),
        ]

    def _on_mode(self, s):
        with self.cond:
            self.mode = ModeState.from_bytes(s.payload.to_bytes())
            self.cond.notify_all()

    def _on_fault(self, s):
        with self.cond:
            self.faults.append(Fault.from_bytes(s.payload.to_bytes()))
            self.cond.notify_all()

    def wait(self, predicate, timeout_s: float, what: str) -> None:
        with self.cond:
            if not self.cond.wait_for(lambda: predicate(self), timeout_s):
                raise AssertionError(
                    f"timed out waiting for {what}; mode {self.mode}, faults {self.faults[-5:]}"
                )

    def close(self):
        for s in self.subs:
            s.undeclare()


#: The supervisor's session lease in these tests (the router drops it after this long without a
#: word): longer than the project's 400 ms so a loaded machine's stalls do not lapse it, except
#: where a lapse is the point (the SIGSTOP test).
TEST_LEASE_MS = 2000


class Supervisor:
    """The supervisor service as a process on the router, with its log."""

    def __init__(
        self, ep: str, client: zenoh.Session, log_path: Path, lease_ms: int = TEST_LEASE_MS
    ):
        self.log_path = log_path
        self.proc = start_module(
            "services.supervisor", ep, log_path=log_path, env={"ARM_ZENOH_LEASE_MS": str(lease_ms)}
        )
        wait_alive(client, KEYS.alive("supervisor"), proc=self.proc)

    def log(self) -> str:
        return self.log_path.read_text()

    def stop(self) -> None:
        assert stop_process(self.proc) == 0, self.log()


@pytest.fixture()
def net(tmp_path):
    """A router with its own port (the stand-in's tokens must not leak into other tests), the
    test's session on it, and a way to start the supervisor."""
    ep = endpoint(free_port())
    routers = [zenoh.open(session_config(listen=[ep], mode="router"))]
    session = zenoh.open(session_config(connect=[ep], mode="client"))
    watch = Watch(session)
    started: list[Supervisor] = []

    def supervisor(lease_ms: int = TEST_LEASE_MS) -> Supervisor:
        started.append(
            Supervisor(ep, session, tmp_path / f"supervisor{len(started)}.log", lease_ms)
        )
        return started[-1]

    supervisor.restart_router = lambda: (
        routers[-1].close(),
        routers.append(zenoh.open(session_config(listen=[ep], mode="router"))),
    )
    yield session, watch, supervisor
    for s in started:
        if s.proc.poll() is None:
            s.stop()
    for b in BRIDGES:
        b.close()
    BRIDGES.clear()
    watch.close()
    session.close()
    routers[-1].close()


def mode_request(session, what: str) -> str:
    return query(session, KEYS.mode_request, {"request": what}, 10.0)["mode"]


def ready_arm(net, lease_ms: int = TEST_LEASE_MS):
    session, watch, supervisor = net
    bridge = StandInBridge(session)
    sup = supervisor(lease_ms)
    watch.wait(
        lambda w: w.mode is not None and not w.mode.missing, 10, "every required service seen"
    )
    assert mode_request(session, "enable") == "READY"
    watch.wait(lambda w: w.mode.mode == "READY", 5, "READY on arm/mode")
    return session, watch, bridge, sup


def good_state(**change) -> dict:
    msg = JointState(
        stamp_ns=time.time_ns(),
        cycle=1,
        position=[0.1] * 6,
        velocity=[0.0] * 6,
        effort=[0.0] * 6,
        drive_state=[DISABLED] * 6,
    ).to_dict()
    msg.update(change)
    return msg


def hostile_joint_states() -> list[bytes]:
    now = time.time_ns()
    return [
        pack({"drive_state": "OPERATION ENABLED"}),  # a string: iterates as characters
        pack({"drive_state": [DISABLED] * 6}),  # only drive_state
        pack({"drive_state": [1, 2, 3, 4, 5, 6]}),  # a list of ints
        pack([1, 2, 3]),
        b"",
        b"\xc1\xff garbage",
        pack(good_state())[:-7],
        b'{"drive_state": []}',
        pack(good_state(drive_state=[DISABLED] * 5)),  # five drives
        pack(good_state(position=[float("nan")] * 6)),
        pack(good_state(stamp_ns=now + 3600 * 10**9)),  # from the future
        pack(good_state(stamp_ns=now - 3600 * 10**9)),  # an hour old
        pack(good_state(stamp_ns=2**64 - 1)),
        msgpack.packb(good_state(drive_state=["\u00e9\u0000" * 10] * 6)),
    ]


def test_malformed_joint_states_are_dropped_counted_and_change_nothing(net):
    session, watch, bridge, sup = ready_arm(net)
    pub = session.declare_publisher(KEYS.state_joints, encoding=ENCODING)
    try:
        for payload in hostile_joint_states():
            pub.put(payload, encoding=ENCODING)
        watch.wait(
            lambda w: any(
                f.code == "dropped_inputs"
                and KEYS.state_joints in f.message
                and f.source == "supervisor"
                for f in w.faults
            ),
            5,
            "a dropped_inputs warning naming arm/state/joints",
        )
        # The mode request below is handled after every sample above (one worker, in order).
        assert mode_request(session, "ready") == "READY"
    finally:
        pub.undeclare()
    assert watch.mode.mode == "READY", watch.mode
    assert "quick_stop" not in bridge.commands
    assert all(f.severity == "warning" for f in watch.faults if f.source == "supervisor")
    assert sup.proc.poll() is None and "Traceback" not in sup.log(), sup.log()
    # A good joint state still counts: the drives dropping out is a fault.
    with bridge.cond:
        bridge.drive_state = "FAULT"
    watch.wait(
        lambda w: w.mode.mode == "FAULT" and "drives_disabled" in w.mode.reason,
        5,
        "FAULT drives_disabled",
    )


def test_malformed_faults_statuses_and_requests_are_refused_or_dropped(net):
    session, watch, bridge, sup = ready_arm(net)
    now = time.time_ns()
    fault = Fault(stamp_ns=now, source="x", code="c", message="m", severity="error").to_dict()
    status = MotionStatus(
        stamp_ns=now, goal_id="g", type="joint", state="active", progress=0.0
    ).to_dict()
    bad_faults = [
        pack(dict(fault, severity="ERROR")),
        pack(dict(fault, stamp_ns=now + 3600 * 10**9)),
        pack(dict(fault, stamp_ns=now - 3600 * 10**9)),
        pack("error"),
        b"\xc1",
        pack([fault]),
    ]
    bad_statuses = [
        pack(dict(status, stamp_ns=now + 3600 * 10**9)),
        pack(dict(status, state=1)),
        pack({}),
        pack(dict(status, stamp_ns=-1)),
    ]
    for key, payloads in ((KEYS.fault, bad_faults), (KEYS.motion_status, bad_statuses)):
        pub = session.declare_publisher(key, encoding=ENCODING)
        for payload in payloads:
            pub.put(payload, encoding=ENCODING)
        pub.undeclare()
    for payload in (
        b"",
        b"\xc1",
        pack([1]),
        pack({"request": "x" * 1_000_000}),
        pack({"request": ["enable"]}),
    ):
        replies = list(session.get(KEYS.mode_request, payload=payload, timeout=10))
        assert len(replies) == 1 and replies[0].err is not None
        err = msgpack.unpackb(replies[0].err.payload.to_bytes())
        assert err["error"] == "bad_request" and len(err["message"]) < 1100, err
    watch.wait(
        lambda w: (
            {KEYS.fault, KEYS.motion_status}
            <= {
                k
                for f in w.faults
                if f.code == "dropped_inputs"
                for k in (KEYS.fault, KEYS.motion_status)
                if f.message.startswith(k + ":")
            }
        ),
        5,
        "dropped_inputs warnings naming arm/fault and arm/motion/status",
    )
    assert mode_request(session, "ready") == "READY"
    assert watch.mode.mode == "READY" and "quick_stop" not in bridge.commands, watch.mode
    assert sup.proc.poll() is None and "Traceback" not in sup.log(), sup.log()


HOSTILE_VALUES = [
    None,
    True,
    -1,
    2**63,
    -(2**63),
    2**64 - 1,
    float("nan"),
    float("inf"),
    -1e308,
    "",
    "\u00e9\u0000\ud7ff",
    "x" * 100_000,
    [],
    [1] * 7,
    ["OPERATION ENABLED"] * 1000,
    {},
    {"a": {"b": [None]}},
    b"\x00" * 10,
]


def nested(depth: int):
    value: list = []
    for _ in range(depth):
        value = [value]
    return value


def corpus(template: dict, rng: random.Random) -> list[bytes]:
    """Every field of a good message replaced by every hostile value, the field missing, the
    whole payload as something else, truncations and random bytes."""
    good = pack(template)
    out = [pack(dict(template, **{k: v})) for k in template for v in HOSTILE_VALUES]
    out += [pack({k: v for k, v in template.items() if k != key}) for key in template]
    out += [pack(v) for v in HOSTILE_VALUES if not isinstance(v, dict)]
    out += [good[:n] for n in range(1, len(good), 7)]
    out += [rng.randbytes(rng.randint(1, 64)) for _ in range(30)]
    out += [
        msgpack.packb(nested(1000)),
        b'{"stamp_ns": 1}',
        b"\xdf\xff\xff\xff\xff",
        pack("x" * 10_000_000),
    ]
    return out


def test_a_corpus_of_hostile_inputs_on_every_supervisor_key_changes_nothing(net):
    """Every subscription of the supervisor and its queryable, a few hundred hostile inputs
    each: dropped and counted (a warning naming each key) or refused with bad_request; the arm
    stays READY, no drive command goes out, no traceback, and a good request works after."""
    session, watch, bridge, sup = ready_arm(net)
    rng, now = random.Random(19), time.time_ns()
    templates = {
        KEYS.state_joints: dict(good_state(), drive_state=[ENABLED] * 6),
        KEYS.fault: Fault(
            stamp_ns=now, source="fuzz", code="c", message="m", severity="info"
        ).to_dict(),
        KEYS.motion_status: MotionStatus(
            stamp_ns=now, goal_id="g", type="joint", state="succeeded", progress=1.0
        ).to_dict(),
    }
    for key, template in templates.items():
        pub = session.declare_publisher(key, encoding=ENCODING)
        for payload in corpus(template, rng):
            pub.put(payload, encoding=ENCODING)
        pub.undeclare()
    for payload in corpus({"request": "ready"}, rng):
        replies = list(session.get(KEYS.mode_request, payload=payload, timeout=10))
        assert len(replies) == 1, payload[:40]
        if replies[0].err is not None:
            err = msgpack.unpackb(replies[0].err.payload.to_bytes())
            assert err["error"] == "bad_request" and len(err["message"]) <= 1000, err
    keys = set(templates) | {KEYS.mode_request}
    watch.wait(
        lambda w: keys <= {f.message.split(":")[0] for f in w.faults if f.code == "dropped_inputs"},
        10,
        "a dropped_inputs warning naming every key",
    )
    assert mode_request(session, "ready") == "READY"
    assert watch.mode.mode == "READY", watch.mode
    assert set(bridge.commands) <= {"enable"}, bridge.commands
    assert not [f for f in watch.faults if f.source == "supervisor" and f.severity != "warning"], (
        watch.faults
    )
    assert sup.proc.poll() is None and "Traceback" not in sup.log(), sup.log()[-3000:]


@pytest.mark.parametrize(
    "drive_state,fault,expected",
    [
        (QUICK_STOPPED, None, "QUICK STOP ACTIVE"),
        ("FAULT", None, "FAULT"),
        (DISABLED, "supervisor_lost", "supervisor_lost"),
    ],
)
def test_a_restarted_supervisor_finds_the_latched_fault(net, drive_state, fault, expected):
    """Item 11: the supervisor starts in FAULT when the drives are quick-stopped or faulted, or
    the bridge holds a latched fault; enable alone is refused, reset clears it."""
    session, watch, supervisor = net
    bridge = StandInBridge(session, drive_state, fault)
    supervisor()
    watch.wait(lambda w: w.mode is not None, 10, "arm/mode")
    assert watch.mode.mode == "FAULT" and expected in watch.mode.reason, (
        watch.mode
    )  # the first mode shown
    watch.wait(lambda w: not w.mode.missing, 10, "every required service seen")
    with pytest.raises(RemoteError) as err:
        mode_request(session, "enable")
    assert err.value.code == "invalid_transition"
    assert "enable" not in bridge.commands
    assert mode_request(session, "reset") == "OFF" and "fault_reset" in bridge.commands
    assert mode_request(session, "enable") == "READY"


def test_a_supervisor_that_finds_the_drives_idle_starts_in_off(net):
    session, watch, supervisor = net
    _bridge = StandInBridge(session, DISABLED, None)  # kept: it answers while the test runs
    supervisor()
    watch.wait(lambda w: w.mode is not None, 10, "arm/mode")
    assert watch.mode.mode == "OFF", watch.mode
    watch.wait(lambda w: not w.mode.missing, 10, "every required service seen")
    assert mode_request(session, "enable") == "READY"


def test_a_stalled_supervisor_does_not_blame_a_service_for_its_own_stall(net):
    """Item 13: SIGSTOP the supervisor for 2 s (its lease is 400 ms): the router drops its
    session, and on SIGCONT it sees every token go and come back. The arm must fault (the
    bridge would have stopped the drives) but the reason is the supervisor's own stall."""
    session, watch, bridge, sup = ready_arm(net, lease_ms=400)  # the project's lease
    os.kill(sup.proc.pid, signal.SIGSTOP)
    try:
        time.sleep(2.0)  # the stall under test, not a synchronization
    finally:
        os.kill(sup.proc.pid, signal.SIGCONT)
    watch.wait(lambda w: w.mode.mode == "FAULT", 10, "FAULT after the stall")
    assert "service_lost" not in watch.mode.reason and "supervisor_stalled" in watch.mode.reason, (
        watch.mode
    )
    assert not any(f.code == "service_lost" for f in watch.faults), watch.faults
    with bridge.cond:  # the FAULT's quick stop reaches the bridge once the session is back
        assert bridge.cond.wait_for(lambda: "quick_stop" in bridge.commands, 6), (
            bridge.commands,
            sup.log(),
        )
    watch.wait(lambda w: not w.mode.missing, 10, "every token seen again")
    assert mode_request(session, "reset") == "OFF"
    assert mode_request(session, "enable") == "READY"


def test_arm_mode_carries_the_supervisor_s_session_as_its_source(net):
    """So the trajectory can take arm/mode from the supervisor only (issue 19.14): the source
    of every arm/mode sample is the session that answers arm/info as the supervisor."""
    session, watch, supervisor = net
    seen: list = []
    got = threading.Event()
    sub = session.declare_subscriber(KEYS.mode, lambda s: (seen.append(s.source_info), got.set()))
    supervisor()
    try:
        assert got.wait(10), "no arm/mode"
        replies = [
            r
            for r in session.get(KEYS.info, target=zenoh.QueryTarget.ALL, timeout=5)
            if r.ok is not None
        ]
        zids = [
            str(r.replier_id.zid)
            for r in replies
            if msgpack.unpackb(r.ok.payload.to_bytes()).get("service") == "supervisor"
        ]
        assert len(zids) == 1 and seen[0] is not None and str(seen[0].source_id.zid) == zids[0], (
            zids,
            seen,
        )
    finally:
        sub.undeclare()


def test_a_router_restart_is_the_supervisor_s_lost_link_not_a_lost_service(net):
    """The router goes away and comes back: every token goes with the supervisor's own link.
    FAULT (its commands could not reach the bridge meanwhile), named link_lost."""
    session, watch, bridge, sup = ready_arm(net)
    net[2].restart_router()
    watch.wait(
        lambda w: w.mode.mode == "FAULT" and not w.mode.missing,
        20,
        "FAULT once every token is back",
    )
    assert "link_lost" in watch.mode.reason and "service_lost" not in watch.mode.reason, (
        watch.mode,
        sup.log(),
    )
    assert mode_request(session, "reset") == "OFF"


def test_the_stall_watch_reports_a_stall_while_it_lasts_and_for_the_grace_after():
    from services.supervisor.watch import LinkWatch, StallWatch, own_cause

    now = [100.0]
    watch = StallWatch(stall_s=0.2, grace_s=1.0, clock=lambda: now[0])
    link = LinkWatch(grace_s=1.0, clock=lambda: now[0])
    for _ in range(10):  # ticking normally: no stall
        now[0] += 0.05
        watch.tick()
    assert watch.recent() == 0.0 and own_cause(watch, link) is None
    now[0] += 0.15  # a short hiccup is not a stall
    watch.tick()
    assert watch.recent() == 0.0
    now[0] += 2.0  # stopped: seen before the ticker runs again...
    assert watch.recent() == pytest.approx(2.0)
    watch.tick()  # ...and after it did, for the grace
    for _ in range(10):
        now[0] += 0.05
        watch.tick()
    assert watch.recent() == pytest.approx(2.0)
    code, detail = own_cause(watch, link)
    assert code == "supervisor_stalled" and "2.00 s" in detail
    for _ in range(20):
        now[0] += 0.05
        watch.tick()
    assert watch.recent() == 0.0 and own_cause(watch, link) is None
