"""The world service on a real router: arm/world answers every request with the whole world
and its version, refuses bad requests naming the field (changing nothing), and publishes
arm/world/state on every change and periodically."""

from __future__ import annotations

import pytest

from common.errors import RemoteError
from common.keys import Keys
from common.query import query
from hybrid_arm.collision.messages import WorldState
from hybrid_arm.testing.watcher import Watcher
from tests.conftest import REPO, run_armctl, start_module, stop_process, wait_alive

KEYS = Keys()
WORLD, STATE = f"{KEYS.root}/world", f"{KEYS.root}/world/state"
PIPE = {
    "id": "pipe",
    "shape": "cylinder",
    "center": [0.4, 0, 0.75],
    "axis": [0, 1, 0],
    "radius": 0.03,
    "length": 2.0,
    "frame": "world",
}


@pytest.fixture(scope="module")
def world_service(router, client, tmp_path_factory):
    log = tmp_path_factory.mktemp("logs") / "world.log"
    proc = start_module(
        "services.world",
        router,
        "--world",
        str(REPO / "config" / "world.toml"),
        "--state-period",
        "0.3",
        log_path=log,
    )
    wait_alive(client, KEYS.alive("world"), proc=proc)
    yield proc
    assert stop_process(proc) == 0, log.read_text()


def ask(client, request):
    return query(client, WORLD, request)


def refused(client, request) -> RemoteError:
    with pytest.raises(RemoteError) as err:
        ask(client, request)
    return err.value


def test_get_is_the_world_file(world_service, client):
    reply = ask(client, {"op": "get"})
    assert reply["version"] >= 1
    assert {"table", "heating_pipe", "floor"} <= {o["id"] for o in reply["obstacles"]}


def test_a_put_is_answered_and_published_with_the_next_version(world_service, client):
    watcher = Watcher(client, (STATE, WorldState.from_bytes))
    try:
        before = ask(client, {"op": "get"})["version"]
        reply = ask(client, {"op": "put", "obstacle": PIPE})
        assert reply["version"] == before + 1 and "pipe" in [o["id"] for o in reply["obstacles"]]
        state = watcher.wait(
            lambda w: (s := w.latest(STATE)) is not None and s.version == before + 1 and s,
            5.0,
            "the put's state",
        )
        assert [o.id for o in state.obstacles] == [o["id"] for o in reply["obstacles"]]
        again = ask(client, {"op": "put", "obstacle": {**PIPE, "radius": 0.05}})  # replaced by id
        assert again["version"] == before + 2
        assert [o["radius"] for o in again["obstacles"] if o["id"] == "pipe"] == [0.05]
    finally:
        for sub in watcher.subs:
            sub.undeclare()


@pytest.mark.parametrize(
    "request_, field",
    [
        ({"op": "put", "obstacle": {**PIPE, "radius": -0.03}}, "obstacle.radius"),
        ({"op": "put", "obstacle": {**PIPE, "shape": "sphere"}}, "obstacle.shape"),
        ({"op": "put", "obstacle": {**PIPE, "frame": "base"}}, "obstacle.frame"),
        ({"op": "remove", "id": "no-such-thing"}, "id"),
        ({"op": "replace", "obstacles": [PIPE, {**PIPE, "radius": 0.1}]}, "obstacles[1].id"),
        ({"op": "teleport"}, "op"),
        ({"obstacle": PIPE}, "op"),
    ],
)
def test_bad_requests_name_the_field_and_change_nothing(world_service, client, request_, field):
    before = ask(client, {"op": "get"})
    err = refused(client, request_)
    assert err.code == "bad_request" and err.message.startswith(field + ":")
    assert ask(client, {"op": "get"}) == before


def test_a_payload_that_is_not_msgpack_is_a_bad_request(world_service, client):
    assert refused(client, b"\xc1 not msgpack").code == "bad_request"


