"""Who may move the arm: user/password login and access control on the router.

Real parts: `python -m armctl router --listen tcp/127.0.0.1:PORT --config FILE` as a subprocess,
FILE being the shipped deploy/zenoh/router.json5 with only its dictionary path pointed at this
test's users.txt; clients opened with the shipped deploy/zenoh/client-{service,operator,
viewer}.json5, the test's passwords in place of REPLACE-ME (through common.session.
session_config, as every tool opens them); and the real motor bridge (`python -m
services.motor_bridge --sim --config client-service.json5`) as the receiver of setpoints.

Whether a setpoint reached the bridge is read from the bridge's own `arm/bridge/stats`: its
`setpoint_lead_min_ms` is the smallest (stamp - arrival) of the setpoints that arrived since the
previous report, every received setpoint counted (the drives are never enabled here: nothing is
followed). Each setpoint sent here carries a stamp far in the past that no other setpoint has
(-1000 s, -2000 s, ...), so a report shows which arrived.

Stand-ins: `arm/ik`, `arm/fk`, `arm/motion/goal` and `arm/mode/request` are served by a session in
the service role that answers every query it gets (the real kinematics, trajectory and
supervisor are not started), so a query that reaches them always has a reply.

What Zenoh 1.10 does, as asserted: a session without credentials, with a wrong password or an
unknown user is refused in the handshake (zenoh.open raises zenoh.ZError "Unable to connect to
any of ..." at once). A denied put is dropped at the router without a word to the sender; a
denied query completes at once with no reply (neither ok nor err), well before its timeout.

Ordering without sleeps: a router handles one link's messages in order, and one link carries
messages of one priority in order (declarations go at least as fast as data). So after a
session's put (or declaration), its query that gets an answer proves the router has already
handled the put; whatever the router forwarded from it is queued ahead of anything sent to the
same destination afterwards. On the receiving side only a channel, or one callback, keeps that
order: zenoh-python runs each subscriber's callback on a thread of its own, so two subscribers'
callbacks see samples in any order.
"""

from __future__ import annotations

import json
import queue
import secrets
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from common.keys import Keys
from common.messages import ENCODING, JointCommand, JointState, pack, unpack
from common.session import session_config
from hybrid_arm.testing import Topic, Watcher
from tests.conftest import REPO, Lines, endpoint, free_port, start_module, stop_process, wait_alive

DEPLOY = REPO / "deploy" / "zenoh"
DICTIONARY_PLACEHOLDER = '"/etc/hybrid-arm/zenoh/users.txt"'
PASSWORD_PLACEHOLDER = 'password: "REPLACE-ME"'
USERS = {"service": "arm-service", "operator": "arm-operator", "viewer": "arm-viewer"}
STRANGER = "arm-stranger"  # in the dictionary, in no subject of router.json5
KEYS = Keys()  # the shipped files use the root `arm`
START_TIMEOUT_S = 30.0
REPLY_TIMEOUT_S = 10.0
REFUSED_WITHIN_S = REPLY_TIMEOUT_S / 2  # a denied query ends at once; a lost one would time out
REPORT_TIMEOUT_S = 10.0  # arm/bridge/stats comes at 1 Hz
REPORTS_UNTIL = 5  # a setpoint is in the next report or the one after


def _replace_once(text: str, old: str, new: str, what: str) -> str:
    assert text.count(old) == 1, f"{what}: expected {old!r} exactly once"
    return text.replace(old, new)


