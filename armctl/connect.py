"""How every armctl command reaches the stack: a session or a client `Arm` from the shared
--connect/--listen/--mode/--config flags, and one query with the stack's answers turned into
one clear line and an exit code (CommandError):

    reply = call(
        args, lambda keys: keys.fk, {"joints": q}, args.timeout, service="kinematics service"
    )

no router -> exit 2; nothing answered -> exit 2 (`is the SERVICE running?`); refused -> exit 1.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import zenoh

from armctl.command import CommandError
from common.errors import RemoteError, ServiceUnavailable
from common.keys import Keys
from common.session import DEFAULT_CONNECT, session_config_from_args

UP_HINT = "is `armctl up` running?"


def where(args) -> str:
    """The router endpoints the command connects to, for messages."""
    return ", ".join(args.connect or [DEFAULT_CONNECT])


def _config(args) -> zenoh.Config:
    try:
        return session_config_from_args(args)
    except (zenoh.ZError, ValueError, OSError) as exc:
        raise CommandError(f"the Zenoh configuration is not usable: {exc}") from None


@contextmanager
def session_for(args) -> Iterator[zenoh.Session]:
    """An open session, closed on leaving; CommandError (exit 2) when no router answers."""
    conf = _config(args)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError:
        raise CommandError(f"cannot reach a Zenoh router at {where(args)}; {UP_HINT}") from None
    with session:
        yield session


def ask(
    session: zenoh.Session,
    args,
    key: str,
    request: dict,
    timeout_s: float,
    *,
    service: str,
    missing_exit: int = 2,
) -> dict:
    """One query through `session`: its decoded reply, or CommandError naming the key: nothing
    answered (`missing_exit`, with a hint at `service`), or refused (exit 1, the contract's
    code)."""
    from hybrid_arm.client.arm import query

    try:
        return query(session, key, request, timeout_s)
    except ServiceUnavailable:
        raise CommandError(
            f"nothing answered on {key} within {timeout_s:g} s (router {where(args)}); "
            f"is the {service} running?",
            missing_exit,
        ) from None
    except RemoteError as exc:
        raise CommandError(f"{key} refused the request: {exc.code}: {exc.message}", 1) from None


def call(
    args,
    key_of: Callable[[Keys], str],
    request: dict,
    timeout_s: float,
    *,
    service: str,
    missing_exit: int = 2,
) -> dict:
    """Open a session, ask once, close: the whole of a command that is one query."""
    with session_for(args) as session:
        return ask(
            session,
            args,
            key_of(Keys(args.root)),
            request,
            timeout_s,
            service=service,
            missing_exit=missing_exit,
        )


def open_arm(args, timeout_s: float = 5.0):
    """The client library's Arm (no version check: a CLI should still talk to an older stack);
    CommandError (exit 2) when no router answers."""
    from hybrid_arm.client import Arm, Disconnected

    try:
        return Arm.open(
            _config(args),
            root=args.root,
            timeout_s=timeout_s,
            check_version=False,
            where=where(args),
        )
    except Disconnected:
        raise CommandError(f"cannot reach a Zenoh router at {where(args)}; {UP_HINT}") from None