def test_replace_and_remove(world_service, client):
    before = ask(client, {"op": "get"})["version"]
    reply = ask(client, {"op": "replace", "obstacles": [PIPE]})
    assert reply["version"] == before + 1 and [o["id"] for o in reply["obstacles"]] == ["pipe"]
    reply = ask(client, {"op": "remove", "id": "pipe"})
    assert reply == {"version": before + 2, "obstacles": []}


def test_the_state_is_repeated_without_changes(world_service, client):
    watcher = Watcher(client, (STATE, WorldState.from_bytes, 10))
    try:
        version = ask(client, {"op": "get"})["version"]
        states = watcher.wait(
            lambda w: len(h := [s for s in w.history(STATE) if s.version == version]) >= 2 and h,
            5.0,
            "two periodic states",
        )
        assert states[1].stamp_ns > states[0].stamp_ns
    finally:
        for sub in watcher.subs:
            sub.undeclare()


def test_a_bad_world_file_stops_the_service_with_the_field_named(router, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[[obstacles]]\nid = "t"\nshape = "box"\ncenter = [0, 0, 0]\nsize = [1, -1, 1]\n'
    )
    log = tmp_path / "world.log"
    proc = start_module("services.world", router, "--world", str(bad), log_path=log)
    assert proc.wait(30) == 2
    assert "obstacles[0].size[1]" in log.read_text()


def test_armctl_world_add_remove_load(world_service, router, client, tmp_path):
    from tests.conftest import run_armctl

    added = run_armctl(
        "world",
        "add",
        '{"id": "beam", "shape": "box", "center": [0.6, 0, 0.9], "size": [0.1, 1.0, 0.1]}',
        "--connect",
        router,
    )
    assert added.returncode == 0, added.stderr
    assert "beam" in added.stdout and "size 100 1000 100 [mm]" in added.stdout
    assert "beam" in [o["id"] for o in ask(client, {"op": "get"})["obstacles"]]
    gone = run_armctl("world", "remove", "nothing", "--connect", router)
    assert gone.returncode == 1 and "bad_request" in gone.stderr
    loaded = run_armctl("world", "load", str(REPO / "config" / "world.toml"), "--connect", router)
    assert (
        loaded.returncode == 0
        and "3 obstacles" in loaded.stdout
        and "heating_pipe" in loaded.stdout
    )


def test_armctl_checks_obstacles_and_world_files_before_sending(tmp_path):
    from argparse import Namespace

    from armctl.command import CommandError
    from armctl.world_cmd import request_of

    bad = '{"id": "b", "shape": "box", "center": [0, 0, 0], "size": [1, 0, 1]}'
    for args, field in (
        (Namespace(world_action="add", obstacle=bad), "obstacle.size[1]"),
        (Namespace(world_action="add", obstacle="{not json"), "obstacle: not JSON"),
    ):
        with pytest.raises(CommandError) as err:
            request_of(args)
        assert field in str(err.value) and err.value.exit_code == 2
    dup = tmp_path / "dup.toml"
    dup.write_text(
        '[[obstacles]]\nid = "a"\nshape = "halfspace"\npoint = [0, 0, 0]\nnormal = [0, 0, 1]\n'
        '[[obstacles]]\nid = "a"\nshape = "halfspace"\npoint = [0, 0, 1]\nnormal = [0, 0, 1]\n'
    )
    with pytest.raises(CommandError) as err:
        request_of(Namespace(world_action="load", file=str(dup)))
    assert "obstacles[1].id" in str(err.value)
    assert request_of(Namespace(world_action="remove", id="x")) == {"op": "remove", "id": "x"}


def test_armctl_health_world_waits_for_its_state(world_service, router):
    """`armctl health world` (compose's check): the token, and a WorldState from the owner
    thread; a service that is not there is reported NOT alive."""
    ok = run_armctl("health", "world", "-e", router)
    assert ok.returncode == 0 and "world alive" in ok.stdout, ok.stderr
    missing = run_armctl("health", "world", "-e", router, "--root", "nobody/arm", "--timeout", "1")
    assert missing.returncode == 1 and "NOT alive" in missing.stderr
