"""armctl status against scripted publishers on the shared test router.

Each test runs under its own root.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import pty
import select
import signal
import subprocess
import threading
import time

import msgpack
import numpy as np
import pytest

from armctl.status_world import NearestClearance
from common.config import load_arm_model
from common.keys import Keys
from common.messages import (
    ENCODING,
    BaseOdom,
    Fault,
    JointState,
    ModeState,
    MotionStatus,
    ToolState,
    pack,
)
from common.world_messages import BoxObstacle, HalfspaceObstacle, WorldState
from hybrid_arm.collision.checker import ArmChecker
from hybrid_arm.kinematics.core import ArmKinematics
from tests.conftest import ARMCTL, REPO, endpoint, free_port, run_armctl, stop_process

POSITION = [0.1234, 0.5, math.radians(45), math.radians(-30), math.radians(10), math.radians(90)]
DRIVES = ["OPERATION ENABLED"] * 5 + ["FAULT"]
QUAT = [0.0, 0.0, math.sin(math.pi / 8), math.cos(math.pi / 8)]  # 45 deg about z
STATS = {
    "stamp_ns": 1,
    "rate_hz": 499.5,
    "period_p50_us": 2000.0,
    "period_p99_us": 2150.0,
    "period_max_us": 2600.0,
    "overruns": 3,
    "bus_load": 0.42,
}


def good_messages(keys: Keys) -> list[tuple[str, bytes]]:
    """One of each, event-driven keys first, so they are in once the periodic ones are."""
    now = time.time_ns()
    return [
        (
            keys.fault,
            Fault(
                stamp_ns=now,
                source="motor_bridge",
                code="following_error",
                message="joint4 [error] 12 mm",
                severity="error",
            ).to_bytes(),
        ),
        (
            keys.motion_status,
            MotionStatus(
                stamp_ns=now, goal_id="g-7", type="joint", state="active", progress=0.25, reason=""
            ).to_bytes(),
        ),
        (
            keys.mode,
            ModeState(
                stamp_ns=now, mode="MOVING", since_ns=now - 2_000_000_000, reason="goal g-7"
            ).to_bytes(),
        ),
        (
            keys.state_joints,
            JointState(
                stamp_ns=now,
                cycle=42,
                position=POSITION,
                velocity=[0.0] * 6,
                effort=[0.0] * 6,
                drive_state=DRIVES,
            ).to_bytes(),
        ),
        (
            keys.state_tool,
            ToolState(stamp_ns=now, position=[0.3, 0.2, 0.4], orientation=QUAT).to_bytes(),
        ),
        (keys.bridge_stats, pack(STATS)),
        (keys.world_state, world_state(now).to_bytes()),
    ]


MODEL = load_arm_model()
TOOL_P = ArmKinematics(MODEL).fk(np.array(POSITION))[0][0]  # P, the tool's end, in frame A
CRATE_GAP_M = 0.2  # the crate's face this far above P


def world_state(now: int, version: int = 4) -> WorldState:
    """A floor far below, and a crate whose underside is CRATE_GAP_M above the tool's end P."""
    crate = BoxObstacle(
        id="crate",
        shape="box",
        center=(TOOL_P[0], TOOL_P[1], TOOL_P[2] + CRATE_GAP_M + 0.05),
        size=(0.1, 0.1, 0.1),
    )
    floor = HalfspaceObstacle(id="floor", shape="halfspace", point=(0, 0, -2.0), normal=(0, 0, 1))
    return WorldState(stamp_ns=now, version=version, obstacles=(floor, crate))


@contextlib.contextmanager
def publishing(client, messages_of, period_s: float = 0.02):
    """Publish `messages_of()` every `period_s` from a thread until the block ends."""
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            for key, payload in messages_of():
                client.put(key, payload, encoding=ENCODING)
            stop.wait(period_s)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(5.0)


def status(router, root: str, *extra: str):
    return run_armctl("status", "--once", *extra, "-e", router, "--root", root)


