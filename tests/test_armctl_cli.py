"""armctl's command table (armctl/cli.py): every command from one list of modules, each setting its
own `run`; bodies imported only when a command runs; a command's error is one line and its exit
code. Pure: no router, no stack."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

import armctl.cli as cli
from armctl.command import CommandError, lazy
from tests.conftest import REPO

#: The command lines other hosts and people rely on (docs, CONTRACT.md, compose's health checks).
COMMANDS = {
    "up",
    "router",
    "ik",
    "fk",
    "drives",
    "move",
    "cancel",
    "mode",
    "status",
    "log",
    "replay",
    "foxglove",
    "health",
    "certs",
    "can",
    "workspace",
}
LINES = [
    ["up", "--sim"],
    ["up", "--sim", "--physics", "twin"],
    ["router", "-l", "tcp/127.0.0.1:7448"],
    ["ik", "500", "0", "300", "--pitch", "0"],
    ["fk", "0", "0", "0", "0", "0", "0"],
    ["drives", "enable"],
    ["move", "joint", "0", "0", "0", "0", "0", "0"],
    ["cancel"],
    ["mode", "enable"],
    ["status", "--once"],
    ["log", "info", "x.mcap"],
    ["replay", "x.mcap", "--rate", "max"],
    ["foxglove"],
    ["health", "router"],
    ["certs", "init", "--out", "d"],
    ["can", "scan"],
    ["workspace", "--samples", "10"],
]
HEAVY = (
    "numpy",
    "mcap",
    "rich",
    "hybrid_arm.client",
    "hybrid_arm.kinematics",
    "foxglove",
    "matplotlib",
)


def _commands(parser: argparse.ArgumentParser) -> set[str]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return set(action.choices)


def test_every_command_comes_from_the_table_and_sets_its_run():
    assert COMMANDS <= _commands(cli.build_parser())
    parser = cli.build_parser()
    for line in LINES:
        assert callable(parser.parse_args(line).run), line


def test_a_listed_module_not_installed_yet_is_skipped_but_a_broken_one_is_not(
    monkeypatch, tmp_path
):
    monkeypatch.setattr(cli, "COMMANDS", cli.COMMANDS + ("armctl.no_such_cmd",))
    assert COMMANDS <= _commands(cli.build_parser())
    (tmp_path / "broken_cmd.py").write_text("import no_such_dependency_anywhere\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(cli, "COMMANDS", cli.COMMANDS + ("broken_cmd",))
    with pytest.raises(ModuleNotFoundError, match="no_such_dependency_anywhere"):
        cli.build_parser()


def test_building_the_parser_imports_no_command_body():
    probe = (
        "import sys, armctl.cli; armctl.cli.build_parser(); "
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_a_commands_error_is_one_line_with_its_exit_code(capsys):
    def refused(args):
        raise CommandError("arm/fk refused the request: bad_request: joints: expected 6 numbers", 1)

    assert cli.main(argparse.Namespace(run=refused)) == 1
    assert (
        capsys.readouterr().err
        == "armctl: arm/fk refused the request: bad_request: joints: expected 6 numbers\n"
    )


def test_lazy_imports_the_body_only_when_the_command_runs():
    run = lazy("json", "dumps")
    assert run({"a": 1}) == '{"a": 1}'
    with pytest.raises(ModuleNotFoundError):
        lazy("armctl.no_such_body", "run")(argparse.Namespace())


def test_up_gives_the_physics_to_the_simulated_bridge_alone():
    """`armctl up --sim --physics twin` (the contract's command line): the bridge gets the flag
    after --sim, no other service gets it, and without --sim it is refused naming the flag."""
    from armctl.stack import STACK

    by_name = {spec.name: spec for spec in STACK}
    bridge = by_name["motor_bridge"].command("tcp/127.0.0.1:7447", "arm", True, physics="twin")
    assert bridge[-3:] == ["--sim", "--physics", "twin"]
    assert by_name["motor_bridge"].command("tcp/127.0.0.1:7447", "arm", True)[-1] == "--sim"
    real = by_name["motor_bridge"].command("tcp/127.0.0.1:7447", "arm", False, physics="twin")
    assert "--physics" not in real and "--sim" not in real
    for name, spec in by_name.items():
        if name != "motor_bridge":
            assert "--physics" not in spec.command(
                "tcp/127.0.0.1:7447", "arm", True, physics="twin"
            )
    parser = cli.build_parser()
    with pytest.raises(SystemExit):
        parser.parse_args(["up", "--sim", "--physics", "rubber"])
    args = parser.parse_args(["up", "--physics", "twin"])
    with pytest.raises(CommandError, match="--physics: only with --sim") as refused:
        args.run(args)
    assert refused.value.exit_code == 2
