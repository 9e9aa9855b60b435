"""`armctl router`: only the Zenoh router (a router-mode session), as compose runs it."""

from __future__ import annotations

import argparse

from common.session import DEFAULT_CONNECT


def add_parser(sub) -> None:
    router = sub.add_parser(
        "router", help="only the Zenoh router (router-mode session), as in compose"
    )
    router.add_argument(
        "-l",
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint, repeatable (default {DEFAULT_CONNECT})",
    )
    router.add_argument(
        "-c", "--config", metavar="FILE.json5", help="Zenoh configuration of the router"
    )
    router.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from armctl.up import run_router

    return run_router(args.listen, args.config)
