"""Hostile input on the motor bridge (issue 19): its own process with simulated drives, a real
Zenoh router on loopback. Drive commands on garbage, setpoints from the future, floods and
oversized payloads, setpoints past a limit, and the latch of the bridge's own stop."""

from __future__ import annotations

import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh

from armctl.client import query
from common.errors import RemoteError
from common.keys import Keys
from common.messages import ENCODING, JointCommand
from tests.conftest import realtime
from tests.test_motor_bridge import OE, sim_bridge

KEYS = Keys()
OFF = "SWITCH ON DISABLED"
GARBAGE = {
    "random bytes": bytes.fromhex("c1f3a0ffd9e87b02"),  # 0xc1 is never used in msgpack
    "truncated msgpack": msgpack.packb({"axes": ["slider1", "slider2"]})[:-3],
    "an int": msgpack.packb(5),
    "a 1000-deep list": b"\x91" * 1000 + b"\x90",
    "JSON text": b'{"axes": []}',
    "a list": msgpack.packb([1, 2, 3]),
}


@pytest.fixture(scope="module")
def bridge(router, client, tmp_path_factory):
    """test_motor_bridge's simulated bridge, at a rate it keeps here: its Watch; its log shows
    no traceback at the end."""
    with realtime(lambda: sim_bridge(router, client, tmp_path_factory), KEYS) as (_, watch):
        yield watch
    assert "Traceback" not in watch.log.read_text()


def raw_query(client, key: str, payload: bytes, timeout_s: float = 10.0) -> tuple[bool, dict]:
    """(ok, decoded reply) for a raw payload."""
    for reply in client.get(key, payload=payload, encoding=ENCODING, timeout=timeout_s):
        if reply.ok is not None:
            return True, msgpack.unpackb(reply.ok.payload.to_bytes())
        return False, msgpack.unpackb(reply.err.payload.to_bytes())
    raise AssertionError(f"no reply on {key}")


def command(client, what):
    return query(client, KEYS.cmd(what), {}, timeout_s=10.0)


def settle(watch, cycles=25):
    n = watch.states
    watch.wait(lambda w: w.states > n + cycles, what=f"{cycles} cycles")


def ensure_enabled(client, watch, attempts=3):
    """fault_reset (when needed) and enable, as an operator would: on a loaded machine the
    simulated drives can report a passing fault (e.g. a late heartbeat) while they start."""
    for attempt in range(attempts):
        if watch.state["drive_state"] == [OE] * 6 and "fault" not in watch.state:
            return
        try:
            if "fault" in watch.state or any(s != OE for s in watch.state["drive_state"]):
                command(client, "fault_reset")
            assert command(client, "enable")["drive_state"] == [OE] * 6
            return
        except RemoteError:
            if attempt == attempts - 1:
                raise
            settle(watch)


class Stream:
    """Setpoints published as the trajectory would, with a seq of their own."""

    def __init__(self, client):
        self.pub = client.declare_publisher(KEYS.cmd_joints, encoding=ENCODING)
        self.seq = 1000

    def put(self, stamp_ns: int, position, velocity=(0.0,) * 6, seq: int | None = None):
        self.seq = self.seq + 1 if seq is None else seq
        self.pub.put(
            JointCommand(
                stamp_ns=stamp_ns, seq=self.seq, position=list(position), velocity=list(velocity)
            ).to_bytes(),
            encoding=ENCODING,
        )

    def ramp(self, start, goal, duration_s=0.4, lead_s=0.1, rate_hz=100.0):
        """A smooth move (1 - cos), every setpoint published at once, stamped from `lead_s`
        ahead (inside the bridge's 1 s window): a loaded machine cannot make the stream late."""
        start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
        t0, n = time.time_ns() + int(lead_s * 1e9), int(duration_s * rate_hz) + 1
        for k in range(n + 10):
            s = min(k / (n - 1), 1.0)
            p = start + (goal - start) * (1 - np.cos(np.pi * s)) / 2
            v = (goal - start) * np.pi / 2 * np.sin(np.pi * s) / duration_s
            self.put(t0 + int(k / rate_hz * 1e9), p, v)

    def close(self):
        self.pub.undeclare()


