"""The world model (issue 16): obstacles as the contract's OBSTACLE, validation naming the
field, atomic versioned changes, frames, and the world file."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from common.errors import ConfigError, MessageError, TooLargeError
from hybrid_arm.collision.messages import (
    MAX_OBSTACLES,
    WorldReply,
    WorldRequest,
    WorldState,
    obstacle_from_dict,
)
from hybrid_arm.collision.world import World, load_world_file

REPO = Path(__file__).resolve().parents[1]
BOX = {"id": "table", "shape": "box", "center": [0.7, 0.4, 0.05], "size": [0.6, 0.5, 0.1]}
CYL = {
    "id": "pipe",
    "shape": "cylinder",
    "center": [0.6, 0.0, 0.75],
    "axis": [0, 2, 0],
    "radius": 0.03,
    "length": 2.0,
    "frame": "world",
}
HALF = {"id": "floor", "shape": "halfspace", "point": [0, 0, -0.05], "normal": [0, 0, 3]}


def test_the_contracts_shapes_round_trip():
    for data in (BOX, CYL, HALF):
        ob = obstacle_from_dict(data)
        again = obstacle_from_dict(ob.to_dict())
        assert again == ob
    assert obstacle_from_dict(CYL).axis == (0.0, 1.0, 0.0)  # directions are normalized
    assert obstacle_from_dict(HALF).normal == (0.0, 0.0, 1.0)
    assert obstacle_from_dict(BOX).frame == "A"  # frame A unless "world"


@pytest.mark.parametrize(
    "change, field",
    [
        ({"size": [0.6, -0.5, 0.1]}, "size[1]"),
        ({"size": [0.6, 0.0, 0.1]}, "size[1]"),
        ({"size": [0.6, 1e6, 0.1]}, "size[1]"),
        ({"size": [0.6, math.nan, 0.1]}, "size[1]"),
        ({"center": [math.inf, 0, 0]}, "center[0]"),
        ({"center": [1e5, 0, 0]}, "center[0]"),
        ({"shape": "sphere"}, "shape"),
        ({"shape": None}, "shape"),
        ({"frame": "B"}, "frame"),
        ({"rotation": [0, 0, 0, 2]}, "rotation"),
        ({"id": ""}, "id"),
        ({"id": 7}, "id"),
        ({"size": [1, 1]}, "size"),
    ],
)
def test_bad_obstacles_name_the_field(change, field):
    with pytest.raises(MessageError) as err:
        obstacle_from_dict({**BOX, **change}, "obstacle.")
    assert err.value.field == "obstacle." + field


@pytest.mark.parametrize(
    "data, field",
    [
        ({**CYL, "radius": -1}, "radius"),
        ({**CYL, "length": math.inf}, "length"),
        ({**CYL, "axis": [0, 0, 0]}, "axis"),
        ({**HALF, "normal": [0, 0, 0]}, "normal"),
        ({k: v for k, v in CYL.items() if k != "radius"}, "radius"),
    ],
)
def test_bad_cylinders_and_halfspaces_name_the_field(data, field):
    with pytest.raises(MessageError) as err:
        obstacle_from_dict(data)
    assert err.value.field == field


def test_changes_are_versioned_and_atomic():
    w0 = World()
    w1 = w0.apply(WorldRequest.from_dict({"op": "put", "obstacle": BOX}))
    w2 = w1.apply(WorldRequest.from_dict({"op": "put", "obstacle": CYL}))
    assert (w0.version, w1.version, w2.version) == (0, 1, 2) and w2.ids() == ("table", "pipe")
    w3 = w2.apply(WorldRequest.from_dict({"op": "put", "obstacle": {**BOX, "size": [1, 1, 1]}}))
    assert w3.ids() == ("table", "pipe") and w3.get("table").size == (
        1.0,
        1.0,
        1.0,
    )  # replaced in place
    with pytest.raises(MessageError) as err:
        w3.apply(WorldRequest.from_dict({"op": "remove", "id": "nothing"}))
    assert err.value.field == "id"
    with pytest.raises(MessageError) as err:  # one bad obstacle: the whole replace is refused
        WorldRequest.from_dict({"op": "replace", "obstacles": [BOX, {**CYL, "radius": 0}]})
    assert err.value.field == "obstacles[1].radius"
    assert w3.ids() == ("table", "pipe") and w3.version == 3  # nothing changed
    w4 = w3.apply(WorldRequest.from_dict({"op": "remove", "id": "table"}))
    assert w4.ids() == ("pipe",) and w4.version == 4
    w5 = w4.apply(WorldRequest.from_dict({"op": "replace", "obstacles": []}))
    assert w5.ids() == () and w5.version == 5
    assert w5.apply(WorldRequest(op="get")) is w5


def test_duplicate_ids_and_too_many_are_refused():
    with pytest.raises(MessageError) as err:
        WorldRequest.from_dict({"op": "replace", "obstacles": [BOX, CYL, {**HALF, "id": "table"}]})
    assert err.value.field == "obstacles[2].id" and "obstacles[0]" in err.value.message
    many = [{**HALF, "id": f"h{i}"} for i in range(MAX_OBSTACLES + 1)]
    with pytest.raises(TooLargeError):
        WorldRequest.from_dict({"op": "replace", "obstacles": many})


@pytest.mark.parametrize(
    "data, field",
    [
        ({"op": "put"}, "obstacle"),
        ({"op": "remove"}, "id"),
        ({"op": "replace"}, "obstacles"),
        ({"op": "erase"}, "op"),
        ({}, "op"),
        ({"op": "replace", "obstacles": "all"}, "obstacles"),
        ({"op": "put", "obstacle": [1, 2]}, "obstacle"),
    ],
)
def test_bad_requests_name_the_field(data, field):
    with pytest.raises(MessageError) as err:
        WorldRequest.from_dict(data)
    assert err.value.field == field


def test_replies_and_states_round_trip():
    w = World().replace((obstacle_from_dict(BOX), obstacle_from_dict(CYL)))
    reply = WorldReply.from_bytes(w.reply().to_bytes())
    assert reply.version == 1 and reply.obstacles == w.obstacles
    state = WorldState(stamp_ns=5, version=w.version, obstacles=w.obstacles)
    assert WorldState.from_bytes(state.to_bytes()) == state


@given(st.floats(-2.0, 2.0, allow_nan=False))
def test_world_frame_obstacles_move_against_the_base(x):
    w = World().replace(
        (obstacle_from_dict(BOX), obstacle_from_dict(CYL), obstacle_from_dict(HALF))
    )
    box, cyl, half = w.in_frame_a(x)
    assert box == obstacle_from_dict(BOX)  # frame A: unmoved
    assert cyl.center == pytest.approx((0.6 - x, 0.0, 0.75)) and cyl.frame == "A"
    assert half == obstacle_from_dict(HALF)


def test_the_example_world_file_loads():
    w = load_world_file(REPO / "config" / "world.toml")
    assert w.version == 1 and set(w.ids()) == {"table", "heating_pipe", "floor"}


@pytest.mark.parametrize(
    "text, field",
    [
        (
            '[[obstacles]]\nid = "a"\nshape = "box"\ncenter = [0, 0, 0]\nsize = [1, 1, -1]\n',
            "obstacles[0].size[2]",
        ),
        (
            '[[obstacles]]\nid = "a"\nshape = "halfspace"\npoint = [0, 0, 0]\nnormal = [0, 0, 1]\n'
            '[[obstacles]]\nid = "a"\nshape = "halfspace"\npoint = [0, 0, 1]\n'
            "normal = [0, 0, -1]\n",
            "obstacles[1].id",
        ),
        ('[[obstacles]]\nid = "a"\nshape = "cone"\n', "obstacles[0].shape"),
        (
            '[[obstacles]]\nid = "a"\nshape = "box"\ncenter = [0, 0, 0]\nsize = [1, 1, 1]\n'
            'frame = "base"\n',
            "obstacles[0].frame",
        ),
        ("[world]\n", "world"),
    ],
)
def test_bad_world_files_name_the_file_and_field(tmp_path, text, field):
    path = tmp_path / "w.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_world_file(path)
    assert str(path) in str(err.value) and field in str(err.value)


def test_unreadable_world_files_are_config_errors(tmp_path):
    with pytest.raises(ConfigError):
        load_world_file(tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text("[[obstacles]\n")
    with pytest.raises(ConfigError):
        load_world_file(tmp_path / "bad.toml")
