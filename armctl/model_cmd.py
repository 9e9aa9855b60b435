"""`armctl model export --mjcf FILE | --urdf FILE`: the arm's model for MuJoCo, Foxglove, RViz,
generated from the arm model TOML (geometry and `[dynamics]`). The parser imports nothing heavy;
the body imports MuJoCo when it runs."""

from __future__ import annotations

import argparse
import logging

log = logging.getLogger("armctl.model")


def add_parser(sub) -> None:
    model = sub.add_parser(
        "model", help="the arm's model (MJCF for MuJoCo, URDF for Foxglove and RViz)"
    )
    msub = model.add_subparsers(dest="model_command", required=True)
    export = msub.add_parser("export", help="write the arm's MJCF or URDF")
    which = export.add_mutually_exclusive_group(required=True)
    which.add_argument("--mjcf", metavar="FILE", help="MuJoCo's MJCF (loads in MuJoCo's viewer)")
    which.add_argument(
        "--urdf", metavar="FILE", help="URDF (the linkage's loop left open, see the file)"
    )
    add_model_args(export)
    export.set_defaults(run=run_export)


def add_model_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--arm-model",
        metavar="FILE",
        help="arm model TOML over the packaged one (default: $ARM_MODEL_CONFIG)",
    )
    parser.add_argument(
        "--payload", type=float, metavar="KG", help="payload mass (default: [dynamics].payload_kg)"
    )


def load_models(args: argparse.Namespace):
    """(arm model, dynamics) from the packaged TOML, the overlay and --payload; validated."""
    from common.config import load_arm_model
    from common.errors import ConfigError
    from hybrid_arm.model.dynamics import check_dynamics, load_dynamics

    arm = load_arm_model(args.arm_model)
    dyn = load_dynamics(arm, args.arm_model)
    if args.payload is not None:
        if not args.payload >= 0 or args.payload == float("inf"):
            raise ConfigError("--payload", f"expected a finite mass >= 0 kg, got {args.payload!r}")
        dyn = dyn.with_payload(args.payload)
        check_dynamics(arm, dyn)
    return arm, dyn


def _write(path: str, text: str, option: str) -> None:
    from common.errors import ConfigError

    try:
        with open(path, "w") as f:
            f.write(text)
    except OSError as exc:
        raise ConfigError(option, f"cannot write {path}: {exc.strerror}") from exc


def run_export(args: argparse.Namespace) -> int:
    from hybrid_arm.model.mjcf import build_mjcf, compile_model

    arm, dyn = load_models(args)
    mjcf = build_mjcf(arm, dyn)
    model = compile_model(mjcf)  # a model MuJoCo refuses is never written
    if args.mjcf:
        _write(args.mjcf, mjcf.xml, "--mjcf")
        print(args.mjcf)
    else:
        from hybrid_arm.model.urdf import build_urdf

        _write(args.urdf, build_urdf(model, arm, dyn), "--urdf")
        print(args.urdf)
    return 0
