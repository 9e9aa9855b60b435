"""The simulated drives in their own process, on a bus shared with the bridge's process through
a python-can-remote server on 127.0.0.1: any python-can interface works."""

import logging
import threading
import time

import numpy as np
import pytest

from armctl.client import query
from common.keys import Keys
from hybrid_arm.testing.can import remote_bridge_args, start_can_server, start_remote_drives
from tests.conftest import start_module, stop_process, wait_alive
from tests.test_motor_bridge import Watch, stream_move

KEYS = Keys("remote/arm")


@pytest.fixture()
def remote_stack(router, client, tmp_path):
    server, channel = start_can_server("shared", priority=True)
    procs = [server]
    try:
        procs.append(start_remote_drives(channel, tmp_path / "sim.log"))
        cfg = tmp_path / "bridge.toml"
        cfg.write_text("[cycle]\nrate_hz = 100.0\n")  # websockets between processes: a slower bus
        bridge = start_module(
            "services.motor_bridge",
            router,
            *remote_bridge_args(KEYS.root, channel, cfg),
            log_path=tmp_path / "bridge.log",
        )
        procs.append(bridge)
        wait_alive(client, KEYS.alive("motor_bridge"), proc=bridge)
        yield
    finally:
        for proc in reversed(procs):
            stop_process(proc)


def test_bridge_and_simulated_drives_in_two_processes(client, remote_stack):
    import tests.test_motor_bridge as tmb

    watch = Watch(client)
    old_keys, tmb.KEYS = tmb.KEYS, KEYS  # the helpers below publish under this root
    try:
        watch_keys(watch, client)
        watch.wait(lambda w: w.states > 5, what="joint states")
        reply = query(client, KEYS.cmd("enable"), {}, timeout_s=10)
        assert reply["drive_state"] == ["OPERATION ENABLED"] * 6
        goal = np.array(watch.state["position"]) + [0, 0, 0.2, -0.1, 0.1, 0.0]
        stream_move(client, watch, goal)
        n = watch.states
        watch.wait(lambda w: w.states > n + 60, what="settling")
        np.testing.assert_allclose(watch.state["position"][2:5], goal[2:5], atol=2e-3)
        assert not watch.faults
    finally:
        tmb.KEYS = old_keys
        watch.close()


def watch_keys(watch, client):
    """Point the watcher at this root (Watch subscribes under the default root)."""
    for s in watch.subs:
        s.undeclare()
    watch.subs = [
        client.declare_subscriber(KEYS.state_joints, watch._on_state),
        client.declare_subscriber(KEYS.fault, watch._on_fault),
    ]


# ---------------------------------------------------------------- issue 12: a killed bridge
#: The documented bound (docs/motor_bridge.md, "every kind of stop"): the carriages stop
#: within this of the master's last frame when the bridge dies.
KILL_STOP_BOUND_S = 0.100
CARRIAGE_TOLERANCE_M = 5e-5  # standing still: within this of where they end


