"""`armctl drives enable|disable|quick-stop|reset|home`: the motor bridge's commands directly
(arm/cmd/**), bypassing the supervisor: for bring-up and tests; `armctl mode` otherwise."""

from __future__ import annotations

import argparse

from common.session import add_session_args

COMMANDS = {
    "enable": "enable",
    "disable": "disable",
    "quick-stop": "quick_stop",
    "reset": "fault_reset",
    "home": "home",
}


def add_parser(sub) -> None:
    drives = sub.add_parser(
        "drives",
        help="the bridge's drive commands directly (arm/cmd/**), bypassing the "
        "supervisor: for bring-up and tests; use `armctl mode` otherwise",
    )
    add_session_args(drives)
    drives.add_argument("action", choices=tuple(COMMANDS))
    drives.add_argument("--timeout", type=float, default=60.0, metavar="S")
    drives.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from armctl.connect import call
    from common.config import JOINT_NAMES

    reply = call(
        args, lambda keys: keys.cmd(COMMANDS[args.action]), {}, args.timeout, service="motor bridge"
    )
    if "homed" in reply:
        print("homed: " + ", ".join(reply["homed"]))
    else:
        print(
            "drive states: "
            + ", ".join(f"{n} {s}" for n, s in zip(JOINT_NAMES, reply["drive_state"]))
        )
    return 0
