"""armctl mode [REQUEST]: show the supervisor's mode, or ask for a change (arm/mode/request).

`home` answers HOMING at once; armctl then follows arm/mode until READY (or FAULT), since
homing every axis can take a minute.
"""
from __future__ import annotations

import json
import sys
import threading
import time

from armctl.client import query
from armctl.drives import open_session
from common.errors import MessageError, RemoteError, ServiceUnavailable
from common.keys import Keys
from common.messages import REQUESTS, ModeState

HOMING_WAIT_S = 180.0


def add_mode_parser(sub, add_session_args) -> None:
    mode = sub.add_parser("mode", help="show the mode, or request enable, disable, home, teleop, ready, "
                                       "reset, estop or release")
    add_session_args(mode)
    mode.add_argument("request", nargs="?", choices=REQUESTS, help="the request (none: show the mode)")
    mode.add_argument("--timeout", type=float, default=10.0, metavar="S", help="for the reply (default 10 s)")
    mode.add_argument("--json", action="store_true")


class ModeWatch:
    """The newest arm/mode."""

    def __init__(self, session, keys: Keys):
        self.latest: ModeState | None = None
        self.changed = threading.Condition()
        self.sub = session.declare_subscriber(keys.mode, self._on_mode)

    def _on_mode(self, sample) -> None:
        try:
            mode = ModeState.from_bytes(sample.payload.to_bytes())
        except MessageError:
            return
        with self.changed:
            self.latest = mode
            self.changed.notify_all()

    def wait(self, predicate, timeout_s: float) -> ModeState | None:
        with self.changed:
            self.changed.wait_for(lambda: self.latest is not None and predicate(self.latest), timeout_s)
            return self.latest


def _show(mode: ModeState, as_json: bool) -> None:
    if as_json:
        print(json.dumps(mode.to_dict()))
        return
    age_s = max(0.0, (time.time_ns() - mode.since_ns) / 1e9)
    print(f"mode {mode.mode} for {age_s:.1f} s" + (f" ({mode.reason})" if mode.reason else ""))


def run_mode(args) -> int:
    session = open_session(args)
    if session is None:
        return 2
    keys = Keys(args.root)
    with session:
        watch = ModeWatch(session, keys)
        if args.request is None:
            mode = watch.wait(lambda m: True, args.timeout)
            if mode is None:
                print(f"armctl: no {keys.mode} within {args.timeout:g} s; is the supervisor running?", file=sys.stderr)
                return 2
            _show(mode, args.json)
            return 0
        try:
            reply = query(session, keys.mode_request, {"request": args.request}, args.timeout)
        except ServiceUnavailable:
            print(f"armctl: nothing answered on {keys.mode_request}; is the supervisor running?", file=sys.stderr)
            return 2
        except RemoteError as exc:
            print(f"armctl: {args.request} refused: {exc.code}: {exc.message}", file=sys.stderr)
            return 1
        final = reply["mode"]
        if final == "HOMING":
            print("homing every axis ...", file=sys.stderr)
            mode = watch.wait(lambda m: m.mode != "HOMING", HOMING_WAIT_S)
            final = mode.mode if mode is not None else "HOMING"
        mode = watch.wait(lambda m: m.mode == final, 2.0)
        if mode is not None and mode.mode == final:
            _show(mode, args.json)
        else:
            print(json.dumps(reply) if args.json else f"mode {final}")
        expected = {"home": "READY", "enable": "READY", "reset": "OFF", "estop": "ESTOP", "release": "FAULT",
                    "disable": "OFF", "teleop": "TELEOP", "ready": "READY"}[args.request]
        return 0 if final == expected or (args.request == "disable" and final == "FAULT") else 1
