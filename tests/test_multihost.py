"""Another host reaches the robot PC's router over a real (virtual) network, and notices a cut.

Two network namespaces joined by a veth pair stand for the robot PC and a workstation
(tests/netns.py). `armctl up --sim --listen tcp/ROBOT_IP:7447` runs in the robot namespace;
in the workstation namespace a client (this module run as a script, `python -m
tests.test_multihost ENDPOINT`) connects to that router, queries `arm/ik`, watches
`arm/state/**` and `arm/alive/**` and prints what it sees as JSON lines, which the test reads
with timeouts. `armctl ik ... --connect tcp/ROBOT_IP:7447` runs there too. Then the link is
cut, twice: by pulling the workstation's "cable" (`ip link set down`: carrier lost at both
ends) and by dropping every packet between the hosts with both interfaces up (a dead switch, a
frozen host). Either way nothing tells either side: the client notices from Zenoh's lease
(common/session.py, 400 ms), which must happen within LOSS_BOUND_S; when the link comes back
the client's session reconnects on its own, the liveliness tokens and joint states return.

Skipped, with the reason, where network namespaces cannot be created (not root, no `ip`, ...).
"""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from common.keys import Keys
from common.messages import ENCODING, pack, unpack
from common.session import LEASE_MS, session_config
from tests.conftest import UP_TIMEOUT_S, Lines, stop_process
from tests.netns import BLACKHOLE, CARRIER, Hosts, namespaces_left, netns_available, two_hosts

#: The router's port on the robot's own address: the namespace is fresh, nothing else listens.
PORT = 7447
SERVICES = ("motor_bridge", "kinematics", "trajectory", "supervisor")
#: The paper's point A: the tool at [0.30, 0.20, 0.40] m, approach pitch 0, yaw free.
POINT_A = {"position": [0.30, 0.20, 0.40], "pitch": 0.0}
#: The client must see the robot gone within this long after the cut. The lease is 400 ms
#: (Zenoh expires a link after a lease without hearing from the other side); the rest is slack
#: for a loaded 2-core machine running the whole stack next to the test.
LOSS_BOUND_S = 3.0
#: The client reconnects on its own: a Zenoh client retries its router every 1 s, backing off
#: to every 4 s (connect/retry defaults: period_init_ms 1000, period_max_ms 4000), so within
#: ~4 s of the link's return plus a connection's set-up; measured ~1 s here.
RECONNECT_BOUND_S = 15.0
#: The client calls joint states stale after this long without one (500 Hz when all is well).
STALE_S = 0.5
STEP_TIMEOUT_S = 20.0


# --- the client, run inside the workstation namespace -------------------------------------------


