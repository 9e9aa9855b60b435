"""armctl: start the stack, ask for IK/FK, send motion goals, analyse the workspace.

Human-facing units: mm and degrees, labelled; `--json` prints the contract's SI replies.

Every subcommand comes from one table, COMMANDS (python-can's interface table,
`can.interfaces.BACKENDS`, is the model): each module named there has `add_parser(subparsers)`,
which adds its command(s) and sets `run`, so `main` only calls `args.run(args)`. A module
imports no command body at its top (see armctl.command.lazy): the parser is built for every
`armctl ...`, `--help` included.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import sys

from common.errors import ArmError

#: The command modules, in `armctl --help` order. A module that is not installed yet (a
#: command still being written) is skipped, so its line can be added first.
COMMANDS: tuple[str, ...] = (
    "armctl.up_cmd",  # up
    "armctl.router_cmd",  # router
    "armctl.ik_cmd",  # ik
    "armctl.fk_cmd",  # fk
    "armctl.drives_cmd",  # drives
    "armctl.motion_cmd",  # move, cancel
    "armctl.mode_cmd",  # mode
    "armctl.status_cmd",  # status
    "armctl.log_cmd",  # log info|recover|plot|export-foxglove
    "armctl.replay_cmd",  # replay
    "armctl.foxglove_args",  # foxglove
    "armctl.health_cmd",  # health
    "armctl.certs_cmd",  # certs init|issue
    "armctl.can_cmd",  # can scan|sdo|monitor|record|check
    "armctl.workspace_args",  # workspace
    "armctl.model_cmd",  # model (issue 15)
    "armctl.sim_cmd",  # sim (issue 15)
    "armctl.world_cmd",  # world (issue 16)
)


def command_modules() -> list:
    """The installed modules of COMMANDS, imported, each once."""
    return [
        importlib.import_module(name)
        for name in dict.fromkeys(COMMANDS)
        if importlib.util.find_spec(name) is not None
    ]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="armctl", description="Control stack of the hybrid harvesting arm"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for module in command_modules():
        module.add_parser(sub)
    return parser


def main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return args.run(args)
    except ArmError as exc:
        print(f"armctl: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", 2)


def entry() -> None:
    sys.exit(main(build_parser().parse_args()))


if __name__ == "__main__":
    entry()