def test_once_json_has_the_latest_values(router, client):
    root = "statustest/json/arm"
    with publishing(client, lambda: good_messages(Keys(root))):
        out = status(router, root, "--json")
    assert out.returncode == 0, out.stderr
    snap = json.loads(out.stdout)
    assert snap["root"] == root
    assert snap["mode"]["mode"] == "MOVING" and snap["mode"]["reason"] == "goal g-7"
    assert snap["state/joints"]["drive_state"] == DRIVES
    assert snap["state/joints"]["position"] == POSITION  # SI, as on the wire
    assert snap["state/tool"]["position"] == [0.3, 0.2, 0.4]
    assert snap["motion/status"]["goal_id"] == "g-7" and snap["motion/status"]["progress"] == 0.25
    assert snap["fault"] and snap["fault"][-1]["code"] == "following_error"
    assert len(snap["fault"]) <= 5
    assert snap["bridge/stats"]["rate_hz"] == 499.5 and snap["bridge/stats"]["overruns"] == 3
    assert all(v == 0 for v in snap["bad_payloads"].values())
    assert all(age is not None and age >= 0 for n, age in snap["age_s"].items() if n != "base/odom")
    hit = expected_nearest(world_state(0))
    assert snap["world/state"]["version"] == 4 and len(snap["world/state"]["obstacles"]) == 2
    assert snap["world"]["obstacles"] == 2 and snap["world"]["nearest"]["obstacle"] == "crate"
    assert snap["world"]["nearest"]["clearance_m"] == pytest.approx(hit.clearance_m, abs=1e-9)


def test_once_text_shows_labelled_human_units(router, client):
    root = "statustest/text/arm"
    with publishing(client, lambda: good_messages(Keys(root))):
        out = status(router, root)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    for expected in (
        "MOVING",
        "goal g-7",
        "slider1",
        "123.400 mm",
        "500.000 mm",
        "joint1",
        "45.000 deg",
        "-30.000 deg",
        "OPERATION ENABLED",
        "FAULT",
        "x 300.000 mm",
        "yaw 45.00 deg",
        "25 %",
        "following_error",
        "joint4 [error] 12 mm",
        "499.5 Hz",
        "2150 us",
        "42.0%",
        "version 4: 2 obstacles (floor, crate)",
        f"nearest: {expected_nearest(world_state(0)).body} ",
        " mm from crate",
    ):
        assert expected in text, f"{expected!r} not in\n{text}"
    assert "s ago" in text


def test_router_without_publishers_exits_2_with_a_clear_message(router):
    out = status(router, "statustest/silent/arm", "--timeout", "1")
    assert out.returncode == 2
    assert (
        "nothing arrived under statustest/silent/arm/" in out.stderr and "within 1 s" in out.stderr
    )


def test_no_router_exits_2():
    out = status(endpoint(free_port()), "statustest/norouter/arm", "--timeout", "1")
    assert out.returncode == 2 and "cannot reach a Zenoh router" in out.stderr


def test_bad_payloads_are_skipped_and_counted(router, client):
    root = "statustest/bad/arm"
    keys = Keys(root)

    def messages():
        now = time.time_ns()
        return [
            (keys.fault, b"\xc1 not msgpack"),
            (
                keys.state_tool,
                msgpack.packb({"stamp_ns": now, "position": [0.1, 0.2]}),
            ),  # wrong shape
            (keys.state_joints, msgpack.packb([1, 2, 3])),  # not a map
            (keys.bridge_stats, msgpack.packb("busy")),
            (keys.world_state, msgpack.packb({"stamp_ns": now, "version": 1, "obstacles": [{}]})),
            (keys.mode, ModeState(stamp_ns=now, mode="READY", since_ns=now).to_bytes()),
        ]

    with publishing(client, messages):
        js = status(router, root, "--json")
        text = status(router, root)
    assert js.returncode == 0, js.stderr
    snap = json.loads(js.stdout)
    assert snap["mode"]["mode"] == "READY"
    for name in ("state/tool", "state/joints", "bridge/stats", "fault", "world/state"):
        assert snap[name] is None and snap["bad_payloads"][name] >= 1, name
    assert snap["world"] is None
    assert text.returncode == 0, text.stderr
    assert (
        "READY" in text.stdout
        and "no data" in text.stdout
        and "bad payloads skipped" in text.stdout
    )


def test_live_view_renders_and_exits_0_on_ctrl_c(router, client):
    root = "statustest/live/arm"
    master, slave = pty.openpty()  # a terminal, so Live draws as it would for a person
    env = dict(os.environ, COLUMNS="120", LINES="60", TERM="xterm")
    with publishing(client, lambda: good_messages(Keys(root))):
        proc = subprocess.Popen(
            [*ARMCTL, "status", "-e", router, "--root", root],
            cwd=REPO,
            env=env,
            stdin=slave,
            stdout=slave,
            stderr=subprocess.PIPE,
        )
        os.close(slave)
        try:
            seen, deadline = b"", time.monotonic() + 60
            while b"123.400 mm" not in seen:
                assert time.monotonic() < deadline and proc.poll() is None, seen.decode(
                    errors="replace"
                )
                if select.select([master], [], [], 0.5)[0]:
                    seen += os.read(master, 65536)
            proc.send_signal(signal.SIGINT)
            assert proc.wait(15) == 0, proc.stderr.read().decode()
            assert b"Traceback" not in proc.stderr.read()
        finally:
            stop_process(proc)
            os.close(master)


