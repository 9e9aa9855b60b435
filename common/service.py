"""The service runner: one session, a liveliness token, an orderly close on SIGINT/SIGTERM.

A service is a `Service`: built from its context (configuration, no network), it `declare`s
its publishers, subscribers and queryables; the runner declares `<root>/alive/<service>` only
after that, so a seen token means ready, and then calls `on_ready()` (a put racing a
declaration in another thread can hang a zenoh session at start-up, so publishing threads
start only then). On SIGINT/SIGTERM the token goes first, then `close()` (an ExitStack undoes
everything in reverse order, also after a start that failed half way). Each
`services/<name>/__main__.py` is one call of `main`.
"""

from __future__ import annotations

import argparse
import gc
import hashlib
import importlib.metadata
import json
import logging
import signal
import sys
import threading
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Protocol, TypeVar

import zenoh

from common.config import ArmModel, load_arm_model
from common.errors import ArmError, ConfigError, MessageError
from common.keys import Keys
from common.messages import CONTRACT_VERSION, ENCODING, ErrorReply, ServiceInfo
from common.session import add_session_args, session_config_from_args

log = logging.getLogger(__name__)
MAX_ERROR_MESSAGE = 1000  # characters of an error reply's message, at most
CUT = "... (cut)"


@dataclass
class ServiceContext:
    name: str
    session: zenoh.Session
    keys: Keys
    model: ArmModel
    args: argparse.Namespace


class Service(Protocol):
    """What the runner drives. `declare` is called once, after the service was built;
    `on_ready` once its liveliness token is out; `close` on the way out, also when `declare`
    failed half way (so it undoes only what was done)."""

    def declare(self, session: zenoh.Session, keys: Keys) -> None: ...

    def on_ready(self) -> None: ...

    def close(self) -> None: ...


MakeFn = Callable[[ServiceContext], Service]
StartFn = Callable[[ServiceContext, "Parts"], None]
E = TypeVar("E")
P = TypeVar("P", bound="Part")


def own(stack: ExitStack, entity: E) -> E:
    """`entity` (a Zenoh publisher, subscriber, queryable, token) undeclared when `stack` closes."""
    stack.callback(entity.undeclare)
    return entity


def error_reply(code: str, message: str) -> bytes:
    """The payload of a reply_err: ErrorReply, its message cut to MAX_ERROR_MESSAGE characters."""
    if len(message) > MAX_ERROR_MESSAGE:  # whatever a handler quoted, the reply stays small
        message = message[: MAX_ERROR_MESSAGE - len(CUT)] + CUT
    return ErrorReply(error=code, message=message).to_bytes()


def reply_error(query: zenoh.Query, code: str, message: str) -> None:
    query.reply_err(error_reply(code, message), encoding=ENCODING)


def payload_of(query: zenoh.Query) -> bytes:
    """A query's payload; MessageError when there is none (every request is a msgpack map)."""
    payload = query.payload.to_bytes() if query.payload is not None else b""
    if not payload:
        raise MessageError("payload", "empty; expected a msgpack map")
    return payload


def answer(query: zenoh.Query, handle: Callable[[bytes], bytes]) -> None:
    """Reply with handle(payload), or with an error naming the field; never raise."""
    try:
        query.reply(query.key_expr, handle(payload_of(query)), encoding=ENCODING)
        return
    except MessageError as exc:
        code, message = exc.code, str(exc)
    except Exception as exc:  # a bug must not kill the service; the client still gets an answer
        log.exception("internal error on %s", query.key_expr)
        code, message = "internal", f"{type(exc).__name__}: {exc}"
    reply_error(query, code, message)


def stack_version() -> str:
    """The installed distribution's version (a source tree that is not installed says so)."""
    try:
        return importlib.metadata.version("hybrid-arm")
    except importlib.metadata.PackageNotFoundError:
        return "0+unknown"


def model_fingerprint(model: ArmModel) -> str:
    """A short hash of the arm model's values: two hosts with the same model agree on it."""
    text = json.dumps(model.as_dict(), sort_keys=True, default=str)
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:16]


def declare_info(ctx: ServiceContext):
    """arm/info: this service's name, the stack's version, the contract's version, the model."""
    reply = ServiceInfo(
        service=ctx.name,
        version=stack_version(),
        contract=CONTRACT_VERSION,
        arm_model=model_fingerprint(ctx.model),
    ).to_bytes()

    def on_query(query: zenoh.Query) -> None:
        query.reply(query.key_expr, reply, encoding=ENCODING)

    return ctx.session.declare_queryable(ctx.keys.info, on_query)


