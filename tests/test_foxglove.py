"""Foxglove: the scene's frame tree against the kinematics, the MCAP export read back with the
`mcap` reader, and `armctl foxglove` as a real process behind a real WebSocket client."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import struct
import subprocess
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from common.config import load_arm_model
from common.mcaplog import LogWriter
from common.messages import BaseOdom, Fault, JointCommand, JointState, ModeState, ToolState
from common.schemas import message_type, schema_for
from common.world_messages import BoxObstacle, CylinderObstacle, HalfspaceObstacle, WorldState
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.tools import foxglove_scene as scene
from hybrid_arm.tools import foxglove_world as fw
from hybrid_arm.tools.foxglove_export import TOPICS, ExportError, export_log
from tests.conftest import ARMCTL, REPO, Lines, free_port, stop_process

KIN = ArmKinematics(load_arm_model())
MODEL = KIN.model
SDK_SUBPROTOCOL = "foxglove.sdk.v1"  # foxglove-sdk 0.30 refuses foxglove.websocket.v1 (HTTP 400)
EXPECTED_SCHEMAS = {
    "/tf": "foxglove.FrameTransforms",
    "/scene": "foxglove.SceneUpdate",
    "/tf_cmd": "foxglove.FrameTransforms",
    "/scene_cmd": "foxglove.SceneUpdate",
    "/joint_states": "foxglove.JointStates",
    "/joints": "arm.JointState",
    "/tool_pose": "foxglove.PoseInFrame",
    "/mode": "foxglove.Log",
    "/faults": "foxglove.Log",
    "/world": "foxglove.SceneUpdate",
}
ALL_FRAMES = {scene.FRAME_A, *scene.CARRIAGES, *scene.LINKAGES, scene.PLATFORM, *scene.SERIAL}


# ---------------------------------------------------------------------------- joints within limits
@st.composite
def joints_within_limits(draw):
    lo, hi = KIN.lower, KIN.upper
    s1 = draw(st.floats(lo[0], hi[0]))
    spacing = draw(st.floats(MODEL.min_carriage_spacing_m, MODEL.max_carriage_spacing_m))
    s2 = min(s1 + spacing, hi[1])
    s1 = s2 - spacing  # keep the spacing; both carriages on the rail
    revolute = [draw(st.floats(lo[i], hi[i])) for i in range(2, 6)]
    return np.array([s1, s2, *revolute])


def world_point(world: dict, frame: str, p) -> np.ndarray:
    return (world[frame] @ np.append(np.asarray(p, dtype=float), 1.0))[:3]


# ---------------------------------------------------------------------------- pure scene
@settings(max_examples=100)
@given(joints_within_limits())
def test_composed_link_transforms_are_the_kinematics_fk(q):
    links = scene.link_transforms(KIN, q)
    world = scene.compose(links)
    assert set(world) == ALL_FRAMES
    position, rotation = KIN.fk(q)
    np.testing.assert_allclose(world[scene.TOOL][:3, 3], position[0], atol=1e-9)
    np.testing.assert_allclose(world[scene.TOOL][:3, :3], rotation[0], atol=1e-9)
    # DH frames {0}..{4}
    for frame, expected in zip((scene.PLATFORM, *scene.SERIAL), KIN.frames(q)):
        np.testing.assert_allclose(world[frame], expected[0], atol=1e-9)
    for link in links:
        assert abs(np.linalg.norm(link.rotation) - 1.0) < 1e-12


@settings(max_examples=50)
@given(joints_within_limits())
def test_bodies_sit_where_the_mechanism_is(q):
    world = scene.compose(scene.link_transforms(KIN, q))
    bodies = {b.id: b for b in scene.arm_bodies(MODEL)}
    for name, slider in zip(scene.CARRIAGES, q[:2]):
        box = bodies[name].shapes[0]
        centre = world_point(world, bodies[name].frame, box.position)
        # at slider1/2 along x
        np.testing.assert_allclose(centre, [slider, 0.0, MODEL.h_m / 2], atol=1e-12)
    # Each linkage bar runs from its carriage's pivot to its upper gear axis (e2 apart, e1 below C).
    c = world[scene.PLATFORM][:3, 3]
    for name, slider, side in zip(scene.LINKAGES, q[:2], (-1, 1)):
        bottom, top = (
            world_point(world, name, p) for p in scene.cylinder_ends(bodies[name].shapes[0])
        )
        np.testing.assert_allclose(bottom, [slider, 0.0, MODEL.h_m], atol=1e-9)
        gear = [c[0] - MODEL.e3_m + side * MODEL.e2_m / 2, 0.0, c[2] - MODEL.e1_m]
        np.testing.assert_allclose(top, gear, atol=1e-9)
    # The serial links join consecutive frame origins; the wrist ends at the end point P.
    for body, nxt in ((scene.SERIAL[0], scene.SERIAL[1]), (scene.SERIAL[1], scene.SERIAL[2])):
        ends = [world_point(world, body, p) for p in scene.cylinder_ends(bodies[body].shapes[1])]
        np.testing.assert_allclose(ends[0], world[body][:3, 3], atol=1e-9)
        np.testing.assert_allclose(ends[1], world[nxt][:3, 3], atol=1e-9)
    wrist_top = world_point(world, scene.TOOL, scene.cylinder_ends(bodies[scene.TOOL].shapes[0])[1])
    np.testing.assert_allclose(wrist_top, KIN.fk(q)[0][0], atol=1e-9)


def test_ghost_is_a_prefixed_copy_under_frame_a():
    q = np.array([0.3, 0.6, 0.1, -0.2, 1.2, 0.3])
    ghost = scene.link_transforms(KIN, q, scene.GHOST_PREFIX)
    assert {t.parent for t in ghost} - {t.child for t in ghost} == {scene.FRAME_A}
    assert all(t.child.startswith(scene.GHOST_PREFIX) for t in ghost)
    bodies = scene.arm_bodies(MODEL, scene.GHOST_PREFIX, ghost=True)
    assert {b.frame for b in bodies} <= {t.child for t in ghost}
    assert all(s.color == scene.COLORS["ghost"] for b in bodies for s in b.shapes)


def test_an_open_linkage_has_nothing_to_draw():
    with pytest.raises(ValueError, match="linkage cannot close"):
        scene.link_transforms(KIN, [0.1, 0.1 + 2 * MODEL.d1_m + MODEL.e2_m + 0.01, 0, 0, 0, 0])


# ---------------------------------------------------------------------------- protobuf, by hand
def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def _fields(buf: bytes) -> dict[int, list]:
    """Protobuf wire format -> {field number: [values]} (enough for FrameTransforms)."""
    out: dict[int, list] = {}
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = struct.unpack_from("<d", buf, i)[0], i + 8
        elif wire == 2:
            n, i = _varint(buf, i)
            value, i = buf[i : i + n], i + n
        elif wire == 5:
            value, i = struct.unpack_from("<f", buf, i)[0], i + 4
        else:
            raise AssertionError(f"wire type {wire}")
        out.setdefault(number, []).append(value)
    return out


def decode_frame_transforms(data: bytes) -> dict[str, tuple[str, list[float]]]:
    """child frame -> (parent, translation) of a foxglove.FrameTransforms."""
    out = {}
    for raw in _fields(data).get(1, []):
        f = _fields(raw)
        vec = _fields(f.get(4, [b""])[0])
        out[f[3][0].decode()] = (f[2][0].decode(), [vec.get(k, [0.0])[0] for k in (1, 2, 3)])
    return out


# ---------------------------------------------------------------------------- the export
T0 = 1_800_000_000_000_000_000
CYCLE_NS = 2_000_000  # 500 Hz
STATES = 500  # 1 s of joint states


def joints_at(k: int) -> tuple:
    return (0.30 + 0.0001 * k, 0.65 + 0.0001 * k, 0.2, -0.4, 1.1, 0.3)


def _write(writer: LogWriter, key: str, message, t_ns: int) -> None:
    name = message_type(key, "arm")
    writer.write(key, name, schema_for(name), message.to_bytes(), t_ns, message.stamp_ns)


def write_log(path, with_joints: bool = True, close: bool = True) -> LogWriter:
    """The recorder's layout: a channel per key, msgpack payloads, log time = arrival."""
    w = LogWriter(path, metadata={"arm": {"root": "arm"}})
    for k in range(STATES):
        t = T0 + k * CYCLE_NS
        if with_joints:
            _write(
                w,
                "arm/state/joints",
                JointState(
                    stamp_ns=t,
                    cycle=k,
                    position=joints_at(k),
                    velocity=(0.0,) * 6,
                    effort=(0.1,) * 6,
                    drive_state=("OPERATION ENABLED",) * 6,
                ),
                t + 1000,
            )
        if k < 100:  # setpoints for the first 0.2 s only: the ghost comes and goes
            _write(
                w,
                "arm/cmd/joints",
                JointCommand(
                    stamp_ns=t + 3 * CYCLE_NS, seq=k, position=joints_at(k + 3), velocity=(0.0,) * 6
                ),
                t + 2000,
            )
        if k % 250 == 0:  # the supervisor's 1 Hz repeat and one change
            mode = "OFF" if k == 0 else "READY"
            _write(w, "arm/mode", ModeState(stamp_ns=t, mode=mode, since_ns=t), t + 3000)
        if k == 100:
            # a repeat: no new line
            _write(w, "arm/mode", ModeState(stamp_ns=t, mode="OFF", since_ns=T0), t + 3000)
        if k in (200, 400):
            _write(
                w,
                "arm/fault",
                Fault(
                    stamp_ns=t,
                    source="motor_bridge",
                    code="following_error",
                    message="joint2 behind by 0.2 rad",
                    severity="error",
                ),
                t + 4000,
            )
    _write(
        w,
        "arm/state/tool",
        ToolState(stamp_ns=T0, position=(0.3, 0.2, 0.4), orientation=(0, 0, 0, 1)),
        T0 + 5000,
    )
    if close:
        w.close()
    else:
        w.flush()  # as if killed now: complete chunks, no summary
    return w


