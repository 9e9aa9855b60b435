"""Zenoh sessions with Zenoh's own flag conventions, multicast scouting always off.

parser = argparse.ArgumentParser(); add_session_args(parser)
with zenoh.open(session_config_from_args(parser.parse_args())) as session: ...
"""

from __future__ import annotations

import argparse
import json
import os

import zenoh

from common.keys import DEFAULT_ROOT

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
#: The default of every tool's and service's --config: how `armctl up` and compose hand their
#: services a client configuration (credentials, TLS) for a router with access rules.
CONFIG_ENV_VAR = "ARM_ZENOH_CONFIG"
MODES = ("client", "peer", "router")
#: A silently lost link (cable, a frozen host) is noticed after this long without hearing from
#: the other side; Zenoh's default is 10 s. Each side sends keep-alives every lease/KEEP_ALIVE.
LEASE_MS = int(os.environ.get("ARM_ZENOH_LEASE_MS", "400"))
KEEP_ALIVE = 4
ZENOH_DEFAULT_LEASE_MS = 10000
#: Batches queued per link for the REAL_TIME priority (Zenoh's default is 2). Setpoints are
#: express (a batch each), so two queued and a tx task 1 ms late dropped the next one: ~2 % of
#: setpoints were lost on a loaded 2-core machine, at the trajectory and again at the router.
REAL_TIME_QUEUE_BATCHES = 16
#: The largest message a session accepts (Zenoh's default is 1 GiB): above the largest reply the
#: stack sends (kinematics caps replies at 32 MiB), far below what a flood of huge payloads
#: would need to exhaust a subscriber's queue (issue 19).
RX_MAX_MESSAGE_BYTES = 64 << 20
ZENOH_DEFAULT_RX_MAX = 1 << 30


def add_session_args(parser: argparse.ArgumentParser, default_mode: str = "client") -> None:
    """--connect/--listen (repeatable), --mode, --config, --root: the flags every tool shares."""
    g = parser.add_argument_group("zenoh")
    g.add_argument(
        "-e",
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to connect to, repeatable (default {DEFAULT_CONNECT} unless --listen is "
        "given)",
    )
    g.add_argument(
        "-l",
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on, repeatable",
    )
    g.add_argument(
        "-m",
        "--mode",
        choices=MODES,
        default=default_mode,
        help=f"session mode (default {default_mode})",
    )
    g.add_argument(
        "-c",
        "--config",
        metavar="FILE.json5",
        default=os.environ.get(CONFIG_ENV_VAR) or None,
        help=f"a Zenoh configuration file (flags override it; default ${CONFIG_ENV_VAR}), e.g. a "
        "client's credentials or TLS files",
    )
    g.add_argument(
        "--root", default=DEFAULT_ROOT, help="root of every key expression (default %(default)s)"
    )


def session_config(
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    mode: str = "client",
    config_file: str | None = None,
) -> zenoh.Config:
    """A zenoh.Config from explicit endpoints; multicast scouting is forced off."""
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if json.loads(conf.get_json("transport/link/tx/queue/size/real_time")) == 2:  # Zenoh's default
        conf.insert_json5("transport/link/tx/queue/size/real_time", str(REAL_TIME_QUEUE_BATCHES))
    if json.loads(conf.get_json("transport/link/rx/max_message_size")) == ZENOH_DEFAULT_RX_MAX:
        conf.insert_json5("transport/link/rx/max_message_size", str(RX_MAX_MESSAGE_BYTES))
    if (
        json.loads(conf.get_json("transport/link/tx/lease")) == ZENOH_DEFAULT_LEASE_MS
    ):  # a file's own value wins
        conf.insert_json5("transport/link/tx/lease", str(LEASE_MS))
        conf.insert_json5("transport/link/tx/keep_alive", str(KEEP_ALIVE))
    return conf


def _config_connects(config_file: str | None) -> bool:
    """Whether a Zenoh configuration file names endpoints to connect to itself (e.g. tls/...)."""
    if not config_file:
        return False
    endpoints = json.loads(zenoh.Config.from_file(config_file).get_json("connect/endpoints"))
    return bool(
        endpoints if isinstance(endpoints, list) else any(endpoints.values())
    )  # list, or per mode


def session_config_from_args(args: argparse.Namespace) -> zenoh.Config:
    connect = args.connect
    if (
        not connect
        and not args.listen
        and args.mode != "router"
        and not _config_connects(args.config)
    ):
        connect = [DEFAULT_CONNECT]
    return session_config(connect, args.listen, args.mode, args.config)


def local_endpoint(listen: str) -> str:
    """Where a process on this machine connects to reach `listen` (0.0.0.0/[::] -> loopback)."""
    proto, _, rest = listen.partition("/")
    host, _, port = rest.rpartition(":")
    if host in ("0.0.0.0", "[::]", ""):
        host = "127.0.0.1"
    return f"{proto}/{host}:{port}"