def client_main(argv: list[str]) -> int:
    """Connect to the router at argv[0]; print JSON lines (each with `t`, time.monotonic()):
    connected, transport open/closed, alive/gone per service, joint_state (the first one, and
    the first after a gap), stale, lost (transport closed or no service alive), ik (on "ik" on
    stdin, and once at start). "quit" on stdin (or its end) stops it."""
    endpoint = argv[0]
    keys = Keys(argv[1] if len(argv) > 1 else "arm")
    out_lock = threading.Lock()

    def emit(event: str, **fields) -> None:
        with out_lock:
            print(json.dumps({"event": event, "t": time.monotonic(), **fields}), flush=True)

    state = {"last_t": None, "cycle": None, "fresh": False, "alive": set(), "up": False}
    lock = threading.Lock()

    def on_state(sample: zenoh.Sample) -> None:
        if str(sample.key_expr) != keys.state_joints:
            return
        msg = unpack(sample.payload.to_bytes())
        now = time.monotonic()
        with lock:
            state["last_t"], state["cycle"] = now, msg.get("cycle")
            first = not state["fresh"]
            state["fresh"] = True
        if first:
            emit("joint_state", cycle=msg.get("cycle"), position=msg.get("position"))

    def lost(via: str) -> None:
        with lock:
            was_up, state["up"] = state["up"], False
        if was_up:
            emit("lost", via=via)

    def on_alive(sample: zenoh.Sample) -> None:
        name = keys.service_of(sample.key_expr)
        with lock:
            if sample.kind == zenoh.SampleKind.PUT:
                state["alive"].add(name)
            else:
                state["alive"].discard(name)
            left = set(state["alive"])
            all_up = (
                sample.kind == zenoh.SampleKind.PUT and left >= set(SERVICES) and not state["up"]
            )
            state["up"] = state["up"] or all_up
        emit(
            "alive" if sample.kind == zenoh.SampleKind.PUT else "gone",
            service=name,
            alive=sorted(left),
        )
        if all_up:
            emit("all_alive", alive=sorted(left))
        if not left:
            lost("liveliness")

    def on_transport(event) -> None:
        whatami = str(event.transport.whatami).rsplit(".", 1)[-1].lower()
        opened = event.kind == zenoh.SampleKind.PUT
        emit(
            "transport",
            kind="open" if opened else "closed",
            whatami=whatami,
            zid=str(event.transport.zid),
        )
        if not opened and whatami == "router":
            lost("transport")

    def ik() -> None:
        try:
            replies = list(
                session.get(keys.ik, payload=pack(POINT_A), encoding=ENCODING, timeout=5.0)
            )
        except zenoh.ZError as exc:
            emit("ik", error=str(exc))
            return
        if not replies:
            emit("ik", error="no reply")
        elif replies[0].ok is None:
            emit("ik", error=repr(unpack(replies[0].err.payload.to_bytes())))
        else:
            reply = unpack(replies[0].ok.payload.to_bytes())
            emit("ik", solutions=len(reply["solutions"]), reason=reply["reason"])

    session = zenoh.open(session_config(connect=[endpoint], mode="client"))
    try:
        emit("connected", routers=[str(z) for z in session.info.routers_zid()])
        listener = session.info.declare_transport_events_listener(on_transport)
        state_sub = session.declare_subscriber(keys.state_all, on_state)
        alive_sub = session.liveliness().declare_subscriber(keys.alive("*"), on_alive, history=True)
        stop = threading.Event()

        def watchdog() -> None:
            while not stop.wait(0.02):
                with lock:
                    last, fresh, cycle = state["last_t"], state["fresh"], state["cycle"]
                    if fresh and time.monotonic() - last > STALE_S:
                        state["fresh"] = False
                    else:
                        continue
                emit("stale", last_t=last, cycle=cycle)

        threading.Thread(target=watchdog, daemon=True).start()
        ik()
        for line in sys.stdin:
            if line.strip() == "ik":
                ik()
            elif line.strip() == "quit":
                break
        stop.set()
        for declared in (alive_sub, state_sub, listener):
            declared.undeclare()
    finally:
        session.close()
    emit("bye")
    return 0


# --- the test, in the machine's own namespace -----------------------------------------------------


class Client:
    """The client's JSON lines, awaited with timeouts."""

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc
        self.lines = Lines(proc)
        self.events: list[dict] = []

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait(self, event: str, timeout_s: float, since: float = 0.0, **match) -> dict:
        """The first `event` line printed at or after `since` (client time) whose fields equal
        `match`: one already read, or the next to come within `timeout_s`."""

        def matches(msg: dict) -> bool:
            return (
                msg["event"] == event
                and msg["t"] >= since
                and all(msg.get(k) == v for k, v in match.items())
            )

        for msg in self.events:
            if matches(msg):
                return msg
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = self.lines.q.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(
                    f"no {event} {match or ''} from the client within {timeout_s} s; "
                    f"it printed:\n{''.join(self.lines.all)}"
                ) from None
            if line is None:
                raise AssertionError(
                    f"the client exited ({self.proc.poll()}) before {event}; "
                    f"it printed:\n{''.join(self.lines.all)}"
                )
            self.lines.seen.append(line)
            if not line.startswith("{"):
                continue  # anything else it prints (warnings) goes to the failure message
            msg = json.loads(line)
            self.events.append(msg)
            if matches(msg):
                return msg


