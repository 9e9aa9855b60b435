"""The service runner: one session, a liveliness token, an orderly close on SIGINT/SIGTERM.

A service provides `start(ctx) -> list of things to undeclare`; the runner declares
`<root>/alive/<service>` only after `start` returns, so a seen token means ready, and then
calls `on_ready()` on the handles that have it (a put racing a declaration in another thread
can hang a zenoh session at start-up, so publishing threads start only then).
"""
from __future__ import annotations

import argparse
import gc
import hashlib
import importlib.metadata
import json
import logging
import signal
import threading
from dataclasses import dataclass
from typing import Callable, Iterable

import zenoh

from common.config import ArmModel, load_arm_model
from common.errors import ArmError, ConfigError, MessageError
from common.messages import CONTRACT_VERSION, ENCODING, ErrorReply, ServiceInfo
from common.keys import Keys
from common.session import add_session_args, session_config_from_args

log = logging.getLogger(__name__)
MAX_ERROR_MESSAGE = 1000     # characters of an error reply's message


@dataclass
class ServiceContext:
    name: str
    session: zenoh.Session
    keys: Keys
    model: ArmModel
    args: argparse.Namespace


StartFn = Callable[[ServiceContext], Iterable]


def answer(query: zenoh.Query, handle: Callable[[bytes], bytes]) -> None:
    """Reply with handle(payload), or with an error naming the field; never raise."""
    payload = query.payload.to_bytes() if query.payload is not None else b""
    try:
        if not payload:
            raise MessageError("payload", "empty; expected a msgpack map")
        query.reply(query.key_expr, handle(payload), encoding=ENCODING)
        return
    except MessageError as exc:
        err = ErrorReply(error=exc.code, message=str(exc))
    except Exception as exc:   # a bug must not kill the service; the client still gets an answer
        log.exception("internal error on %s", query.key_expr)
        err = ErrorReply(error="internal", message=f"{type(exc).__name__}: {exc}")
    if len(err.message) > MAX_ERROR_MESSAGE:    # whatever a handler quoted, the reply stays small
        err = ErrorReply(error=err.error, message=err.message[:MAX_ERROR_MESSAGE] + "... (cut)")
    query.reply_err(err.to_bytes(), encoding=ENCODING)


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
    reply = ServiceInfo(service=ctx.name, version=stack_version(), contract=CONTRACT_VERSION,
                        arm_model=model_fingerprint(ctx.model)).to_bytes()

    def on_query(query: zenoh.Query) -> None:
        query.reply(query.key_expr, reply, encoding=ENCODING)
    return ctx.session.declare_queryable(ctx.keys.info, on_query)


def service_parser(name: str, description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=f"python -m services.{name}", description=description)
    add_session_args(parser)
    parser.add_argument("--arm-config", metavar="FILE.toml", help="arm model (default: packaged, or $ARM_MODEL_CONFIG)")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return parser


def setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    logging.getLogger("canopen").setLevel(max(logging.WARNING, logging.getLevelName(level)))   # per-SDO chatter


def wait_for_stop_signal() -> None:
    """Block until SIGINT or SIGTERM."""
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not stop.wait(0.5):   # wakes to let Python run signal handlers promptly
            pass
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def run_service(name: str, args: argparse.Namespace, start: StartFn) -> int:
    """Run a service until SIGINT/SIGTERM; returns the process exit code."""
    setup_logging(args.log_level)
    try:
        model = load_arm_model(args.arm_config)
        keys = Keys(args.root)
        session = zenoh.open(session_config_from_args(args))
    except (ConfigError, ValueError) as exc:
        log.error("%s: bad configuration: %s", name, exc)
        return 2
    except zenoh.ZError as exc:
        log.error("%s: cannot open a Zenoh session (%s): %s", name, ", ".join(args.connect or ["default"]), exc)
        return 2
    with session:
        ctx = ServiceContext(name, session, keys, model, args)
        try:
            handles = list(start(ctx))
        except ConfigError as exc:
            log.error("%s: bad configuration: %s", name, exc)
            return 2
        except ArmError as exc:
            log.error("%s: cannot start: %s", name, exc)
            return 3
        handles.append(declare_info(ctx))
        gc.freeze()   # start-up objects live for good; keep them out of every later collection
        token = session.liveliness().declare_token(keys.alive(name))
        for handle in handles:       # declarations done: threads that publish may start now
            if hasattr(handle, "on_ready"):
                handle.on_ready()
        log.info("%s ready (root %s)", name, keys.root)
        wait_for_stop_signal()
        log.info("%s stopping", name)
        token.undeclare()
        for handle in reversed(handles):
            for method in ("undeclare", "close", "stop"):     # zenoh entities, loops, simulators
                if hasattr(handle, method):
                    getattr(handle, method)()
                    break
    log.info("%s stopped", name)
    return 0