class Deployment:
    """The router started from the shipped configuration, and the client files for each role."""

    def __init__(self, tmp):
        self.passwords = {user: secrets.token_urlsafe(16) for user in [*USERS.values(), STRANGER]}
        self.users_file = tmp / "users.txt"
        self.users_file.write_text("".join(f"{u}:{p}\n" for u, p in self.passwords.items()))
        self.router_config = tmp / "router.json5"
        self.router_config.write_text(
            _replace_once(
                (DEPLOY / "router.json5").read_text(),
                DICTIONARY_PLACEHOLDER,
                json.dumps(str(self.users_file)),
                "router.json5",
            )
        )
        self.client_configs = {}
        for role, user in USERS.items():
            self.client_configs[role] = self.client_config(
                role, self.passwords[user], tmp / f"client-{role}.json5"
            )
        self.endpoint = endpoint(free_port())
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "armctl",
                "router",
                "--listen",
                self.endpoint,
                "--config",
                str(self.router_config),
            ],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines = Lines(self.proc)
        try:
            self.lines.wait_for("router on", START_TIMEOUT_S)  # printed once the router listens
        except (queue.Empty, AssertionError):
            stop_process(self.proc)
            raise AssertionError(
                f"armctl router did not start: {''.join(self.lines.all)}"
            ) from None

    @staticmethod
    def client_config(role: str, password: str, path):
        text = (DEPLOY / f"client-{role}.json5").read_text()
        assert f'user: "{USERS[role]}"' in text, f"client-{role}.json5 logs in as {USERS[role]}"
        path.write_text(
            _replace_once(
                text,
                PASSWORD_PLACEHOLDER,
                f"password: {json.dumps(password)}",
                f"client-{role}.json5",
            )
        )
        return path

    def config(self, role: str) -> zenoh.Config:
        return session_config(connect=[self.endpoint], config_file=str(self.client_configs[role]))

    def open(self, role: str) -> zenoh.Session:
        return zenoh.open(self.config(role))

    def close(self) -> None:
        assert stop_process(self.proc) == 0, "".join(self.lines.all)


@pytest.fixture(scope="module")
def deployment(tmp_path_factory):
    d = Deployment(tmp_path_factory.mktemp("acl"))
    yield d
    d.close()