class Stats:
    """The newest arm/bridge/stats."""

    def __init__(self, client):
        self.last: dict | None = None
        self.got = threading.Condition()
        self.sub = client.declare_subscriber(KEYS.bridge_stats, self._on)

    def _on(self, sample):
        with self.got:
            self.last = msgpack.unpackb(sample.payload.to_bytes())
            self.got.notify_all()

    def wait(self, predicate, timeout_s=5.0):
        deadline = time.monotonic() + timeout_s
        with self.got:
            while self.last is None or not predicate(self.last):
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"stats never matched; last {self.last}")
                self.got.wait(left)
        return self.last

    def close(self):
        self.sub.undeclare()


@pytest.mark.parametrize("what", ["enable", "disable", "quick_stop", "fault_reset"])
def test_drive_commands_on_garbage_are_refused_and_change_nothing(client, bridge, what):
    """Item 5: every payload that is not a map is a bad_request naming the payload; in OFF,
    enable on garbage does not enable the drives behind the supervisor."""
    if bridge.state["drive_state"] != [OFF] * 6:
        command(client, "disable")
    for name, payload in GARBAGE.items():
        ok, reply = raw_query(client, KEYS.cmd(what), payload)
        assert not ok, f"{what} carried out on {name}: {reply}"
        assert reply["error"] == "bad_request" and "payload" in reply["message"], (name, reply)
    settle(bridge)
    assert bridge.state["drive_state"] == [OFF] * 6
    if what == "enable":  # an empty map still works
        ensure_enabled(client, bridge)
    else:
        assert command(client, what)["drive_state"]


def test_home_on_a_non_map_is_refused_and_nothing_moves(client, bridge):
    """Item 5: a list on arm/cmd/home used to home every axis (357 mm of travel)."""
    ensure_enabled(client, bridge)
    before = np.array(bridge.state["position"])
    for name, payload in GARBAGE.items():
        ok, reply = raw_query(client, KEYS.cmd("home"), payload, timeout_s=60.0)
        assert not ok, f"homing ran on {name}: {reply}"
        assert reply["error"] == "bad_request", (name, reply)
    ok, reply = raw_query(client, KEYS.cmd("home"), msgpack.packb({"axes": "slider1"}))
    assert not ok and "axes" in reply["message"]
    settle(bridge)
    np.testing.assert_allclose(bridge.state["position"], before, atol=2e-4)
    assert bridge.state["drive_state"] == [OE] * 6


def test_a_setpoint_from_the_future_does_not_block_the_stream(client, bridge):
    """Item 7: one setpoint stamped an hour ahead (or 2^64 - 1) is dropped and counted; the
    stream after it is followed."""
    ensure_enabled(client, bridge)
    stats, stream = Stats(client), Stream(client)
    try:
        here = np.array(bridge.state["position"])
        stream.put(time.time_ns() + 3600 * 10**9, here)
        stream.pub.put(
            msgpack.packb(
                {
                    "stamp_ns": 2**64 - 1,
                    "seq": stream.seq + 1,
                    "position": here.tolist(),
                    "velocity": [0.0] * 6,
                }
            ),
            encoding=ENCODING,
        )
        goal = here + [0, 0, 0, 0, 0, 0.1]
        stream.ramp(here, goal)
        bridge.wait(
            lambda w: abs(w.state["position"][5] - goal[5]) < 3e-3, 5.0, what="joint4 at the goal"
        )
        last = stats.wait(lambda s: s.get("dropped_setpoints_by_reason", {}).get("stamp", 0) >= 1)
        assert last["dropped_setpoints_by_reason"]["malformed"] >= 1  # 2^64 - 1 is not an int64
        bridge.wait(
            lambda w: any(
                f["code"] == "dropped_inputs" and KEYS.cmd_joints in f["message"] for f in w.faults
            ),
            what="a dropped_inputs warning",
        )
        assert "fault" not in bridge.state
    finally:
        stream.close()
        stats.close()


