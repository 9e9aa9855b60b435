"""`armctl health SERVICE`: exit 0 when the service's liveliness token is present (and, for a
service with a heartbeat, that heartbeat arrives), 1 when not (within --timeout), 2 when the
router cannot be reached: a container health check.

A token says the process is up, not that it works: the recorder keeps its token while its
writer could be stuck, so its check also waits for a fresh `arm/recorder/stats`, which only its
writer thread publishes, after it has written and flushed.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

from common.errors import MessageError
from common.keys import Keys
from common.messages import RecorderStats
from common.session import add_session_args
from common.world_messages import WorldState

#: service -> (the key of its heartbeat, the message it must decode as). The world's state comes
#: from its owner thread (at least every second), so it also says that thread answers.
HEARTBEATS = {
    "recorder": (lambda keys: keys.recorder_stats, RecorderStats),
    "world": (lambda keys: keys.world_state, WorldState),
}


def add_parser(sub) -> None:
    p = sub.add_parser(
        "health",
        help="is SERVICE alive (its arm/alive/SERVICE token; the recorder: writing)? "
        "exit 0 yes, 1 no",
    )
    add_session_args(p)
    p.add_argument(
        "service", help="a service name, e.g. motor_bridge, or 'router' for the router alone"
    )
    p.add_argument(
        "--timeout", type=float, default=3.0, metavar="S", help="how long to look (default 3 s)"
    )
    p.set_defaults(run=run_health)


def _wait_heartbeat(session, key: str, message_type, timeout_s: float) -> bool:
    got = threading.Event()

    def on_sample(sample) -> None:
        try:
            message_type.from_bytes(sample.payload.to_bytes())
        except MessageError:
            return
        got.set()

    sub = session.declare_subscriber(key, on_sample)
    try:
        return got.wait(max(timeout_s, 0.0))
    finally:
        sub.undeclare()


def run_health(args: argparse.Namespace) -> int:
    from armctl.connect import session_for

    deadline = time.monotonic() + args.timeout
    with session_for(args) as session:
        if args.service == "router":  # reaching it was the check
            print("router reachable")
            return 0
        keys = Keys(args.root)
        key = keys.alive(args.service)
        seen = threading.Event()
        # history=True: the router answers with the tokens already declared, so no wait for news.
        sub = session.liveliness().declare_subscriber(key, lambda s: seen.set(), history=True)
        try:
            alive = seen.wait(args.timeout)
        finally:
            sub.undeclare()
        if not alive:
            print(f"{args.service} NOT alive ({key})", file=sys.stderr)
            return 1
        beat = HEARTBEATS.get(args.service)
        if beat is not None:
            beat_key = beat[0](keys)
            if not _wait_heartbeat(session, beat_key, beat[1], deadline - time.monotonic()):
                print(
                    f"{args.service} alive but NOT working: no {beat_key} within"
                    f" {args.timeout:g} s (stats are published only by a writer that writes)",
                    file=sys.stderr,
                )
                return 1
    print(f"{args.service} alive ({key})")
    return 0
