"""`armctl foxglove`'s arguments, apart from its server: building the CLI's parser must not
import the Foxglove SDK (every command, the containers' health checks among them, paid ~40 MB
and its start-up for it)."""

from __future__ import annotations

from armctl.command import lazy
from common.session import add_session_args

DEFAULT_HOST, DEFAULT_PORT, DEFAULT_RATE_HZ = "127.0.0.1", 8765, 50.0


def add_parser(sub) -> None:
    p = sub.add_parser(
        "foxglove", help="a live Foxglove WebSocket server on 127.0.0.1 showing the arm in 3D"
    )
    add_session_args(p)
    p.add_argument(
        "--host",
        default=DEFAULT_HOST,
        help="address to serve on (default %(default)s: this machine only; 0.0.0.0 exposes it)",
    )
    p.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help="WebSocket port (default %(default)s; 0: any free)",
    )
    p.add_argument(
        "--rate",
        type=float,
        default=DEFAULT_RATE_HZ,
        metavar="HZ",
        help="3D updates per second (default %(default)g; the joint state comes at 500 Hz)",
    )
    p.set_defaults(run=lazy("armctl.foxglove_cmd", "run_foxglove"))