def service_parser(name: str, description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=f"python -m services.{name}", description=description)
    add_session_args(parser)
    parser.add_argument(
        "--arm-config",
        metavar="FILE.toml",
        help="arm model (default: packaged, or $ARM_MODEL_CONFIG)",
    )
    parser.add_argument(
        "--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR")
    )
    return parser


def setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    logging.getLogger("canopen").setLevel(
        max(logging.WARNING, logging.getLevelName(level))
    )  # per-SDO chatter


def wait_for_stop_signal() -> None:
    """Block until SIGINT or SIGTERM."""
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not stop.wait(0.5):  # wakes to let Python run signal handlers promptly
            pass
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


class Part(Protocol):
    """A piece of a service with a thread or a resource of its own: started by `on_ready`,
    stopped by `close`."""

    def on_ready(self) -> None: ...

    def close(self) -> None: ...


class Parts:
    """A service written as `start(ctx, parts)`: the start function makes its pieces in order
    and says what each is (`entity` for a Zenoh publisher/subscriber/queryable, `part` for one
    with `on_ready`/`close`, `on_close` for anything else); on_ready starts the parts in that
    order, close undoes everything last first (also after a start that failed half way)."""

    def __init__(self, ctx: ServiceContext, start: StartFn):
        self.ctx, self.start = ctx, start
        self._stack = ExitStack()
        self._ready: list[Callable[[], None]] = []

    @classmethod
    def maker(cls, start: StartFn) -> MakeFn:
        return lambda ctx: cls(ctx, start)

    def entity(self, entity: E) -> E:
        return own(self._stack, entity)

    def part(self, part: P) -> P:
        self._stack.callback(part.close)
        self._ready.append(part.on_ready)
        return part

    def on_close(self, fn: Callable[[], object]) -> None:
        self._stack.callback(fn)

    def declare(self, session: zenoh.Session, keys: Keys) -> None:
        self.start(self.ctx, self)

    def on_ready(self) -> None:
        for start in self._ready:
            start()

    def close(self) -> None:
        self._stack.close()


def _open(name: str, args: argparse.Namespace):
    """(model, keys, session), or None after logging why not."""
    try:
        return (
            load_arm_model(args.arm_config),
            Keys(args.root),
            zenoh.open(session_config_from_args(args)),
        )
    except (ConfigError, ValueError) as exc:
        log.error("%s: bad configuration: %s", name, exc)
    except zenoh.ZError as exc:
        log.error(
            "%s: cannot open a Zenoh session (%s): %s",
            name,
            ", ".join(args.connect or ["default"]),
            exc,
        )
    return None


def run_service(name: str, args: argparse.Namespace, make: MakeFn) -> int:
    """Run a service until SIGINT/SIGTERM; returns the process exit code (2: bad configuration,
    3: it cannot start)."""
    setup_logging(args.log_level)
    opened = _open(name, args)
    if opened is None:
        return 2
    model, keys, session = opened
    try:
        code = _serve(ServiceContext(name, session, keys, model, args), make)
    finally:
        # close(), not `with session`: the exit of a `with` needs the session to itself and fails
        # ("Already borrowed") while another thread is still inside a call on it (a quick stop
        # retried with a 5 s timeout); close() ends such a call.
        session.close()
    if code:
        return code
    log.info("%s stopped", name)
    return 0


def _serve(ctx: ServiceContext, make: MakeFn) -> int:
    """Declare, announce, wait for SIGINT/SIGTERM, undo everything in reverse order."""
    name, session, keys = ctx.name, ctx.session, ctx.keys
    with ExitStack() as stack:
        try:
            service = make(ctx)
            stack.callback(service.close)
            service.declare(session, keys)
        except ConfigError as exc:
            log.error("%s: bad configuration: %s", name, exc)
            return 2
        except ArmError as exc:
            log.error("%s: cannot start: %s", name, exc)
            return 3
        own(stack, declare_info(ctx))
        gc.freeze()  # start-up objects live for good; keep them out of every later collection
        own(stack, session.liveliness().declare_token(keys.alive(name)))
        service.on_ready()  # declarations done: threads that publish may start now
        log.info("%s ready (root %s)", name, keys.root)
        wait_for_stop_signal()
        log.info("%s stopping", name)
    return 0


def main(
    name: str,
    description: str,
    make: MakeFn,
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None,
    exit_code: Callable[[], int] | None = None,
) -> None:
    """`python -m services.<name>`: parse the common flags and the service's own, run it, exit
    with its code (or `exit_code()` after a clean stop, e.g. the recorder's failed writer)."""
    parser = service_parser(name, description)
    if add_arguments is not None:
        add_arguments(parser)
    code = run_service(name, parser.parse_args(), make)
    sys.exit(code or (exit_code() if exit_code is not None else 0))
