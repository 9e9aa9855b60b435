"""How every armctl command reaches the stack: a session or a client `Arm` from the shared
--connect/--listen/--mode/--config flags, with one clear line when no router answers."""
from __future__ import annotations

import sys

import zenoh

from common.session import session_config_from_args
from hybrid_arm.client import Arm, Disconnected


def _where(args) -> str:
    return ", ".join(args.connect or ["tcp/127.0.0.1:7447"])


def open_session(args) -> zenoh.Session | None:
    try:
        return zenoh.open(session_config_from_args(args))
    except zenoh.ZError:
        print(f"armctl: cannot reach a Zenoh router at {_where(args)}", file=sys.stderr)
        return None


def open_arm(args, timeout_s: float = 5.0) -> Arm | None:
    """The client library's Arm (no version check: a CLI should still talk to an older stack)."""
    try:
        return Arm.open(session_config_from_args(args), root=args.root, timeout_s=timeout_s, check_version=False,
                        where=_where(args))
    except Disconnected:
        print(f"armctl: cannot reach a Zenoh router at {_where(args)}", file=sys.stderr)
        return None
