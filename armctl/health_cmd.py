"""`armctl health SERVICE`: exit 0 when the service's liveliness token is present, 1 when not
(within --timeout), 2 when the router cannot be reached: a container health check."""
from __future__ import annotations

import argparse
import sys
import threading

from armctl.drives import open_session
from common.keys import Keys


def add_health_parser(sub, add_session_args) -> None:
    p = sub.add_parser("health", help="is SERVICE alive (its arm/alive/SERVICE token)? exit 0 yes, 1 no")
    add_session_args(p)
    p.add_argument("service", help="a service name, e.g. motor_bridge, or 'router' for the router alone")
    p.add_argument("--timeout", type=float, default=3.0, metavar="S", help="how long to look (default 3 s)")


def run_health(args: argparse.Namespace) -> int:
    session = open_session(args)
    if session is None:
        return 2
    with session:
        if args.service == "router":          # reaching it was the check
            print("router reachable")
            return 0
        key = Keys(args.root).alive(args.service)
        seen = threading.Event()
        # history=True: the router answers with the tokens already declared, so no wait for news.
        sub = session.liveliness().declare_subscriber(key, lambda s: seen.set(), history=True)
        try:
            alive = seen.wait(args.timeout)
        finally:
            sub.undeclare()
    print(f"{args.service} {'alive' if alive else 'NOT alive'} ({key})", file=sys.stdout if alive else sys.stderr)
    return 0 if alive else 1
