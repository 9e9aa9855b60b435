"""`armctl sim render`: a PNG of the physics twin at a pose, rendered offscreen (headless)."""

from __future__ import annotations

import argparse

from armctl.model_cmd import add_model_args


def add_parser(sub) -> None:
    sim = sub.add_parser("sim", help="the MuJoCo physics twin")
    ssub = sim.add_subparsers(dest="sim_command", required=True)
    render = ssub.add_parser(
        "render", help="render the twin into a PNG (offscreen, no display needed)"
    )
    render.add_argument(
        "--out",
        default="twin.png",
        metavar="FILE.png",
        help="where the PNG goes (default twin.png)",
    )
    render.add_argument(
        "--joints",
        type=float,
        nargs=6,
        metavar=("S1_M", "S2_M", "J1_RAD", "J2_RAD", "J3_RAD", "J4_RAD"),
        help="the pose: carriages in m, joints in rad (default: the home pose)",
    )
    render.add_argument("--width", type=int, default=640, help="pixels (default 640)")
    render.add_argument("--height", type=int, default=480, help="pixels (default 480)")
    render.add_argument(
        "--camera", default="overview", help="the model's camera (default overview)"
    )
    render.add_argument(
        "--world", metavar="FILE", help="obstacles from a world file (config/world.toml)"
    )
    add_model_args(render)
    render.set_defaults(run=run_render)


def run_render(args: argparse.Namespace) -> int:
    from hybrid_arm.model.render import ensure_headless_gl

    ensure_headless_gl()  # before MuJoCo is imported
    import numpy as np

    from armctl.model_cmd import load_models
    from common.errors import ConfigError
    from hybrid_arm.kinematics.core import ArmKinematics
    from hybrid_arm.model.mjcf import HOME_JOINTS
    from hybrid_arm.model.render import render_png
    from hybrid_arm.model.twin import Twin

    arm, dyn = load_models(args)
    joints = np.array(args.joints if args.joints is not None else HOME_JOINTS)
    if not (np.isfinite(joints).all() and ArmKinematics(arm).within_limits(joints)[0]):
        raise ConfigError("--joints", "not a pose of the arm (joint limits or carriage spacing)")
    for name in ("width", "height"):
        if not 16 <= getattr(args, name) <= 4096:
            raise ConfigError(f"--{name}", "expected 16 to 4096 pixels")
    obstacles = ()
    if args.world:
        from hybrid_arm.model.world import world_obstacles

        obstacles = world_obstacles(args.world)
    twin = Twin(arm, dyn, obstacles, joints=joints)
    if args.camera not in [twin.model.camera(i).name for i in range(twin.model.ncam)]:
        raise ConfigError("--camera", f"no camera {args.camera!r} in the model")
    try:
        size = render_png(twin, args.out, width=args.width, height=args.height, camera=args.camera)
    except OSError as exc:
        raise ConfigError("--out", f"cannot write {args.out}: {exc.strerror}") from exc
    print(f"{args.out} ({size} bytes)")
    return 0
