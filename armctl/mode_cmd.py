"""armctl mode [REQUEST]: show the supervisor's mode, or ask for a change (arm/mode/request).

`home` answers HOMING at once; armctl then follows arm/mode until READY (or FAULT), since
homing every axis can take a minute. Built on hybrid_arm.client's Arm, like every program.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from common.messages import REQUESTS, ModeState
from common.session import add_session_args

HOMING_WAIT_S = 180.0


def add_parser(sub) -> None:
    mode = sub.add_parser(
        "mode",
        help="show the mode, or request enable, disable, home, teleop, ready, "
        "reset, estop or release",
    )
    add_session_args(mode)
    mode.add_argument(
        "request", nargs="?", choices=REQUESTS, help="the request (none: show the mode)"
    )
    mode.add_argument(
        "--timeout", type=float, default=10.0, metavar="S", help="for the reply (default 10 s)"
    )
    mode.add_argument("--json", action="store_true")
    mode.set_defaults(run=run_mode)


def _show(mode: ModeState, as_json: bool) -> None:
    if as_json:
        print(json.dumps(mode.to_dict()))
        return
    age_s = max(0.0, (time.time_ns() - mode.since_ns) / 1e9)
    print(f"mode {mode.mode} for {age_s:.1f} s" + (f" ({mode.reason})" if mode.reason else ""))


def run_mode(args: argparse.Namespace) -> int:
    from armctl.connect import open_arm
    from hybrid_arm.client import RequestError, Unavailable

    with open_arm(args, timeout_s=args.timeout) as arm:
        if args.request is None:
            try:
                mode = arm.wait_mode(lambda m: True, args.timeout)
            except Unavailable:
                print(
                    f"armctl: no {arm.keys.mode} within {args.timeout:g} s; is the supervisor "
                    "running?",
                    file=sys.stderr,
                )
                return 2
            _show(mode, args.json)
            return 0
        try:
            final = arm.request_mode(args.request, args.timeout)
            if final == "HOMING":
                print("homing every axis ...", file=sys.stderr)
                final = arm.wait_mode(lambda m: m.mode != "HOMING", HOMING_WAIT_S).mode
            mode = arm.wait_mode(lambda m: m.mode == final, 2.0)
        except Unavailable:
            print(
                f"armctl: nothing answered on {arm.keys.mode_request}; is the supervisor running?",
                file=sys.stderr,
            )
            return 2
        except RequestError as exc:
            print(f"armctl: {args.request} refused: {exc.code}: {exc.message}", file=sys.stderr)
            return 1
        except TimeoutError:
            mode = None
        if mode is not None and mode.mode == final:
            _show(mode, args.json)
        else:
            print(json.dumps({"mode": final}) if args.json else f"mode {final}")
        expected = {
            "home": "READY",
            "enable": "READY",
            "reset": "OFF",
            "estop": "ESTOP",
            "release": "FAULT",
            "disable": "OFF",
            "teleop": "TELEOP",
            "ready": "READY",
        }[args.request]
        return 0 if final == expected or (args.request == "disable" and final == "FAULT") else 1
