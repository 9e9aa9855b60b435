"""armctl drives: the motor bridge's commands, bypassing the supervisor (bring-up, tests), and the latest
joint state. `minimum_jerk` streams test moves straight to the bridge in tests."""
from __future__ import annotations

import sys
import threading

import numpy as np
import zenoh

from armctl.client import query
from armctl.connect import open_session    # noqa: F401  (also imported from here by other commands)
from common.config import JOINT_NAMES
from common.errors import RemoteError, ServiceUnavailable
from common.keys import Keys
from common.messages import JointState

COMMANDS = {"enable": "enable", "disable": "disable", "quick-stop": "quick_stop", "reset": "fault_reset",
            "home": "home"}


def run_drives(args) -> int:
    session = open_session(args)
    if session is None:
        return 2
    with session:
        key = Keys(args.root).cmd(COMMANDS[args.action])
        try:
            reply = query(session, key, {}, args.timeout)
        except ServiceUnavailable:
            print(f"armctl: nothing answered on {key}; is the motor bridge running?", file=sys.stderr)
            return 2
        except RemoteError as exc:
            print(f"armctl: {key}: {exc.code}: {exc.message}", file=sys.stderr)
            return 1
    if "homed" in reply:
        print("homed: " + ", ".join(reply["homed"]))
    else:
        print("drive states: " + ", ".join(f"{n} {s}" for n, s in zip(JOINT_NAMES, reply["drive_state"])))
    return 0


def latest_state(session: zenoh.Session, keys: Keys, timeout_s: float) -> JointState | None:
    got, box = threading.Event(), []

    def on_state(sample: zenoh.Sample) -> None:
        if not got.is_set():
            box.append(JointState.from_bytes(sample.payload.to_bytes()))
            got.set()

    sub = session.declare_subscriber(keys.state_joints, on_state)
    try:
        got.wait(timeout_s)
    finally:
        sub.undeclare()
    return box[0] if box else None


def minimum_jerk(start: np.ndarray, goal: np.ndarray, duration: float, t: float) -> tuple[np.ndarray, np.ndarray]:
    s = min(max(t / duration, 0.0), 1.0)
    shape = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    rate = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / duration
    return start + (goal - start) * shape, (goal - start) * rate
