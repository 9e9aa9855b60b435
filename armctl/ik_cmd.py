"""`armctl ik X Y Z --pitch DEG | --quat X Y Z W | --rpy R P Y`: inverse kinematics through arm/ik
(mm, degrees in; a table of solutions, best first, or `--json` the SI reply)."""

from __future__ import annotations

import argparse
import json
import math
import sys

from armctl.units import joints_from_human, quat_from_rpy_deg, unit_quat
from common.errors import ArmError
from common.session import add_session_args

TABLE_ROWS = 20
COLUMNS = (
    "#",
    "slider1 [mm]",
    "slider2 [mm]",
    "joint1 [deg]",
    "joint2 [deg]",
    "joint3 [deg]",
    "joint4 [deg]",
)


def add_parser(sub) -> None:
    ik = sub.add_parser("ik", help="inverse kinematics through arm/ik (mm, degrees)")
    add_session_args(ik)
    ik.add_argument("x_mm", type=float)
    ik.add_argument("y_mm", type=float)
    ik.add_argument("z_mm", type=float)
    how = ik.add_mutually_exclusive_group(required=True)
    how.add_argument(
        "--pitch", type=float, metavar="DEG", help="approach elevation, yaw free (the paper's mode)"
    )
    how.add_argument(
        "--quat", type=float, nargs=4, metavar=("X", "Y", "Z", "W"), help="full orientation"
    )
    how.add_argument(
        "--rpy",
        type=float,
        nargs=3,
        metavar=("R", "P", "Y"),
        help="full orientation, fixed-axis deg",
    )
    ik.add_argument("--roll", type=float, metavar="DEG", help="tool roll with --pitch (default 0)")
    ik.add_argument(
        "--step", type=float, metavar="MM", help="slider1 step with --pitch (default 1 mm)"
    )
    ik.add_argument(
        "--seed",
        type=float,
        nargs=6,
        metavar="Q",
        help="current joints: slider1 slider2 [mm] joint1..joint4 [deg]",
    )
    ik.add_argument("--max", type=int, metavar="N", help="at most N solutions")
    ik.add_argument("--json", action="store_true", help="print the SI reply as JSON")
    ik.add_argument("--timeout", type=float, default=5.0, metavar="S")
    ik.set_defaults(run=run)


def ik_request(args) -> dict:
    req: dict = {"position": [args.x_mm / 1000, args.y_mm / 1000, args.z_mm / 1000]}
    if args.pitch is not None:
        req["pitch"] = math.radians(args.pitch)
        if args.roll is not None:
            req["roll"] = math.radians(args.roll)
        if args.step is not None:
            req["step"] = args.step / 1000
    else:
        if args.roll is not None or args.step is not None:
            raise ArmError("--roll and --step go with --pitch")
        if args.quat is not None:
            req["orientation"] = unit_quat(args.quat)
        else:
            req["orientation"] = quat_from_rpy_deg(args.rpy)
    if args.seed is not None:
        req["seed"] = joints_from_human(args.seed)
    if args.max is not None:
        req["max_solutions"] = args.max
    return req


def print_ik(reply: dict) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console(width=None if sys.stdout.isatty() else 120)  # pipes get the whole table
    sols = reply["solutions"]
    if not sols:
        console.print(f"no solution: {reply.get('reason') or 'unknown'}")
        return
    table = Table(title=f"{len(sols)} solution{'s' * (len(sols) != 1)}, best first")
    for col in COLUMNS:
        table.add_column(escape(col), justify="right", no_wrap=True)  # "[mm]" is not markup
    for i, q in enumerate(sols[:TABLE_ROWS]):
        table.add_row(
            str(i + 1),
            *(f"{v * 1000:.3f}" for v in q[:2]),
            *(f"{math.degrees(v):.3f}" for v in q[2:]),
        )
    console.print(table)
    if len(sols) > TABLE_ROWS:
        console.print(f"... {len(sols) - TABLE_ROWS} more (use --max N or --json)")


def run(args: argparse.Namespace) -> int:
    from armctl.connect import call

    reply = call(
        args, lambda keys: keys.ik, ik_request(args), args.timeout, service="kinematics service"
    )
    print(json.dumps(reply)) if args.json else print_ik(reply)
    return 0