class BusObserver:
    """Another node on the shared bus: when the master's frames were last heard, the
    carriages' TPDO1 positions, and SDO reads of the drives once the master is gone."""

    MASTER = {0x080, 0x201, 0x202, 0x77F}  # SYNC, the carriages' RPDO1s, the master's heartbeat

    def __init__(self, channel: str):
        import canopen

        self.network = canopen.Network()
        self.network.connect(interface="remote", channel=channel)
        self.last_master = 0.0
        self.positions: dict[int, list[tuple[float, int]]] = {1: [], 2: []}
        for cob in self.MASTER:
            self.network.subscribe(cob, self._master)
        self.nmt: dict[int, int] = {}  # node -> the NMT state its last heartbeat said
        self.heard = threading.Condition()
        for node in (1, 2):
            self.network.subscribe(0x180 + node, self._tpdo(node))
        for node in range(1, 7):
            self.network.subscribe(0x700 + node, self._heartbeat)
        self.nodes = {
            n: self.network.add_node(canopen.RemoteNode(n, canopen.ObjectDictionary()))
            for n in (1, 2)
        }

    def _heartbeat(self, can_id, data, stamp):
        with self.heard:
            self.nmt[can_id - 0x700] = data[0]
            self.heard.notify_all()

    def wait_nmt(self, state: int, nodes, timeout_s: float) -> bool:
        """Until every node's heartbeat says `state` (the next heartbeat after an NMT command)."""
        with self.heard:
            return self.heard.wait_for(
                lambda: all(self.nmt.get(n) == state for n in nodes), timeout_s
            )

    def _master(self, can_id, data, stamp):
        self.last_master = time.monotonic()

    def _tpdo(self, node):
        def on_frame(can_id, data, stamp):
            if len(data) >= 6:
                self.positions[node].append(
                    (time.monotonic(), int.from_bytes(bytes(data[2:6]), "little", signed=True))
                )

        return on_frame

    def read(self, node: int, index: int, fmt: str) -> int:
        import struct

        return struct.unpack(fmt, self.node_sdo(node).upload(index, 0))[0]

    def node_sdo(self, node):
        return self.nodes[node].sdo

    def close(self):
        self.network.disconnect()


@pytest.fixture()
def remote_bus(tmp_path):
    """A python-can-remote server and the simulated drives in their own process (no SYNC
    watchdog of the simulator's: the drives stop only as the bridge configured them)."""
    server, channel = start_can_server("shared", priority=True)
    procs = [server]
    cfg = tmp_path / "bridge.toml"
    cfg.write_text("[cycle]\nrate_hz = 100.0\n")
    try:
        procs.append(
            start_remote_drives(channel, tmp_path / "sim.log", "--bridge-config", str(cfg))
        )
        yield channel, cfg, procs
    finally:
        for proc in reversed(procs):
            stop_process(proc)


def stream_carriages(client, start, distance_m, duration_s, stop_event):
    """A minimum-jerk carriage move streamed at 100 Hz, until done or `stop_event`."""
    from common.messages import ENCODING, JointCommand
    from hybrid_arm.testing import minimum_jerk

    pub = client.declare_publisher(KEYS.cmd_joints, encoding=ENCODING)
    goal = np.asarray(start) + [distance_m, distance_m, 0, 0, 0, 0]
    t0, seq, next_send = time.time(), 0, time.monotonic()
    try:
        while not stop_event.is_set():
            t = time.time() - t0 + 0.04
            p, v = minimum_jerk(np.asarray(start), goal, duration_s, t)
            seq += 1
            pub.put(
                JointCommand(
                    stamp_ns=int((t0 + t) * 1e9), seq=seq, position=p.tolist(), velocity=v.tolist()
                ).to_bytes(),
                encoding=ENCODING,
            )
            if t >= duration_s:
                return
            next_send += 0.01
            stop_event.wait(max(0.0, next_send - time.monotonic()))  # the stream's own clock
    finally:
        pub.undeclare()


def start_moving(client, remote_bus, router, tmp_path, stop):
    """The bridge on the shared bus, enabled, the carriages moving: (bridge, watch, observer,
    mover)."""
    import threading

    channel, cfg, procs = remote_bus
    bridge = start_module(
        "services.motor_bridge",
        router,
        *remote_bridge_args(KEYS.root, channel, cfg),
        log_path=tmp_path / "bridge.log",
    )
    procs.append(bridge)
    watch = Watch(client)
    observer = BusObserver(channel)
    try:
        watch_keys(watch, client)
        wait_alive(client, KEYS.alive("motor_bridge"), proc=bridge)
        watch.wait(lambda w: w.states > 5, what="joint states")
        assert (
            query(client, KEYS.cmd("enable"), {}, timeout_s=10)["drive_state"]
            == ["OPERATION ENABLED"] * 6
        )
        mover = threading.Thread(
            target=stream_carriages, args=(client, watch.state["position"], 0.12, 2.0, stop)
        )
        mover.start()
        watch.wait(
            lambda w: w.state["velocity"][0] > 0.05 and w.state["velocity"][1] > 0.05,
            what="carriages moving",
        )
    except BaseException:
        stop.set()
        observer.close()
        watch.close()
        raise
    return bridge, watch, observer, mover


