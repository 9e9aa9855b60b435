"""`armctl replay FILE`: publish a log back onto Zenoh (a stub: being built)."""
from __future__ import annotations

import argparse


def add_replay_parser(sub, add_session_args) -> None:
    p = sub.add_parser("replay", help="publish an MCAP log back onto Zenoh with its original timing")
    add_session_args(p)
    p.add_argument("file")


def run_replay(args: argparse.Namespace) -> int:
    raise NotImplementedError