def read_back(path) -> tuple[dict, dict, dict]:
    """(topic -> (schema name, schema encoding, message encoding), topic -> count,
    topic -> messages in log-time order) of a Foxglove MCAP."""
    schemas, counts, messages = {}, {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            schemas[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            messages.setdefault(channel.topic, []).append(message)
    return schemas, counts, messages


def test_export_writes_foxglove_schemas(tmp_path):
    src, dst = tmp_path / "run.mcap", tmp_path / "run.foxglove.mcap"
    write_log(src)
    summary = export_log(str(src), str(dst))
    schemas, counts, messages = read_back(dst)
    tf = messages["/tf"]
    no_world = {t: s for t, s in EXPECTED_SCHEMAS.items() if t != "/world"}  # none in this log
    assert {t: s[0] for t, s in schemas.items()} == no_world
    assert schemas["/tf"][1:] == ("protobuf", "protobuf")
    assert schemas["/joints"][1:] == ("jsonschema", "json")
    assert counts["/joints"] == STATES  # every joint state kept for plots
    assert counts["/tf"] == counts["/joint_states"] == STATES * CYCLE_NS // 20_000_000  # 50 Hz
    assert counts["/tf_cmd"] == 100 * CYCLE_NS // 20_000_000
    assert counts["/mode"] == 2  # OFF, READY: repeats are not new lines
    assert counts["/faults"] == 2
    assert counts["/tool_pose"] == 1
    assert counts["/scene"] >= 1
    # The ghost: entities (SceneUpdate field 2) while setpoints flow, then one deletion (field 1).
    ghost = [_fields(m.data) for m in messages["/scene_cmd"]]
    assert 2 in ghost[0] and 1 not in ghost[0]
    assert 1 in ghost[-1] and 2 not in ghost[-1] and len(ghost) >= 2
    # SceneEntity.id
    entities = {_fields(e)[3][0].decode() for e in _fields(messages["/scene"][0].data)[2]}
    assert entities >= {"rail", *scene.CARRIAGES, *scene.LINKAGES, scene.PLATFORM, *scene.SERIAL}
    assert summary["messages"] == counts and summary["root"] == "arm" and summary["source_complete"]
    # The first transforms are those of the first joint state, stamped with the log's times.
    frames = decode_frame_transforms(tf[0].data)
    assert set(frames) == ALL_FRAMES - {scene.FRAME_A}
    assert frames["carriage1"] == ("A", [pytest.approx(joints_at(0)[0]), 0.0, 0.0])
    assert frames["carriage2"][1][0] == pytest.approx(joints_at(0)[1])
    assert tf[0].log_time == T0 + 1000
    last = decode_frame_transforms(tf[-1].data)
    assert last["carriage1"][1][0] == pytest.approx(joints_at(STATES - 10)[0])


def test_export_of_a_killed_writers_log(tmp_path):
    src, dst = tmp_path / "killed.mcap", tmp_path / "out.mcap"
    writer = write_log(src, close=False)
    try:
        summary = export_log(str(src), str(dst))
    finally:
        writer.close()
    assert not summary["source_complete"]
    assert read_back(dst)[1]["/joints"] == STATES


def test_export_refuses_a_log_without_joint_states(tmp_path):
    src, dst = tmp_path / "modes.mcap", tmp_path / "out.mcap"
    write_log(src, with_joints=False)
    with pytest.raises(ExportError, match="no joint states"):
        export_log(str(src), str(dst))
    assert list(tmp_path.iterdir()) == [src]  # no partial output left behind
    (tmp_path / "notes.txt").write_text("not a log")
    with pytest.raises(ExportError, match="not an MCAP file"):
        export_log(str(tmp_path / "notes.txt"), str(dst))
    with pytest.raises(ExportError, match="no such log file"):
        export_log(str(tmp_path / "missing.mcap"), str(dst))


# ---------------------------------------------------------------------------- the live server
URL = re.compile(r"ws://127\.0\.0\.1:(\d+)")
WAIT_S = 15.0


def start_foxglove(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*ARMCTL, "foxglove", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )


def recv_json_until(ws, done, deadline: float) -> dict:
    """Read text frames (skipping binary ones) until `done(message)`."""
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("the server did not send what was expected")
        frame = ws.recv(timeout=left)
        if isinstance(frame, str):
            message = json.loads(frame)
            if done(message):
                return message


def test_live_server_advertises_and_streams_transforms(router, client):
    from websockets.sync.client import connect

    proc = start_foxglove("--connect", router, "--port", "0")
    lines = Lines(proc)
    try:
        port = int(URL.search(lines.wait_for("ws://127.0.0.1:", WAIT_S)).group(1))
        deadline = time.monotonic() + WAIT_S
        with connect(
            f"ws://127.0.0.1:{port}", subprotocols=[SDK_SUBPROTOCOL], open_timeout=WAIT_S
        ) as ws:
            assert ws.subprotocol == SDK_SUBPROTOCOL
            info = recv_json_until(ws, lambda m: m["op"] == "serverInfo", deadline)
            assert info["name"] == "hybrid-arm"
            channels: dict = {}

            def advertised_all(m) -> bool:
                if m["op"] == "advertise":
                    channels.update({c["topic"]: c for c in m["channels"]})
                return set(channels) >= set(TOPICS)

            recv_json_until(ws, advertised_all, deadline)
            assert {t: c["schemaName"] for t, c in channels.items()} == EXPECTED_SCHEMAS
            assert channels["/tf"]["encoding"] == "protobuf"
            ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [{"id": 11, "channelId": channels["/tf"]["id"]}],
                    }
                )
            )
            state = JointState(
                stamp_ns=time.time_ns(),
                cycle=1,
                position=(0.25, 0.55, 0.1, -0.3, 1.0, 0.0),
                velocity=(0.0,) * 6,
                effort=(0.0,) * 6,
                drive_state=("OPERATION ENABLED",) * 6,
            )
            frames = None
            while frames is None:
                # The server's Zenoh subscriber may not be matched yet: publish until a frame
                # arrives.
                client.put("arm/state/joints", state.to_bytes())
                if time.monotonic() > deadline:
                    raise TimeoutError("no /tf message after publishing joint states")
                try:
                    frame = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(frame, bytes):
                    opcode, subscription, _log_time = struct.unpack_from("<BIQ", frame)
                    assert (opcode, subscription) == (1, 11)  # MessageData on our subscription
                    frames = decode_frame_transforms(frame[13:])
            world = live_world(client, ws, channels["/world"]["id"], deadline)
        assert frames["carriage1"] == ("A", [pytest.approx(0.25), 0.0, 0.0])
        assert frames["tool"][0] == "link3"
        assert {_fields(e)[3][0].decode() for e in world[2]} == {"obstacle/table", "obstacle/pipe"}
        proc.send_signal(signal.SIGINT)
        assert proc.wait(WAIT_S) == 0, "".join(lines.all)
    finally:
        stop_process(proc)


