"""`armctl up`: the router and every service of the stack on this machine (armctl/up.py)."""

from __future__ import annotations

import argparse

from armctl.command import CommandError
from common.session import DEFAULT_CONNECT


def add_parser(sub) -> None:
    up = sub.add_parser("up", help="start the router and every service on this machine")
    up.add_argument("--sim", action="store_true", help="use simulated drives")
    up.add_argument(
        "-l",
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"router endpoint, repeatable (default {DEFAULT_CONNECT})",
    )
    up.add_argument(
        "-c", "--config", metavar="FILE.json5", help="Zenoh configuration of the router"
    )
    up.add_argument("--root", default="arm")
    up.add_argument(
        "--record", metavar="DIR", help="also run the recorder, writing MCAP files into DIR"
    )
    up.add_argument(
        "--physics",
        choices=("axes", "twin"),
        help="with --sim: the simulated drives' physics, per-axis models (default) or the MuJoCo "
        "twin of the whole arm (docs/twin.md)",
    )
    up.add_argument(
        "--world",
        metavar="FILE.toml",
        help="the obstacles the world service starts with (e.g. config/world.toml; default "
        "$ARM_WORLD, else an empty world): docs/world.md",
    )
    up.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from armctl.up import run_up

    if args.physics is not None and not args.sim:
        raise CommandError("--physics: only with --sim (real drives have real physics)")
    return run_up(
        args.listen,
        args.root,
        args.sim,
        args.config,
        record_dir=args.record,
        physics=args.physics,
        world_file=checked_world_file(args.world),
    )


def checked_world_file(path: str | None) -> str | None:
    """The world file as an absolute path, read and validated before anything starts: a bad
    one is refused here naming the file and field, not by a world service restarted in a loop."""
    if path is None:
        return None
    import os

    from common.errors import ConfigError
    from hybrid_arm.collision.world import load_world_file

    try:
        load_world_file(path)
    except ConfigError as exc:
        raise CommandError(f"--world: {exc}") from None
    return os.path.abspath(path)
