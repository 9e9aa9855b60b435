"""armctl move joint|linear|reorient|duck|reach|hold|stop, and armctl cancel: goals through the
trajectory service (arm/motion/goal), followed on arm/motion/status until they end: the
client library's Goal (hybrid_arm.client), as any program would.

Human units: mm and degrees in, mm and degrees out; `--json` prints the SI reply and the
final status.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from armctl.units import joints_from_human, quat_from_rpy_deg, unit_quat
from common.errors import ArmError
from common.session import add_session_args


def add_parser(sub) -> None:
    move = sub.add_parser("move", help="send a goal to the trajectory service and follow it")
    kinds = move.add_subparsers(dest="goal_type", required=True)

    def goal_parser(name: str, help_text: str):
        p = kinds.add_parser(name, help=help_text)
        add_session_args(p)
        p.add_argument(
            "--speed-scale", type=float, default=1.0, metavar="S", help="0 < S <= 1 (default 1)"
        )
        p.add_argument("--no-wait", action="store_true", help="return once the goal is accepted")
        p.add_argument(
            "--timeout", type=float, default=5.0, metavar="S", help="for replies (default 5 s)"
        )
        p.add_argument("--json", action="store_true")
        return p

    def orientation_args(p, required: bool):
        how = p.add_mutually_exclusive_group(required=required)
        how.add_argument("--quat", type=float, nargs=4, metavar=("X", "Y", "Z", "W"))
        how.add_argument(
            "--rpy", type=float, nargs=3, metavar=("R", "P", "Y"), help="fixed-axis, deg"
        )

    p = goal_parser("joint", "synchronized S-curve in joint space")
    p.add_argument(
        "joints", type=float, nargs=6, metavar="Q", help="slider1 slider2 [mm] joint1..joint4 [deg]"
    )
    p = goal_parser("linear", "straight line of the end point in frame A")
    for axis in "xyz":
        p.add_argument(f"{axis}_mm", type=float)
    orientation_args(p, required=False)
    p = goal_parser("reorient", "turn the orientation about the fixed end point")
    orientation_args(p, required=True)
    p = goal_parser("duck", "split down under a height, travel along the rail, rise back")
    p.add_argument("under_height_mm", type=float)
    p.add_argument("travel_mm", type=float)
    _reach_args(
        goal_parser(
            "reach", "to a target pose by a collision-free route the stack picks (ducks if it must)"
        )
    )
    p = goal_parser(
        "hold", "keep the end pose fixed in the world while the base moves (arm/base/odom)"
    )
    p.add_argument(
        "--duration", type=float, metavar="S", help="cancel after S seconds (default: until Ctrl-C)"
    )
    goal_parser("stop", "jerk-limited stop")
    move.set_defaults(run=run_move)

    cancel = sub.add_parser(
        "cancel", help="cancel the active goal (or GOAL_ID): a jerk-limited stop"
    )
    add_session_args(cancel)
    cancel.add_argument("goal_id", nargs="?")
    cancel.add_argument("--timeout", type=float, default=5.0, metavar="S")
    cancel.set_defaults(run=run_cancel)


def _reach_args(p) -> None:
    for axis in "xyz":
        p.add_argument(f"{axis}_mm", type=float)
    how = p.add_mutually_exclusive_group(required=True)
    how.add_argument("--pitch", type=float, metavar="DEG", help="the paper's form: yaw free")
    how.add_argument("--rpy", type=float, nargs=3, metavar=("R", "P", "Y"), help="fixed-axis, deg")
    how.add_argument("--quat", type=float, nargs=4, metavar=("X", "Y", "Z", "W"))
    p.add_argument("--roll", type=float, metavar="DEG", help="with --pitch (default: free)")
    p.add_argument(
        "--approach", type=float, default=0.0, metavar="MM", help="final straight approach"
    )


def _orientation(args) -> list[float] | None:
    if getattr(args, "quat", None) is not None:
        return unit_quat(args.quat)
    if getattr(args, "rpy", None) is not None:
        return quat_from_rpy_deg(args.rpy)
    return None


def goal_request(args) -> dict:
    """The arm/motion/goal request (SI) for the parsed command line."""
    if not 0 < args.speed_scale <= 1:
        raise ArmError("--speed-scale: expected 0 < S <= 1")
    kind = args.goal_type
    goal: dict = {"type": "hold_pose" if kind == "hold" else kind, "speed_scale": args.speed_scale}
    if kind == "joint":
        goal["joints"] = joints_from_human(args.joints)
    elif kind == "linear":
        goal["position"] = [args.x_mm / 1000, args.y_mm / 1000, args.z_mm / 1000]
        if _orientation(args) is not None:
            goal["orientation"] = _orientation(args)
    elif kind == "reorient":
        goal["orientation"] = _orientation(args)
    elif kind == "duck":
        goal["under_height"], goal["travel"] = args.under_height_mm / 1000, args.travel_mm / 1000
    elif kind == "reach":
        _reach_fields(args, goal)
    return goal


def _reach_fields(args, goal: dict) -> None:
    goal["position"] = [args.x_mm / 1000, args.y_mm / 1000, args.z_mm / 1000]
    if args.roll is not None and args.pitch is None:
        raise ArmError("--roll: goes with --pitch (an orientation holds its own roll)")
    for flag, value, bound in (("--pitch", args.pitch, 90.0), ("--roll", args.roll, 180.0)):
        if value is not None and not abs(value) <= bound:
            raise ArmError(f"{flag}: expected -{bound:g} to {bound:g} deg, got {value:g}")
    if args.pitch is not None:
        goal["pitch"] = math.radians(args.pitch)
        if args.roll is not None:
            goal["roll"] = math.radians(args.roll)
    else:
        goal["orientation"] = _orientation(args)
    if not 0.0 <= args.approach <= 1000.0:
        raise ArmError(f"--approach: expected 0 to 1000 mm, got {args.approach:g}")
    goal["approach"] = args.approach / 1000


def _describe(state) -> str:
    """Joints (a JointState's position, or six values) in mm and degrees."""
    from common.config import JOINT_NAMES

    position = getattr(state, "position", state)
    return ", ".join(
        f"{n} {v * 1000:.2f} mm" if i < 2 else f"{n} {math.degrees(v):.3f} deg"
        for i, (n, v) in enumerate(zip(JOINT_NAMES, position))
    )


def _describe_plan(plan) -> str:
    """A reach goal's plan for a person: the route, the clearance, the solution."""
    near = "no obstacle" if plan.clearance is None else f"clearance {plan.clearance * 1000:.1f} mm"
    route = "ducks under an obstacle (the split)" if plan.ducked else "no duck"
    return f"plan: {route}, {near}, {plan.duration:.2f} s; to {_describe(plan.solution)}"


def run_move(args: argparse.Namespace) -> int:
    from armctl.connect import open_arm
    from hybrid_arm.client import ArmClientError

    goal = goal_request(args)
    with open_arm(args, timeout_s=args.timeout) as arm:
        handle = _submit(arm, goal)
        if not args.json:
            print(
                f"goal {handle.goal_id} accepted ({goal['type']}"
                + (f", {handle.duration:.2f} s" if handle.duration is not None else ", open-ended")
                + ")"
            )
            if getattr(handle, "plan", None) is not None:
                print(_describe_plan(handle.plan))
        if args.no_wait:
            return 0
        final = _follow(handle, args)
        if final is None and handle.lost:
            print(
                f"armctl: the trajectory service went away during goal {handle.goal_id} "
                f"({arm.keys.alive('trajectory')} ended); the motor bridge holds or stops the arm",
                file=sys.stderr,
            )
            return 3
        try:
            state = arm.joints(args.timeout)
        except ArmClientError:
            state = None
    return _print_outcome(args, goal, handle, final, state)


def _submit(arm, goal: dict):
    """The goal's handle once accepted; CommandError when nothing answered (exit 2) or the goal
    was refused or not taken (exit 1)."""
    from armctl.command import CommandError
    from hybrid_arm.client import ArgumentError, GoalRefused, RequestError, Unavailable

    try:
        return arm.submit(goal)
    except Unavailable:
        raise CommandError(
            f"nothing answered on {arm.keys.motion_goal}; is the trajectory service running?"
        ) from None
    except GoalRefused as exc:
        raise CommandError(f"goal refused: {exc.reason}: {exc.message}", 1) from None
    except (RequestError, ArgumentError) as exc:
        code = getattr(exc, "code", "bad_request")
        raise CommandError(f"goal not taken: {code}: {exc.message}", 1) from None


def _print_outcome(args, goal: dict, handle, final, state) -> int:
    """The goal's end (and where the joints are now); exit 0 when it succeeded (a hold: when it
    was cancelled), else 1."""
    if args.json:
        reply = {"goal_id": handle.goal_id, "duration": handle.duration}
        if getattr(handle, "plan", None) is not None:
            reply["plan"] = handle.plan.to_dict()
        print(json.dumps({"goal": reply, "status": final.to_dict() if final else None}))
    else:
        print(
            f"{final.state if final else 'no final status'}"
            + (f": {final.reason}" if final and final.reason else "")
            + (f"; now {_describe(state)}" if state else "")
        )
    return (
        0
        if final is not None
        and (
            final.state == "succeeded"
            or (goal["type"] == "hold_pose" and final.state == "cancelled")
        )
        else 1
    )


def _follow(handle, args):
    """Wait for the goal's end (its duration + 10 s); a hold is cancelled after --duration or on
    Ctrl-C: its final MotionStatus, or None when the trajectory service went away
    (`handle.lost`) or nothing ended it."""
    from hybrid_arm.client import ArmClientError, GoalLost

    timeout = (
        handle.duration + 10.0 if handle.duration is not None else getattr(args, "duration", None)
    )
    try:
        return handle.wait(timeout)
    except GoalLost:
        return None
    except (TimeoutError, KeyboardInterrupt):
        pass
    try:
        handle.cancel()
    except ArmClientError as exc:
        print(f"armctl: cancel: {exc}", file=sys.stderr)
        return None
    try:
        return handle.wait(args.timeout)
    except (TimeoutError, GoalLost):
        return None


def run_cancel(args: argparse.Namespace) -> int:
    from armctl.connect import call

    request = {} if args.goal_id is None else {"goal_id": args.goal_id}
    reply = call(
        args,
        lambda keys: keys.motion_cancel,
        request,
        args.timeout,
        service="trajectory service",
        missing_exit=1,
    )
    print(
        f"goal {reply['goal_id'] or '(none)'}: {reply['state']}"
        + (
            f", stopping in {reply.get('stop_duration', 0):.2f} s"
            if reply["state"] == "cancelled"
            else ""
        )
    )
    return 0
