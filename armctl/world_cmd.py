"""`armctl world show|add|remove|load`: the obstacles through arm/world (issue 16).

    armctl world show [--json]
    armctl world add '{"id": "pipe", "shape": "cylinder", "center": [0.4, 0, 0.75],
                       "axis": [0, 1, 0], "radius": 0.03, "length": 2.0}'
    armctl world remove pipe
    armctl world load config/world.toml        (replaces the whole world)

`add` takes the contract's OBSTACLE as JSON, in SI units (m), and adds it or replaces the one
with its id; `show` prints mm. Obstacles are checked here first, so a typing error is named at
once (exit 2); the world service checks them again and refuses what it cannot take (exit 1).
"""

from __future__ import annotations

import argparse
import json

from armctl.command import CommandError
from common.session import add_session_args

SERVICE = "world service (python -m services.world, or armctl up)"


def add_parser(sub) -> None:
    world = sub.add_parser("world", help="the obstacles: show, add, remove, load a world file")
    actions = world.add_subparsers(dest="world_action", required=True)
    for name, help_text in (
        ("show", "print the world and its version"),
        ("add", "add an obstacle (the contract's OBSTACLE as JSON, SI units)"),
        ("remove", "remove the obstacle with this id"),
        ("load", "replace the whole world by a world file (TOML)"),
    ):
        p = actions.add_parser(name, help=help_text)
        add_session_args(p)
        if name == "add":
            p.add_argument(
                "obstacle", metavar="JSON", help='e.g. \'{"id": "t", "shape": "box", ...}\''
            )
        elif name == "remove":
            p.add_argument("id")
        elif name == "load":
            p.add_argument("file", metavar="FILE.toml")
        p.add_argument("--json", action="store_true", help="print the contract's reply")
        p.add_argument("--timeout", type=float, default=5.0, metavar="S")
        p.set_defaults(run=run)


def request_of(args: argparse.Namespace) -> dict:
    """The arm/world request of a command line, checked here first."""
    from common.errors import ConfigError, MessageError
    from hybrid_arm.collision.messages import obstacle_from_dict
    from hybrid_arm.collision.world import load_world_file

    if args.world_action == "show":
        return {"op": "get"}
    if args.world_action == "remove":
        return {"op": "remove", "id": args.id}
    if args.world_action == "load":
        try:
            world = load_world_file(args.file)
        except ConfigError as exc:
            raise CommandError(f"world file: {exc}") from None
        return {"op": "replace", "obstacles": [o.to_dict() for o in world.obstacles]}
    try:
        data = json.loads(args.obstacle)
        return {"op": "put", "obstacle": obstacle_from_dict(data, "obstacle.").to_dict()}
    except json.JSONDecodeError as exc:
        raise CommandError(f"obstacle: not JSON ({exc.msg} at character {exc.pos})") from None
    except MessageError as exc:
        raise CommandError(str(exc)) from None


def describe(obstacle: dict) -> str:
    """One line per obstacle, lengths in mm."""

    def mm(values):
        return " ".join(f"{v * 1000:.0f}" for v in values)

    frame = obstacle.get("frame", "A")
    if obstacle["shape"] == "box":
        what = f"centre {mm(obstacle['center'])}  size {mm(obstacle['size'])}"
        if obstacle.get("rotation"):
            what += "  rotation [x y z w] " + " ".join(f"{v:.4f}" for v in obstacle["rotation"])
    elif obstacle["shape"] == "cylinder":
        axis = " ".join(f"{v:.3f}" for v in obstacle["axis"])
        what = (
            f"centre {mm(obstacle['center'])}  axis {axis}  radius {obstacle['radius'] * 1000:.0f}"
            f"  length {obstacle['length'] * 1000:.0f}"
        )
    else:
        normal = " ".join(f"{v:.3f}" for v in obstacle["normal"])
        what = f"point {mm(obstacle['point'])}  normal {normal}"
    return f"  {obstacle['id']:<16} {obstacle['shape']:<9} {what} [mm]  frame {frame}"


def run(args: argparse.Namespace) -> int:
    from armctl.connect import call

    request = request_of(args)
    reply = call(args, lambda keys: f"{keys.root}/world", request, args.timeout, service=SERVICE)
    if args.json:
        print(json.dumps(reply))
        return 0
    obstacles = reply["obstacles"]
    print(
        f"world version {reply['version']}: {len(obstacles)} obstacle{'s' * (len(obstacles) != 1)}"
    )
    for obstacle in obstacles:
        print(describe(obstacle))
    return 0