def cut_and_restore(hosts: Hosts, client: Client, how: str) -> dict:
    """Cut the link `how`, check the client notices in time, restore it, check it recovers.
    Returns the measured times (s after the cut command started)."""
    cut_t0 = time.monotonic()
    hosts.link_down(how)
    cut_t1 = time.monotonic()
    lost = client.wait("lost", LOSS_BOUND_S + 5.0, since=cut_t0)
    gone = client.wait("gone", LOSS_BOUND_S + 5.0, since=cut_t0, alive=[])  # every token's DELETE
    stale = client.wait("stale", LOSS_BOUND_S + 5.0, since=cut_t0)
    closed = [
        e
        for e in client.events
        if e["t"] >= cut_t0 and e["event"] == "transport" and e["kind"] == "closed"
    ]
    times = {
        "lost_s": lost["t"] - cut_t0,
        "via": lost["via"],
        "tokens_gone_s": gone["t"] - cut_t0,
        "last_state_s": stale["last_t"] - cut_t0,
        "cut_cmd_s": cut_t1 - cut_t0,
    }
    if closed:
        times["transport_closed_s"] = closed[0]["t"] - cut_t0
    print(
        f"\n{how} cut: the client saw the robot lost after {times['lost_s'] * 1000:.0f} ms (via "
        f"{lost['via']}; "
        f"lease {LEASE_MS} ms; the `ip` command took {times['cut_cmd_s'] * 1000:.0f} ms); "
        f"all {len(SERVICES)} tokens gone after {times['tokens_gone_s'] * 1000:.0f} ms"
        + (
            f", transport closed after {times['transport_closed_s'] * 1000:.0f} ms"
            if closed
            else ""
        )
        + f"; last joint state {times['last_state_s'] * 1000:.0f} ms after the cut began"
    )
    assert times["lost_s"] <= LOSS_BOUND_S, (
        f"{how} cut noticed after {times['lost_s']:.2f} s > {LOSS_BOUND_S} s"
    )
    assert times["tokens_gone_s"] <= LOSS_BOUND_S, times
    # The joint states stopped at the cut (allowing for those already through, still being read).
    assert stale["last_t"] <= cut_t1 + LEASE_MS / 1000, stale

    up_t = time.monotonic()
    hosts.link_up()
    client.wait("transport", RECONNECT_BOUND_S, since=up_t, kind="open", whatami="router")
    client.wait("all_alive", RECONNECT_BOUND_S, since=up_t)
    back = client.wait("joint_state", RECONNECT_BOUND_S, since=up_t)
    assert back["cycle"] > stale["cycle"], (back, stale)  # new states, not old ones replayed
    times["reconnect_s"] = back["t"] - up_t
    ask_t = time.monotonic()
    client.send("ik")
    again = client.wait("ik", STEP_TIMEOUT_S, since=ask_t)
    assert again.get("solutions", 0) > 0, again
    print(
        f"{how} link restored: the client reconnected by itself; tokens, joint states and arm/ik "
        "back after "
        f"{times['reconnect_s']:.1f} s"
    )
    return times


def test_other_host_reaches_the_stack_and_notices_a_cut_link():
    reason = netns_available()
    if reason is not None:
        pytest.skip(f"no network namespaces here: {reason}")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with two_hosts() as hosts:
        ep = f"tcp/{hosts.robot_ip}:{PORT}"
        stack = hosts.popen(
            hosts.robot,
            [sys.executable, "-m", "armctl", "up", "--sim", "--listen", ep],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        client_proc = None
        try:
            stack_lines = Lines(stack)
            try:
                stack_lines.wait_for("stack up", UP_TIMEOUT_S)
            except queue.Empty:
                raise AssertionError(
                    f"no 'stack up' within {UP_TIMEOUT_S} s:\n{''.join(stack_lines.all)}"
                ) from None

            # A second terminal on the workstation: the CLI across the network.
            cli = hosts.run(
                hosts.ws,
                [
                    sys.executable,
                    "-m",
                    "armctl",
                    "ik",
                    "300",
                    "200",
                    "400",
                    "--pitch",
                    "0",
                    "--connect",
                    ep,
                    "--json",
                ],
                timeout=60,
                env=env,
            )
            assert cli.returncode == 0, cli.stdout + cli.stderr
            cli_reply = json.loads(cli.stdout)
            assert cli_reply["solutions"] and cli_reply["reason"] == "", cli_reply

            client_proc = hosts.popen(
                hosts.ws,
                [sys.executable, "-m", "tests.test_multihost", ep],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                env=env,
            )
            client = Client(client_proc)
            connected = client.wait("connected", STEP_TIMEOUT_S)
            assert connected["routers"], connected  # it reached the robot's router, not a peer
            ik = client.wait("ik", STEP_TIMEOUT_S)
            assert ik.get("solutions") == len(cli_reply["solutions"]) and ik["reason"] == "", ik
            client.wait("all_alive", STEP_TIMEOUT_S)
            first = client.wait("joint_state", STEP_TIMEOUT_S)
            assert isinstance(first["cycle"], int) and len(first["position"]) == 6, first

            measured = [cut_and_restore(hosts, client, how) for how in (CARRIER, BLACKHOLE)]
            print(
                "loss noticed after: "
                + ", ".join(
                    f"{how} {m['lost_s'] * 1000:.0f} ms"
                    for how, m in zip((CARRIER, BLACKHOLE), measured)
                )
            )

            client.send("quit")
            client.wait("bye", STEP_TIMEOUT_S)
            assert client_proc.wait(STEP_TIMEOUT_S) == 0
            assert stack.poll() is None, "".join(
                stack_lines.all
            )  # the stack lived through both cuts
        finally:
            if client_proc is not None:
                stop_process(client_proc)
            stop_process(stack, 30.0)
    assert namespaces_left(hosts) == [], "namespaces left behind"


if __name__ == "__main__":
    sys.exit(client_main(sys.argv[1:]))