def live_world(client, ws, channel_id: int, deadline: float) -> dict:
    """Subscribe to /world, publish arm/world/state until a SceneUpdate arrives: its fields."""
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 12, "channelId": channel_id}]}))
    state = WorldState(stamp_ns=time.time_ns(), version=3, obstacles=(BOX, PIPE))
    while time.monotonic() < deadline:
        client.put("arm/world/state", state.to_bytes())
        try:
            frame = ws.recv(timeout=0.2)
        except TimeoutError:
            continue
        if isinstance(frame, bytes) and struct.unpack_from("<BI", frame) == (1, 12):
            return _fields(frame[13:])
    raise TimeoutError("no /world message after publishing a world state")


def test_live_server_refuses_a_taken_port():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        r = subprocess.run(
            [*ARMCTL, "foxglove", "--port", str(taken.getsockname()[1])],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=WAIT_S,
        )
    assert r.returncode == 2
    assert "cannot serve Foxglove" in r.stderr and "Traceback" not in r.stderr


def test_live_server_reports_an_unreachable_router():
    r = subprocess.run(
        [*ARMCTL, "foxglove", "--port", "0", "--connect", f"tcp/127.0.0.1:{free_port()}"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=WAIT_S,
    )
    assert r.returncode == 2
    assert "cannot reach a Zenoh router" in r.stderr and "Traceback" not in r.stderr


# ---------------------------------------------------------------------------- the world
BOX = BoxObstacle(
    id="table",
    shape="box",
    center=(1.0, 0.0, 0.5),
    size=(0.3, 0.8, 0.06),
    rotation=(0.0, 0.0, math.sin(0.2), math.cos(0.2)),
    frame="world",
)
PIPE = CylinderObstacle(
    id="pipe", shape="cylinder", center=(0.4, 0.1, 0.75), axis=(0, 1, 1), radius=0.03, length=2.0
)
FLOOR = HalfspaceObstacle(id="floor", shape="halfspace", point=(0, 0, -0.1), normal=(0, 1, 1))


def test_obstacles_are_drawn_where_and_as_large_as_they_are():
    box, pipe, floor = (fw.obstacle_body(o) for o in (BOX, PIPE, FLOOR))
    assert (box.id, box.frame, pipe.frame) == ("obstacle/table", fw.FRAME_WORLD, scene.FRAME_A)
    cube = box.shapes[0]
    assert cube.kind == "box" and cube.size == BOX.size and cube.position == BOX.center
    np.testing.assert_allclose(cube.orientation, BOX.rotation)
    assert box.shapes[1].kind == "text" and box.shapes[1].text == "table"
    cylinder = pipe.shapes[0]
    assert cylinder.size == pytest.approx((0.06, 0.06, 2.0))
    axis = np.array(PIPE.axis)
    ends = scene.cylinder_ends(cylinder)
    np.testing.assert_allclose(ends[0], np.array(PIPE.center) - axis, atol=1e-12)
    np.testing.assert_allclose(ends[1], np.array(PIPE.center) + axis, atol=1e-12)
    slab = floor.shapes[0]  # one slab, no label: its top face is the plane, its z the normal
    assert len(floor.shapes) == 1 and slab.kind == "box"
    top = scene.homogeneous(slab.position, slab.orientation) @ [0, 0, slab.size[2] / 2, 1]
    np.testing.assert_allclose(top[:3], FLOOR.point, atol=1e-12)
    np.testing.assert_allclose(
        scene.homogeneous(slab.position, slab.orientation)[:3, 2], FLOOR.normal, atol=1e-12
    )
    assert min(slab.size[:2]) >= 5.0 and slab.color[3] < 0.5  # large, and see-through


def write_world_log(path) -> None:
    """Joint states, the world service's 1 Hz state (one change: the pipe removed), odometry."""
    w = write_log(path, close=False)
    for k, obstacles in enumerate(((BOX, PIPE, FLOOR), (BOX, PIPE, FLOOR), (BOX, FLOOR))):
        t = T0 + k * 400_000_000
        state = WorldState(stamp_ns=t, version=1 if k < 2 else 2, obstacles=obstacles)
        _write(w, "arm/world/state", state, t + 6000)
        _write(w, "arm/base/odom", BaseOdom(stamp_ns=t, x=0.5 + k, vx=0.0), t + 7000)
    w.close()


def test_export_draws_the_world_and_places_frame_a_by_the_odometry(tmp_path):
    src, dst = tmp_path / "world.mcap", tmp_path / "world.foxglove.mcap"
    write_world_log(src)
    summary = export_log(str(src), str(dst))
    schemas, counts, messages = read_back(dst)
    assert schemas["/world"][0] == "foxglove.SceneUpdate" and summary["messages"]["/world"] >= 2
    updates = [_fields(m.data) for m in messages["/world"]]
    for update in updates:  # each replaces the whole world: a deletion of all, then entities
        assert len(update[1]) == 1
    ids = [{_fields(e)[3][0].decode() for e in update[2]} for update in updates]
    assert ids[0] == {"obstacle/table", "obstacle/pipe", "obstacle/floor"}
    assert ids[-1] == {"obstacle/table", "obstacle/floor"}  # the removed pipe is gone
    frames = {_fields(e)[3][0].decode(): _fields(e)[2][0].decode() for e in updates[0][2]}
    assert frames == {"obstacle/table": "world", "obstacle/pipe": "A", "obstacle/floor": "A"}
    bases = [decode_frame_transforms(m.data).get("A") for m in messages["/tf"]]
    bases = [b for b in bases if b is not None]
    assert bases and all(parent == "world" for parent, _ in bases)
    assert bases[-1][1] == [pytest.approx(2.5), 0.0, 0.0]  # the newest odometry's x
