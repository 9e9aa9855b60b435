"""The world service in the stack (issue 16): `armctl up` always runs it, `--world FILE` gives
it its obstacles (checked before anything starts), compose gives the file through ARM_WORLD.
Pure: command lines and parsers, no processes (the compose test runs the commands)."""

from __future__ import annotations

import argparse
import os

import pytest

from armctl import cli
from armctl.command import CommandError
from armctl.stack import STACK, stack_services
from armctl.up_cmd import checked_world_file
from services.world.service import WORLD_ENV, add_arguments
from tests.conftest import REPO
from tests.test_compose import command, load

EP = "tcp/127.0.0.1:7447"
WORLD_FILE = str(REPO / "config" / "world.toml")


def test_the_world_runs_in_every_stack_before_the_trajectory():
    for record in (False, True):
        names = [s.name for s in stack_services(record)]
        assert "world" in names and names.index("world") < names.index("trajectory")
    assert names[-1] == "supervisor"


def test_only_the_world_service_gets_the_world_file():
    by_name = {spec.name: spec for spec in STACK}
    world = by_name["world"].command(EP, "arm", True, world_file=WORLD_FILE)
    assert world[:3] == [world[0], "-m", "services.world"] and world[-2:] == ["--world", WORLD_FILE]
    assert "--world" not in by_name["world"].command(EP, "arm", True)
    for name, spec in by_name.items():
        if name != "world":
            assert "--world" not in spec.command(EP, "arm", True, world_file=WORLD_FILE), name


def test_up_takes_world_and_checks_the_file_before_starting_anything(tmp_path):
    args = cli.build_parser().parse_args(["up", "--sim", "--world", "config/world.toml"])
    assert args.world == "config/world.toml"
    here = os.getcwd()
    try:
        os.chdir(REPO)  # the file given relative to where armctl runs; the children get it whole
        assert checked_world_file("config/world.toml") == WORLD_FILE
    finally:
        os.chdir(here)
    assert checked_world_file(None) is None
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[[obstacles]]\nid = "t"\nshape = "box"\ncenter = [0, 0, 0]\nsize = [1, -1, 1]\n'
    )
    with pytest.raises(CommandError, match=r"--world: .*bad.toml: obstacles\[0\]\.size\[1\]") as e:
        checked_world_file(str(bad))
    assert e.value.exit_code == 2
    with pytest.raises(CommandError, match="--world: .*missing.toml: cannot read"):
        checked_world_file(str(tmp_path / "missing.toml"))


def test_the_world_service_reads_its_file_from_arm_world_unless_given(monkeypatch):
    def parsed(*argv: str) -> argparse.Namespace:
        parser = argparse.ArgumentParser()
        add_arguments(parser)
        return parser.parse_args(argv)

    monkeypatch.delenv(WORLD_ENV, raising=False)
    assert parsed().world is None
    monkeypatch.setenv(WORLD_ENV, "")  # compose's ${ARM_WORLD:-} when unset: no file
    assert parsed().world is None
    monkeypatch.setenv(WORLD_ENV, WORLD_FILE)
    assert parsed().world == WORLD_FILE
    assert parsed("--world", "other.toml").world == "other.toml"


def test_compose_gives_the_world_file_through_arm_world_in_the_config_directory():
    services = load()["services"]
    world = services["world"]
    assert world["environment"][WORLD_ENV] == "${ARM_WORLD:-}"
    assert "--world" not in command(world)  # the same command as armctl up's without --world
    assert {"router", "recorder"} <= set(world["depends_on"])
    assert "world" in services["trajectory"]["depends_on"]


def test_the_world_state_is_recorded_with_its_schema(tmp_path):
    """The recorder names the channel's schema by common.schemas and stores its JSON Schema."""
    from common.mcaplog import LogWriter, read_log, read_schemas
    from common.schemas import json_schema, message_type, schema_for
    from common.world_messages import WorldState
    from hybrid_arm.collision.world import load_world_file

    assert message_type("robot7/arm/world/state", "robot7/arm") == "WorldState"
    world = load_world_file(WORLD_FILE)
    state = WorldState(stamp_ns=1, version=world.version, obstacles=world.obstacles)
    path = tmp_path / "world.mcap"
    writer = LogWriter(path, metadata={"arm": {"root": "arm"}})
    writer.write("arm/world/state", "WorldState", schema_for("WorldState"), state.to_bytes(), 2, 1)
    writer.close()
    recorded = read_schemas(path)["arm/world/state"]
    assert recorded["schema_name"] == "WorldState"
    assert recorded["schema"] == json_schema(WorldState) == schema_for("WorldState")
    schema = recorded["schema"]
    assert schema["required"] == ["stamp_ns", "version", "obstacles"]
    items = schema["properties"]["obstacles"]["items"]
    assert items["required"] == ["id", "shape"]
    assert items["properties"]["shape"]["enum"] == ["box", "cylinder", "halfspace"]
    (message,) = list(read_log(path))
    assert WorldState.from_bytes(message.data) == state