def test_sigterm_mid_move_stops_disables_and_leaves_the_drives_pre_operational(
    router, client, remote_bus, tmp_path
):
    import threading

    from services.motor_bridge.protocol import cia402

    stop = threading.Event()
    bridge, watch, observer, mover = start_moving(client, remote_bus, router, tmp_path, stop)
    try:
        bridge.terminate()
        assert bridge.wait(15) == 0, (tmp_path / "bridge.log").read_text()[-2000:]
        stop.set()
        mover.join(5)
        states = [cia402.state_from_statusword(observer.read(n, 0x6041, "<H")) for n in (1, 2)]
        assert states == [cia402.SWITCH_ON_DISABLED] * 2
        standing = 0.001 * 16384 / (0.003 * 20)  # 1 mm/s in counts/s
        assert all(
            abs(observer.read(n, 0x606C, "<i")) < standing for n in (1, 2)
        )  # velocity actual
        assert observer.wait_nmt(0x7F, range(1, 7), 1.0), (
            observer.nmt
        )  # PRE-OPERATIONAL, by the next heartbeat
    finally:
        stop.set()
        observer.close()
        watch.close()


def test_a_killed_bridge_leaves_no_carriage_moving(router, client, remote_bus, tmp_path):
    """SIGKILL mid-move, the drives in another process: no close runs, so only the drives'
    own watch of the master's heartbeat (0x1016, 0x6007) can stop the carriages."""
    import threading

    stop = threading.Event()
    bridge, watch, observer, mover = start_moving(client, remote_bus, router, tmp_path, stop)
    try:
        bridge.kill()
        bridge.wait(5)
        stop.set()
        mover.join(5)
        samples = []
        deadline = time.monotonic() + 0.6
        while time.monotonic() < deadline:  # as fast as SDO answers: each read is a round trip
            samples.append(
                (time.monotonic(), observer.read(1, 0x6064, "<i"), observer.read(2, 0x6064, "<i"))
            )
        states = [observer.read(n, 0x6041, "<H") for n in (1, 2)]
    finally:
        stop.set()
        observer.close()
        watch.close()
    counts_per_m = 16384 / (0.003 * 20)
    tol = CARRIAGE_TOLERANCE_M * counts_per_m
    end = samples[-1]
    moving = [t for t, p1, p2 in samples if abs(p1 - end[1]) > tol or abs(p2 - end[2]) > tol]
    # Moving at the kill, per the drives' own TPDOs in the master's last 50 ms.
    recent = [p for t, p in observer.positions[1] if t > observer.last_master - 0.05]
    assert len(recent) >= 2 and recent[-1] - recent[0] > tol, (
        "slider1 was not moving when the bridge died"
    )
    stopped_after_s = (max(moving) if moving else samples[0][0]) - observer.last_master
    logging.getLogger(__name__).info(
        "carriages stopped %.0f ms after the master's last frame (%d SDO samples)",
        stopped_after_s * 1000,
        len(samples),
    )
    assert stopped_after_s < KILL_STOP_BOUND_S, (
        f"carriages still moving {stopped_after_s * 1000:.0f} ms after the master's last frame "
        f"(bound {KILL_STOP_BOUND_S * 1000:.0f} ms); sim log: "
        f"{(tmp_path / 'sim.log').read_text()[-1500:]}"
    )
    for sw in states:
        from services.motor_bridge.protocol import cia402

        assert cia402.state_from_statusword(sw) != cia402.OPERATION_ENABLED, (
            f"statusword 0x{sw:04X}"
        )