def test_a_setpoint_past_a_limit_is_dropped_on_arrival_and_nothing_moves(client, bridge):
    """Item 19: joint1 moved 4 mrad towards an out-of-limit setpoint before the guard tripped."""
    command(client, "disable")  # a disable voids whatever an earlier test left buffered
    ensure_enabled(client, bridge)
    stats, stream = Stats(client), Stream(client)
    try:
        bridge.faults.clear()
        here = np.array(bridge.state["position"])
        t0 = time.time_ns() + 60_000_000
        beyond, squeezed = here.copy(), here.copy()
        beyond[2] = 3.1  # joint1's limit is 2.967 rad
        squeezed[1] = squeezed[0] + 0.05  # carriages 50 mm apart (minimum 100 mm)
        positions = []
        stream.put(t0, here)
        # Within one stream (< 0.2 s apart): the interpolation starts slowly towards each.
        for k, bad in enumerate((beyond, squeezed)):
            stream.put(t0 + (k + 1) * 150_000_000, bad)
        for _ in range(150):  # then watch joint1 and the carriages for 0.3 s
            bridge.wait(lambda w, n=bridge.states: w.states > n, what="a cycle")
            positions.append(bridge.state["position"])
        moved = np.abs(np.array(positions) - here).max(axis=0)
        assert moved[2] < 5e-4 and moved[:2].max() < 5e-4, moved
        assert bridge.state["drive_state"] == [OE] * 6
        assert not [f for f in bridge.faults if f["severity"] == "error"], bridge.faults
        last = stats.wait(lambda s: s.get("dropped_setpoints_by_reason", {}).get("limits", 0) >= 2)
        assert last["dropped_setpoints"] >= 2
    finally:
        stream.close()
        stats.close()


