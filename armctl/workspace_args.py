"""`armctl workspace`'s arguments, apart from its body (armctl/workspace_cmd.py): building the
CLI's parser must not import numpy and the kinematics library."""

from __future__ import annotations

from armctl.command import lazy


def add_parser(sub) -> None:
    ws = sub.add_parser("workspace", help="Monte Carlo workspace, Table II and Fig. 9 views")
    ws.add_argument(
        "--samples",
        type=int,
        default=5_000_000,
        metavar="N",
        help="samples per arm (default 5M, ~40 s)",
    )
    ws.add_argument(
        "--voxel", type=float, default=20.0, metavar="MM", help="voxel edge (default 20 mm)"
    )
    ws.add_argument(
        "--out", default="figures", metavar="DIR", help="where the PNGs go (default figures/)"
    )
    ws.add_argument("--seed", type=int, default=0, help="random seed")
    ws.add_argument("--json", action="store_true")
    ws.set_defaults(run=lazy("armctl.workspace_cmd", "run_workspace"))
