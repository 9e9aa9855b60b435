"""python -m bench.echo --connect tcp/127.0.0.1:PORT: the Zenoh benchmarks' transport baseline.

A client-mode session with one queryable on `bench/echo` that replies with the query's payload,
the same way the kinematics service replies (payload to bytes, reply with the msgpack
encoding), and a liveliness token `bench/alive/echo` declared once it is ready.
"""

from __future__ import annotations

import argparse
import logging
import sys

import zenoh

from common.messages import ENCODING
from common.service import setup_logging, wait_for_stop_signal
from common.session import add_session_args, session_config_from_args

ECHO_KEY = "bench/echo"
ECHO_ALIVE = "bench/alive/echo"
log = logging.getLogger("bench.echo")


def _echo(query: zenoh.Query) -> None:
    payload = query.payload.to_bytes() if query.payload is not None else b""
    query.reply(query.key_expr, payload, encoding=ENCODING)


def main() -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bench.echo", description=__doc__.splitlines()[0]
    )
    add_session_args(parser)
    args = parser.parse_args()
    setup_logging("WARNING")
    with zenoh.open(session_config_from_args(args)) as session:
        queryable = session.declare_queryable(ECHO_KEY, _echo)
        token = session.liveliness().declare_token(ECHO_ALIVE)
        log.info("echo ready")
        wait_for_stop_signal()
        token.undeclare()
        queryable.undeclare()
    return 0


if __name__ == "__main__":
    sys.exit(main())