def expected_nearest(state: WorldState, joints=POSITION, base_x_m: float = 0.0):
    """What the status must show: the library's nearest clearance of these joints."""
    from hybrid_arm.collision.world import World

    obstacles = World(tuple(state.obstacles), state.version).in_frame_a(base_x_m)
    return ArmChecker(MODEL).nearest(np.array(joints), obstacles)


def test_the_world_summary_is_the_nearest_clearance_of_the_newest_joints():
    now = time.time_ns()
    joints = good_messages(Keys())[3][1]
    js = JointState.from_bytes(joints)
    nearest = NearestClearance(ArmChecker(MODEL))
    assert nearest.summary(None, js) is None  # no world received
    state = world_state(now)
    summary = nearest.summary(state, js)
    hit = expected_nearest(state)
    assert (summary.nearest_body, summary.nearest_obstacle) == (hit.body, "crate")
    assert summary.clearance_m == pytest.approx(hit.clearance_m, abs=1e-12)
    assert 0 < summary.clearance_m < CRATE_GAP_M
    assert summary.to_dict()["obstacles"] == 2 and summary.to_dict()["version"] == 4
    text = summary.text()
    assert "version 4: 2 obstacles (floor, crate)" in text
    assert f"nearest: {hit.body} {hit.clearance_m * 1e3:.1f} mm from crate" in text

    empty = nearest.summary(WorldState(stamp_ns=now, version=0, obstacles=()), js)
    assert empty.clearance_m is None and "version 0: 0 obstacles\nnearest: none (no obstacles)" in (
        empty.text()
    )
    assert "none (no joint state yet)" in nearest.summary(state, None).text()
    apart = JointState.from_dict({**js.to_dict(), "position": [0.0, 2.0, 0, 0, 0, 0]})
    assert "no valid pose" in nearest.summary(state, apart).why  # the linkage cannot close


def test_world_frame_obstacles_stand_where_the_odometry_puts_the_base():
    now = time.time_ns()
    js = JointState.from_bytes(good_messages(Keys())[3][1])
    state = world_state(now)
    moved = WorldState(
        stamp_ns=now,
        version=5,
        obstacles=tuple(
            BoxObstacle.from_dict({**o.to_dict(), "frame": "world"}) if o.id == "crate" else o
            for o in state.obstacles
        ),
    )
    odom = BaseOdom(stamp_ns=now, x=0.5, vx=0.0)  # the crate 0.5 m behind
    summary = NearestClearance(ArmChecker(MODEL)).summary(moved, js, odom)
    hit = expected_nearest(moved, base_x_m=0.5)
    assert summary.clearance_m == pytest.approx(hit.clearance_m, abs=1e-12)
    assert summary.clearance_m != pytest.approx(expected_nearest(state).clearance_m, abs=1e-4)


def test_a_world_that_puts_the_arm_in_collision_is_shown_as_such():
    now = time.time_ns()
    js = JointState.from_bytes(good_messages(Keys())[3][1])
    around_p = BoxObstacle(id="bush", shape="box", center=tuple(TOOL_P), size=(0.1, 0.1, 0.1))
    state = WorldState(stamp_ns=now, version=1, obstacles=(around_p,))
    summary = NearestClearance(ArmChecker(MODEL)).summary(state, js)
    assert summary.clearance_m < 0 and summary.nearest_obstacle == "bush"
    assert "IN COLLISION: " in summary.text() and "mm into bush" in summary.text()
    # 205 mm above P, the crate is about 10 mm above link 3: clear, but inside the margin.
    close = BoxObstacle.from_dict(
        {**around_p.to_dict(), "center": [TOOL_P[0], TOOL_P[1], TOOL_P[2] + 0.205]}
    )
    near = NearestClearance(ArmChecker(MODEL)).summary(
        WorldState(stamp_ns=now, version=2, obstacles=(close,)), js
    )
    assert 0 < near.clearance_m < near.margin_m == 0.02
    assert "nearest: " in near.text() and "inside the 20 mm margin" in near.text()


def test_no_world_says_none(router, client):
    root = "statustest/noworld/arm"
    keys = Keys(root)

    def without_world():
        return [(k, p) for k, p in good_messages(keys) if k != keys.world_state]

    with publishing(client, without_world):
        js = status(router, root, "--json", "--timeout", "1")
        text = status(router, root, "--timeout", "1")
    assert js.returncode == 0 and text.returncode == 0, js.stderr + text.stderr
    assert json.loads(js.stdout)["world"] is None
    assert "none (no arm/world/state: is the world service running?)" in text.stdout