class StandIns:
    """Queryables in the service role that answer every query, and remember what they got."""

    KEYS = (KEYS.ik, KEYS.fk, KEYS.motion_goal, KEYS.mode_request)

    def __init__(self, session: zenoh.Session):
        self.got: dict[str, list] = {k: [] for k in self.KEYS}
        self.queryables = [session.declare_queryable(k, self._answer) for k in self.KEYS]

    def _answer(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        self.got[key].append(
            unpack(query.payload.to_bytes()) if query.payload is not None else None
        )
        query.reply(query.key_expr, pack({"answered": key}), encoding=ENCODING)


@pytest.fixture(scope="module")
def service(deployment):
    """A session in the service role."""
    session = deployment.open("service")
    yield session
    session.close()


@pytest.fixture(scope="module")
def stand_ins(service):
    return StandIns(service)


@pytest.fixture(scope="module")
def viewer(deployment):
    session = deployment.open("viewer")
    yield session
    session.close()


@pytest.fixture(scope="module")
def operator(deployment):
    session = deployment.open("operator")
    yield session
    session.close()


class BridgeReports(Watcher):
    """`dropped_setpoints_by_reason` of each arm/bridge/stats, in order. The bridge counts every
    setpoint that reaches it and that it refuses, by reason: these tests send refused ones as
    markers (stale: `stamp`; oversized: `too_large`), so nothing they send can move the arm."""

    def __init__(self, session: zenoh.Session):
        super().__init__(
            session,
            Topic(
                KEYS.bridge_stats,
                keep=None,
                decode=lambda payload: dict(
                    unpack(payload).get("dropped_setpoints_by_reason") or {}
                ),
            ),
        )
        self.read = 0  # reports taken so far

    def _next(self) -> dict:
        """The next report not taken yet (AssertionError after REPORT_TIMEOUT_S)."""
        self.wait(
            lambda w: w.count(KEYS.bridge_stats) > w.read,
            REPORT_TIMEOUT_S,
            "the next arm/bridge/stats",
        )
        with self.cond:
            self.read += 1
            return self.history(KEYS.bridge_stats)[self.read - 1]

    def fresh(self) -> dict:
        """Skip what came so far and wait for a new report, the baseline: what arrives at the
        bridge from now on is in the reports that follow."""
        with self.cond:
            self.read = self.count(KEYS.bridge_stats)
        return self._next()

    def until(self, arrived, reports: int = REPORTS_UNTIL) -> list:
        """Reports up to the first that satisfies `arrived`, that one included."""
        seen = []
        while len(seen) < reports:
            try:
                report = self._next()
            except AssertionError:
                break
            seen.append(report)
            if arrived(report):
                return seen
        raise AssertionError(
            f"no arm/bridge/stats showed the setpoint; drops by reason since: {seen}"
        )


@pytest.fixture(scope="module")
def bridge(deployment, service, tmp_path_factory):
    """The real motor bridge, simulated drives, logged in with the shipped service configuration."""
    log = tmp_path_factory.mktemp("logs") / "motor_bridge.log"
    proc = start_module(
        "services.motor_bridge",
        deployment.endpoint,
        "--sim",
        "--config",
        str(deployment.client_configs["service"]),
        log_path=log,
    )
    try:
        wait_alive(service, KEYS.alive("motor_bridge"), proc=proc)
    except (RuntimeError, TimeoutError):
        stop_process(proc)
        raise AssertionError(f"the motor bridge did not come up: {log.read_text()}") from None
    reports = BridgeReports(service)
    yield reports
    reports.close()
    assert stop_process(proc) == 0, log.read_text()


def oversized() -> bytes:
    """A setpoint the bridge refuses by its size, before decoding it: a marker that moves "
    "nothing."""
    return pack(
        {
            "stamp_ns": time.time_ns(),
            "seq": 1,
            "position": [0.0] * 6,
            "velocity": [0.0] * 6,
            "padding": "x" * 8192,
        }
    )


def setpoint(lead_s: float) -> bytes:
    """A setpoint stamped `lead_s` from now (negative: in the past, as no planner would)."""
    return JointCommand(
        stamp_ns=time.time_ns() + int(lead_s * 1e9), seq=1, position=[0.0] * 6, velocity=[0.0] * 6
    ).to_bytes()


def ask(session: zenoh.Session, key: str, request=None) -> tuple[list, float]:
    """(replies as ("ok"|"err", payload), seconds until the query completed)."""
    start = time.monotonic()
    out = []
    for reply in session.get(
        key, payload=pack(request or {}), encoding=ENCODING, timeout=REPLY_TIMEOUT_S
    ):
        if reply.ok is not None:
            out.append(("ok", unpack(reply.ok.payload.to_bytes())))
        else:
            out.append(("err", unpack(reply.err.payload.to_bytes())))
    return out, time.monotonic() - start


# ------------------------------------------------------------------------------------- login
def test_no_credentials_is_refused(deployment):
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(session_config(connect=[deployment.endpoint]))
    deployment.open("viewer").close()  # the router itself was there to be reached


def test_wrong_password_or_unknown_user_is_refused(deployment, tmp_path):
    wrong = Deployment.client_config(
        "viewer", "not-" + deployment.passwords["arm-viewer"], tmp_path / "wrong.json5"
    )
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(session_config(connect=[deployment.endpoint], config_file=str(wrong)))
    unknown = session_config(connect=[deployment.endpoint])
    unknown.insert_json5("transport/auth/usrpwd/user", json.dumps("arm-nobody"))
    unknown.insert_json5(
        "transport/auth/usrpwd/password", json.dumps(deployment.passwords["arm-viewer"])
    )
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(unknown)
    deployment.open("viewer").close()


def test_a_user_in_no_role_may_do_nothing(deployment, service, stand_ins):
    """Logged in, but not named in any subject: default_permission "deny" for everything."""
    stranger = session_config(connect=[deployment.endpoint])
    stranger.insert_json5("transport/auth/usrpwd/user", json.dumps(STRANGER))
    stranger.insert_json5(
        "transport/auth/usrpwd/password", json.dumps(deployment.passwords[STRANGER])
    )
    with zenoh.open(stranger) as session:
        replies, took = ask(session, KEYS.ik, {"position": [0.3, 0.2, 0.4], "pitch": 0.0})
    assert replies == [] and took < REFUSED_WITHIN_S
    assert stand_ins.got[KEYS.ik] == []


# ------------------------------------------------------------------------------------ viewer
def test_viewer_asks_kinematics_and_watches_the_services(
    deployment, service, viewer, bridge, stand_ins
):
    for key in (KEYS.ik, KEYS.fk):
        replies, _ = ask(viewer, key, {"joints": [0.0] * 6})
        assert replies == [("ok", {"answered": key})]
    wait_alive(viewer, KEYS.alive("motor_bridge"))  # liveliness under arm/alive/**
    alive = [
        str(r.ok.key_expr)
        for r in viewer.liveliness().get(KEYS.alive("*"), timeout=REPLY_TIMEOUT_S)
        if r.ok
    ]
    assert KEYS.alive("motor_bridge") in alive


def test_viewer_receives_state_mode_and_faults(service, viewer, bridge):
    states: queue.Queue = queue.Queue()
    sub = viewer.declare_subscriber(KEYS.state_all, lambda s: states.put(s.payload.to_bytes()))
    try:
        state = JointState.from_bytes(
            states.get(timeout=REPLY_TIMEOUT_S)
        )  # the bridge's, every cycle
    finally:
        sub.undeclare()
    assert len(state.drive_state) == 6
    for key in (KEYS.mode, KEYS.fault):
        got = threading.Event()
        sub = viewer.declare_subscriber(key, lambda s: got.set())
        try:  # until the router has the subscription: each put is a fresh try, no sleep
            deadline = time.monotonic() + REPLY_TIMEOUT_S
            while not got.is_set() and time.monotonic() < deadline:
                service.put(key, pack({"test": key}), encoding=ENCODING)
                got.wait(0.05)
        finally:
            sub.undeclare()
        assert got.is_set(), f"the viewer got no {key}"


def test_viewer_setpoint_never_reaches_the_bridge(service, viewer, bridge, stand_ins):
    base = bridge.fresh()
    viewer.put(
        KEYS.cmd_joints, setpoint(-2000.0), encoding=ENCODING
    )  # stale: counted as `stamp` if it came
    # The viewer's query follows its put on the same link: once it is answered, the router has
    # handled the put, and had it forwarded the put, it would be queued to the bridge ahead of
    # the service's marker below.
    replies, _ = ask(viewer, KEYS.ik, {"position": [0.3, 0.2, 0.4], "pitch": 0.0})
    assert replies and replies[0][0] == "ok"
    service.put(KEYS.cmd_joints, oversized(), encoding=ENCODING)
    seen = bridge.until(lambda r: r.get("too_large", 0) > base.get("too_large", 0))
    assert all(r.get("stamp", 0) == base.get("stamp", 0) for r in seen), (
        f"the viewer's setpoint arrived: {seen}"
    )


def test_viewer_queries_that_move_the_arm_are_refused(service, viewer, bridge, stand_ins):
    for key, request in (
        (KEYS.motion_goal, {"type": "joint", "joints": [0.0] * 6}),
        (KEYS.mode_request, {"request": "enable"}),
        (KEYS.cmd("quick_stop"), {}),
    ):  # served by the real bridge
        replies, took = ask(viewer, key, request)
        assert replies == [], f"{key}: {replies}"
        assert took < REFUSED_WITHIN_S, f"{key}: no reply, but only after {took:.1f} s"
    assert stand_ins.got[KEYS.motion_goal] == [] and stand_ins.got[KEYS.mode_request] == []


def test_viewer_does_not_see_the_setpoints(service, viewer, bridge):
    """Subscribing arm/cmd/joints is not the viewer's: the setpoints never come, the faults
    after them do.

    Declared in this order, on one link: once the router forwards a fault it has the viewer's
    cmd subscription too, and the setpoint published before each fault would be forwarded ahead
    of it. The setpoints go into a channel, which the session fills in arrival order; the fault
    callback (zenoh-python runs each callback on its own thread) runs after that."""
    setpoints = viewer.declare_subscriber(KEYS.cmd_joints, zenoh.handlers.FifoChannel(1000))
    fault = threading.Event()
    faults = viewer.declare_subscriber(KEYS.fault, lambda s: fault.set())
    try:
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        while not fault.is_set() and time.monotonic() < deadline:  # until the subscriptions are in
            service.put(KEYS.cmd_joints, setpoint(1.0), encoding=ENCODING)
            service.put(KEYS.fault, pack({"test": "marker"}), encoding=ENCODING)
            fault.wait(0.05)
        assert fault.is_set(), "the viewer got no arm/fault"
        assert setpoints.try_recv() is None, "the viewer received a setpoint"
    finally:
        faults.undeclare()
        setpoints.undeclare()


@pytest.mark.parametrize("role", ["viewer", "operator"])
def test_only_services_serve_or_declare_liveliness(
    deployment, service, viewer, operator, bridge, role, stand_ins
):
    """A person's session cannot pose as a service: its queryable and its token stay unknown."""
    session = {"viewer": viewer, "operator": operator}[role]
    fake = session.declare_queryable(
        KEYS.motion_cancel, lambda q: q.reply(q.key_expr, pack({"fake": role}))
    )
    token = session.liveliness().declare_token(KEYS.alive(f"fake_{role}"))
    try:
        replies, _ = ask(
            session, KEYS.ik, {"joints": [0.0] * 6}
        )  # the router has both declarations now
        assert replies and replies[0][0] == "ok"
        replies, _ = ask(service, KEYS.motion_cancel, {})  # no one else serves it here
        assert replies == [], f"a {role}'s queryable answered: {replies}"
        alive = [
            str(r.ok.key_expr)
            for r in service.liveliness().get(KEYS.alive("*"), timeout=REPLY_TIMEOUT_S)
            if r.ok
        ]
        assert KEYS.alive("motor_bridge") in alive and KEYS.alive(f"fake_{role}") not in alive, (
            alive
        )
    finally:
        token.undeclare()
        fake.undeclare()


# ---------------------------------------------------------------------------------- operator
def test_operator_setpoint_reaches_the_bridge(operator, bridge):
    base = bridge.fresh()
    operator.put(KEYS.cmd_joints, setpoint(-3000.0), encoding=ENCODING)
    seen = bridge.until(lambda r: r.get("stamp", 0) > base.get("stamp", 0))
    assert seen[-1]["stamp"] == base.get("stamp", 0) + 1, seen


def test_operator_queries_get_through(service, operator, bridge, stand_ins):
    for key, request in (
        (KEYS.motion_goal, {"type": "joint", "joints": [0.0] * 6}),
        (KEYS.mode_request, {"request": "enable"}),
        (KEYS.ik, {"position": [0.3, 0.2, 0.4], "pitch": 0.0}),
        (KEYS.fk, {"joints": [0.0] * 6}),
    ):
        replies, _ = ask(operator, key, request)
        assert replies == [("ok", {"answered": key})], key
        assert stand_ins.got[key][-1] == request
    replies, _ = ask(
        operator, KEYS.cmd("quick_stop"), {}
    )  # the real bridge answers (drives stay disabled)
    assert len(replies) == 1 and replies[0][0] == "ok" and len(replies[0][1]["drive_state"]) == 6, (
        replies
    )


def test_operator_reads_everything(service, operator, bridge):
    got = threading.Event()
    keys: set[str] = set()

    def on_sample(sample: zenoh.Sample) -> None:
        keys.add(str(sample.key_expr))
        if KEYS.cmd_joints in keys and KEYS.state_joints in keys:
            got.set()

    sub = operator.declare_subscriber(KEYS.everything, on_sample)
    try:
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        while not got.is_set() and time.monotonic() < deadline:  # until the subscription is in
            service.put(KEYS.cmd_joints, setpoint(1.0), encoding=ENCODING)
            got.wait(0.05)
    finally:
        sub.undeclare()
    assert got.is_set(), f"the operator saw only {sorted(keys)}"