def test_a_flood_of_bad_setpoints_does_not_stall_the_cycle(client, bridge):
    """Item 10: one 10 MB list, then 5,000 malformed setpoints as fast as they go: each cycle
    takes at most 32 of them within its budget (the bridge's own measure in arm/bridge/stats),
    one warning a second, not a line each. bench/bridge_flood.py measures the periods."""
    ensure_enabled(client, bridge)
    stats = Stats(client)
    # BLOCK: every payload reaches the bridge's session (by default a full queue drops them here).
    pub = client.declare_publisher(
        KEYS.cmd_joints, encoding=ENCODING, congestion_control=zenoh.CongestionControl.BLOCK
    )
    try:
        before = bridge.log.read_text().count("\n")
        by_reason = stats.wait(lambda s: "dropped_setpoints_by_reason" in s)[
            "dropped_setpoints_by_reason"
        ]
        big = msgpack.packb([0.0] * (10 * 2**20 // 9))  # ~10 MB
        for attempt in range(5):  # a loaded router may still drop one that large on its way
            pub.put(big, encoding=ENCODING)
            try:
                stats.wait(
                    lambda s: (
                        s["dropped_setpoints_by_reason"]["too_large"] > by_reason["too_large"]
                    ),
                    3.0,
                )
                break
            except AssertionError:
                if attempt == 4:
                    raise
        bad = msgpack.packb(
            {"stamp_ns": time.time_ns(), "seq": "x", "position": [0] * 6, "velocity": [0] * 6}
        )
        for k in range(5000):
            pub.put(bad if k % 2 else b"\xc1" * 40, encoding=ENCODING)
        last = stats.wait(
            lambda s: s["dropped_setpoints_by_reason"]["malformed"] >= by_reason["malformed"] + 500,
            10.0,
        )
        # What the flood costs a cycle, as the bridge measures it: at most 32 setpoints and
        # about the 0.3 ms budget (it had decoded the whole inbox: 94 ms). The periods are not
        # asserted here: on a loaded 2-core machine quiet seconds stall as long.
        after = stats.wait(lambda s: s["stamp_ns"] > last["stamp_ns"])
        assert max(last["setpoints_per_cycle_max"], after["setpoints_per_cycle_max"]) <= 32, (
            last,
            after,
        )
        assert (
            max(last["setpoint_intake_cpu_max_us"], after["setpoint_intake_cpu_max_us"]) < 2000
        ), (last, after)
        new_lines = bridge.log.read_text().splitlines()[before:]
        assert (
            len([line for line in new_lines if "dropped" in line or "bad setpoint" in line]) <= 5
        ), new_lines[-5:]
        assert bridge.state["drive_state"] == [OE] * 6
    finally:
        pub.undeclare()
        stats.close()


def test_the_bridges_own_stop_is_latched_and_published(client, bridge):
    """Item 11: the supervisor_lost quick stop is latched until a fault_reset, and the latched
    code goes out in every arm/state/joints (`fault`, omitted when none)."""
    ensure_enabled(client, bridge)
    assert "fault" not in bridge.state
    token = client.liveliness().declare_token(KEYS.alive("supervisor"))
    settle(bridge)
    token.undeclare()
    bridge.wait(lambda w: "supervisor_lost" in w.fault_codes(), what="supervisor_lost")
    bridge.wait(lambda w: OE not in w.state["drive_state"], what="the quick stop")
    bridge.wait(
        lambda w: w.state.get("fault") == "supervisor_lost", what="the latched code in the state"
    )
    with pytest.raises(RemoteError, match="fault_reset"):
        command(client, "enable")
    settle(bridge)
    assert bridge.state.get("fault") == "supervisor_lost" and OE not in bridge.state["drive_state"]
    command(client, "fault_reset")
    settle(bridge, 5)
    assert "fault" not in bridge.state
    assert command(client, "enable")["drive_state"] == [OE] * 6


# A stand-in for the trajectory service, in its own process so that it can be killed: its
# liveliness token, and a slow joint1 move streamed at 100 Hz with setpoints LEAD_S ahead.
STREAMER = """
import json, sys, time
from common.keys import Keys
from common.messages import ENCODING, JointCommand
from hybrid_arm.testing.stack import client_session
endpoint, start, lead_s = sys.argv[1], json.loads(sys.argv[2]), float(sys.argv[3])
keys = Keys()
session = client_session(endpoint)
token = session.liveliness().declare_token(keys.alive("trajectory"))
pub = session.declare_publisher(keys.cmd_joints, encoding=ENCODING)
seq, first = 0, None
next_send = time.monotonic()
while True:
    stamp_s = time.time() + lead_s
    first = stamp_s if first is None else first
    position = list(start)
    position[2] += 0.1 * (stamp_s - first)              # joint1 at 0.1 rad/s
    seq += 1
    velocity = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0]
    command = JointCommand(stamp_ns=int(stamp_s * 1e9), seq=seq, position=position,
                           velocity=velocity)
    pub.put(command.to_bytes(), encoding=ENCODING)
    if seq % 10 == 0:
        print(int(stamp_s * 1e9), flush=True)          # a recent stamp sent (the pipe never fills)
    next_send += 0.01
    time.sleep(max(0.0, next_send - time.monotonic()))
"""
LEAD_S = 0.8  # within the bridge's SETPOINT_MAX_LEAD_S: the buffer runs this far ahead


def test_the_trajectory_lost_mid_stream_quick_stops_the_bridge_itself_at_once(
    router, client, bridge
):
    """Issue 18 item 2: the trajectory service's token going away while its goal streams
    quick-stops the drives from the bridge's next cycle, latched with a reason naming the lost
    service; no supervisor runs here, and the plan the bridge holds still runs LEAD_S ahead, so
    neither the supervisor's hop nor the stream running out can be what stopped the arm."""
    import json
    import os
    import signal
    import subprocess
    import sys

    from tests.conftest import REPO

    ensure_enabled(client, bridge)
    start = bridge.state["position"]
    proc = subprocess.Popen(
        [sys.executable, "-c", STREAMER, router, json.dumps(start), str(LEAD_S)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        bridge.wait(
            lambda w: abs(w.state["velocity"][2] - 0.1) < 0.03,
            20,
            what="joint1 following the stream",
        )
        with bridge.cond:
            bridge.recorded = []
        os.kill(proc.pid, signal.SIGKILL)
        bridge.wait(
            lambda w: "trajectory_lost" in w.fault_codes(), what="the bridge's own trajectory_lost"
        )
        stopped = bridge.wait(
            lambda w: next((s for s in w.recorded if OE not in s["drive_state"]), None),
            what="a state with the drives quick-stopped",
        )
    finally:
        proc.kill()
        sent = proc.stdout.read().split()  # up to its end: the last stamp it printed
        proc.wait()
        with bridge.cond:
            bridge.recorded = None
    newest_ns = int(sent[-1])
    assert "QUICK STOP ACTIVE" in stopped["drive_state"], stopped
    assert stopped["fault"] == "trajectory_lost", stopped
    assert stopped["stamp_ns"] < newest_ns, "stopped only once the buffered plan ran out"
    fault = next(f for f in bridge.faults if f["code"] == "trajectory_lost")
    assert "trajectory" in fault["message"] and fault["source"] == "motor_bridge", fault
    assert not any(f["code"] == "stale_setpoints" for f in bridge.faults)
    with pytest.raises(RemoteError, match="fault_reset"):
        command(client, "enable")  # latched like the bridge's other stops
    command(client, "fault_reset")
    assert command(client, "enable")["drive_state"] == [OE] * 6
