"""`armctl fk Q1..Q6`: forward kinematics through arm/fk (mm, degrees in; the tool pose out, or
`--json` the SI reply)."""

from __future__ import annotations

import argparse
import json

from armctl.units import joints_from_human
from common.session import add_session_args


def add_parser(sub) -> None:
    fk = sub.add_parser("fk", help="forward kinematics through arm/fk (mm, degrees)")
    add_session_args(fk)
    fk.add_argument(
        "joints",
        type=float,
        nargs=6,
        metavar="Q",
        help="slider1 slider2 [mm] joint1 joint2 joint3 joint4 [deg]",
    )
    fk.add_argument("--json", action="store_true")
    fk.add_argument("--timeout", type=float, default=5.0, metavar="S")
    fk.set_defaults(run=run)


def print_fk(reply: dict) -> None:
    import numpy as np

    from hybrid_arm.kinematics.rotations import matrix_to_rpy, quat_to_matrix

    x, y, z = (v * 1000 for v in reply["position"])
    rpy = np.degrees(matrix_to_rpy(quat_to_matrix(np.array(reply["orientation"]))))
    print(f"position [mm]: x {x:.3f}  y {y:.3f}  z {z:.3f}")
    print("orientation [x y z w]: " + " ".join(f"{v:.6f}" for v in reply["orientation"]))
    print(f"orientation rpy [deg]: roll {rpy[0]:.3f}  pitch {rpy[1]:.3f}  yaw {rpy[2]:.3f}")
    print(f"within limits: {'yes' if reply['within_limits'] else 'NO'}")


def run(args: argparse.Namespace) -> int:
    from armctl.connect import call

    reply = call(
        args,
        lambda keys: keys.fk,
        {"joints": joints_from_human(args.joints)},
        args.timeout,
        service="kinematics service",
    )
    print(json.dumps(reply)) if args.json else print_fk(reply)
    return 0
