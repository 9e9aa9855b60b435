"""armctl: start the stack, ask for IK/FK, send motion goals, analyse the workspace.

Human-facing units: mm and degrees, labelled; `--json` prints the contract's SI replies.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys

import numpy as np

from common.errors import ArmError, RemoteError, ServiceUnavailable
from common.keys import Keys
from common.session import add_session_args, session_config_from_args

log = logging.getLogger("armctl")
TABLE_ROWS = 20


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="armctl", description="Control stack of the hybrid harvesting arm")
    sub = parser.add_subparsers(dest="command", required=True)

    up = sub.add_parser("up", help="start the router and every service on this machine")
    up.add_argument("--sim", action="store_true", help="use simulated drives")
    up.add_argument("-l", "--listen", action="append", metavar="ENDPOINT",
                    help="router endpoint, repeatable (default tcp/127.0.0.1:7447)")
    up.add_argument("-c", "--config", metavar="FILE.json5", help="Zenoh configuration of the router")
    up.add_argument("--root", default="arm")
    up.add_argument("--record", metavar="DIR", help="also run the recorder, writing MCAP files into DIR")

    router = sub.add_parser("router", help="only the Zenoh router (router-mode session), as in compose")
    router.add_argument("-l", "--listen", action="append", metavar="ENDPOINT",
                        help="endpoint, repeatable (default tcp/127.0.0.1:7447)")
    router.add_argument("-c", "--config", metavar="FILE.json5", help="Zenoh configuration of the router")

    ik = sub.add_parser("ik", help="inverse kinematics through arm/ik (mm, degrees)")
    add_session_args(ik)
    ik.add_argument("x_mm", type=float)
    ik.add_argument("y_mm", type=float)
    ik.add_argument("z_mm", type=float)
    how = ik.add_mutually_exclusive_group(required=True)
    how.add_argument("--pitch", type=float, metavar="DEG", help="approach elevation, yaw free (the paper's mode)")
    how.add_argument("--quat", type=float, nargs=4, metavar=("X", "Y", "Z", "W"), help="full orientation")
    how.add_argument("--rpy", type=float, nargs=3, metavar=("R", "P", "Y"), help="full orientation, fixed-axis deg")
    ik.add_argument("--roll", type=float, metavar="DEG", help="tool roll with --pitch (default 0)")
    ik.add_argument("--step", type=float, metavar="MM", help="slider1 step with --pitch (default 1 mm)")
    ik.add_argument("--seed", type=float, nargs=6, metavar="Q",
                    help="current joints: slider1 slider2 [mm] joint1..joint4 [deg]")
    ik.add_argument("--max", type=int, metavar="N", help="at most N solutions")
    ik.add_argument("--json", action="store_true", help="print the SI reply as JSON")
    ik.add_argument("--timeout", type=float, default=5.0, metavar="S")

    fk = sub.add_parser("fk", help="forward kinematics through arm/fk (mm, degrees)")
    add_session_args(fk)
    fk.add_argument("joints", type=float, nargs=6, metavar="Q",
                    help="slider1 slider2 [mm] joint1 joint2 joint3 joint4 [deg]")
    fk.add_argument("--json", action="store_true")
    fk.add_argument("--timeout", type=float, default=5.0, metavar="S")

    drives = sub.add_parser("drives", help="the bridge's drive commands directly (arm/cmd/**), bypassing the "
                                           "supervisor: for bring-up and tests; use `armctl mode` otherwise")
    add_session_args(drives)
    drives.add_argument("action", choices=("enable", "disable", "quick-stop", "reset", "home"))
    drives.add_argument("--timeout", type=float, default=60.0, metavar="S")

    from armctl.motion_cmd import add_move_parser
    add_move_parser(sub, add_session_args)
    from armctl.mode_cmd import add_mode_parser
    add_mode_parser(sub, add_session_args)
    from armctl.status_cmd import add_status_parser
    add_status_parser(sub, add_session_args)
    from armctl.log_cmd import add_log_parser
    add_log_parser(sub)
    from armctl.replay_cmd import add_replay_parser
    add_replay_parser(sub, add_session_args)
    from armctl.foxglove_args import add_foxglove_parser
    add_foxglove_parser(sub, add_session_args)
    from armctl.health_cmd import add_health_parser
    add_health_parser(sub, add_session_args)
    from armctl.certs_cmd import add_certs_parser
    add_certs_parser(sub)
    from armctl.can_cmd import add_can_parser
    add_can_parser(sub)

    ws = sub.add_parser("workspace", help="Monte Carlo workspace, Table II and Fig. 9 views")
    ws.add_argument("--samples", type=int, default=5_000_000, metavar="N", help="samples per arm (default 5M, ~40 s)")
    ws.add_argument("--voxel", type=float, default=20.0, metavar="MM", help="voxel edge (default 20 mm)")
    ws.add_argument("--out", default="figures", metavar="DIR", help="where the PNGs go (default figures/)")
    ws.add_argument("--seed", type=int, default=0, help="random seed")
    ws.add_argument("--json", action="store_true")
    return parser


def joints_from_human(values) -> list[float]:
    """slider1 slider2 [mm] joint1..4 [deg] -> SI."""
    return [values[0] / 1000, values[1] / 1000] + [math.radians(v) for v in values[2:]]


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
            q = np.array(args.quat)
            req["orientation"] = (q / np.linalg.norm(q)).tolist()
        else:
            from hybrid_arm.kinematics.rotations import matrix_to_quat, rpy_to_matrix
            r, p, y = (math.radians(v) for v in args.rpy)
            req["orientation"] = matrix_to_quat(rpy_to_matrix(r, p, y)).tolist()
    if args.seed is not None:
        req["seed"] = joints_from_human(args.seed)
    if args.max is not None:
        req["max_solutions"] = args.max
    return req


def print_ik(reply: dict) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table
    console = Console(width=None if sys.stdout.isatty() else 120)   # pipes get the whole table
    sols = reply["solutions"]
    if not sols:
        console.print(f"no solution: {reply.get('reason') or 'unknown'}")
        return
    table = Table(title=f"{len(sols)} solution{'s' * (len(sols) != 1)}, best first")
    for col in ("#", "slider1 [mm]", "slider2 [mm]", "joint1 [deg]", "joint2 [deg]", "joint3 [deg]", "joint4 [deg]"):
        table.add_column(escape(col), justify="right", no_wrap=True)   # "[mm]" is not markup
    for i, q in enumerate(sols[:TABLE_ROWS]):
        table.add_row(str(i + 1), *(f"{v * 1000:.3f}" for v in q[:2]), *(f"{math.degrees(v):.3f}" for v in q[2:]))
    console.print(table)
    if len(sols) > TABLE_ROWS:
        console.print(f"... {len(sols) - TABLE_ROWS} more (use --max N or --json)")


def print_fk(reply: dict) -> None:
    from hybrid_arm.kinematics.rotations import matrix_to_rpy, quat_to_matrix
    x, y, z = (v * 1000 for v in reply["position"])
    rpy = np.degrees(matrix_to_rpy(quat_to_matrix(np.array(reply["orientation"]))))
    print(f"position [mm]: x {x:.3f}  y {y:.3f}  z {z:.3f}")
    print("orientation [x y z w]: " + " ".join(f"{v:.6f}" for v in reply["orientation"]))
    print(f"orientation rpy [deg]: roll {rpy[0]:.3f}  pitch {rpy[1]:.3f}  yaw {rpy[2]:.3f}")
    print(f"within limits: {'yes' if reply['within_limits'] else 'NO'}")


def _remote(args, key_of, request: dict, show) -> int:
    import zenoh

    from armctl.client import query
    conf = session_config_from_args(args)
    endpoints = ", ".join(args.connect or ["tcp/127.0.0.1:7447"])
    try:
        session = zenoh.open(conf)
    except zenoh.ZError:
        print(f"armctl: cannot reach a Zenoh router at {endpoints}; is `armctl up` running?", file=sys.stderr)
        return 2
    with session:
        key = key_of(Keys(args.root))
        try:
            reply = query(session, key, request, args.timeout)
        except ServiceUnavailable:
            print(f"armctl: nothing answered on {key} within {args.timeout:g} s "
                  f"(router {endpoints}); is the kinematics service running?", file=sys.stderr)
            return 2
        except RemoteError as exc:
            print(f"armctl: {key} refused the request: {exc.code}: {exc.message}", file=sys.stderr)
            return 1
    print(json.dumps(reply)) if args.json else show(reply)
    return 0


def main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        if args.command == "up":
            from armctl.up import run_up
            return run_up(args.listen, args.root, args.sim, args.config, record_dir=args.record)
        if args.command == "router":
            from armctl.up import run_router
            return run_router(args.listen, args.config)
        if args.command == "ik":
            return _remote(args, lambda k: k.ik, ik_request(args), print_ik)
        if args.command == "fk":
            return _remote(args, lambda k: k.fk, {"joints": joints_from_human(args.joints)}, print_fk)
        if args.command == "drives":
            from armctl.drives import run_drives
            return run_drives(args)
        if args.command == "move":
            from armctl.motion_cmd import run_move
            return run_move(args)
        if args.command == "cancel":
            from armctl.motion_cmd import run_cancel
            return run_cancel(args)
        if args.command == "mode":
            from armctl.mode_cmd import run_mode
            return run_mode(args)
        if args.command == "status":
            from armctl.status_cmd import run_status
            return run_status(args)
        if args.command == "log":
            from armctl.log_cmd import run_log
            return run_log(args)
        if args.command == "replay":
            from armctl.replay_cmd import run_replay
            return run_replay(args)
        if args.command == "foxglove":
            from armctl.foxglove_cmd import run_foxglove
            return run_foxglove(args)
        if args.command == "health":
            from armctl.health_cmd import run_health
            return run_health(args)
        if args.command == "certs":
            from armctl.certs_cmd import run_certs
            return run_certs(args)
        if args.command == "can":
            from armctl.can_cmd import run_can
            return run_can(args)
        if args.command == "workspace":
            from armctl.workspace_cmd import run_workspace
            return run_workspace(args)
    except ArmError as exc:
        print(f"armctl: {exc}", file=sys.stderr)
        return 2
    return 2


def entry() -> None:
    sys.exit(main(build_parser().parse_args()))


if __name__ == "__main__":
    entry()
