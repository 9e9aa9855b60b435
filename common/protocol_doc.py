"""docs/protocol.md, generated: the keys, who publishes or answers them, their QoS, and a table
per message built from the message dataclasses' validators (the same schemas the recorder
stores), so the reference cannot drift from the code.

    python -m common.protocol_doc --write      # regenerate docs/protocol.md
    python -m common.protocol_doc --check      # exit 1 when it is stale (the tests do this)
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import MISSING, fields
from pathlib import Path

from common import messages as m
from common import world_messages as w
from common.schemas import json_schema

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"

#: (key under the root, kind, who, request or payload message, reply message, QoS)
KEYS = [
    (
        "ik",
        "queryable",
        "kinematics",
        'IKRequest (or `{"poses": [IKRequest, ...]}`, or ours: a batch as byte '
        'arrays `{"arrays": {"position", "orientation" or "pitch" [, "roll"]}, "step", '
        '"max_solutions"}`, '
        "float64 little-endian, services/kinematics/binary.py)",
        'IKReply (or `{"results": [IKReply, ...]}`; for byte arrays `{"solutions": M*6 float64, '
        '"counts": '
        'N uint32, "reasons": [N str]}`)',
        "default",
    ),
    (
        "fk",
        "queryable",
        "kinematics",
        '`{"joints": [6]}` or `{"joints": [[6], ...]}`',
        "FKReply (or lists of it)",
        "default",
    ),
    (
        "state/joints",
        "publication, every control cycle (500 Hz)",
        "motor_bridge",
        "JointState",
        "",
        "default",
    ),
    ("state/tool", "publication, with the joint states", "kinematics", "ToolState", "", "default"),
    (
        "cmd/joints",
        "publication, 500 Hz while a goal streams",
        "trajectory",
        "JointCommand",
        "",
        "priority REAL_TIME, express",
    ),
    (
        "cmd/enable, cmd/disable, cmd/quick_stop, cmd/fault_reset",
        "queryable",
        "motor_bridge",
        "DriveCommand",
        '`{"drive_state": [6 str], "fault": str}`',
        "default",
    ),
    (
        "cmd/home",
        "queryable",
        "motor_bridge",
        "HomeCommand",
        '`{"homed": [str], "position": [6]}`',
        "default",
    ),
    ("motion/goal", "queryable", "trajectory", "MotionGoal", "MotionGoalReply", "default"),
    ("motion/cancel", "queryable", "trajectory", "MotionCancel", "MotionCancelReply", "default"),
    (
        "motion/status",
        "publication, on change and while active",
        "trajectory",
        "MotionStatus",
        "",
        "default",
    ),
    ("mode", "publication, on change and at 1 Hz", "supervisor", "ModeState", "", "default"),
    ("mode/request", "queryable", "supervisor", "ModeRequest", "ModeReply", "default"),
    ("base/odom", "subscription", "(the mobile base)", "BaseOdom", "", "default"),
    ("teleop/jog", "subscription", "(a remote controller)", "TeleopJog", "", "default"),
    ("world", "queryable", "world", "WorldRequest (docs/world.md)", "WorldReply", "default"),
    (
        "world/state",
        "publication, on change and at 1 Hz",
        "world",
        "WorldState",
        "",
        "default",
    ),
    ("fault", "publication", "every service", "Fault", "", "default"),
    (
        "bridge/stats",
        "publication, 1 Hz",
        "motor_bridge",
        "BridgeStats (and more fields, ours)",
        "",
        "default",
    ),
    ("recorder/stats", "publication, 1 Hz", "recorder", "RecorderStats", "", "default"),
    (
        "log/trajectory",
        "publication, per goal and cancel",
        "trajectory",
        "TrajectoryLog",
        "",
        "default",
    ),
    ("log/supervisor", "publication, per request", "supervisor", "SupervisorLog", "", "default"),
    (
        "info",
        "queryable (one reply per service: get with target ALL, no consolidation)",
        "every service",
        "`{}`",
        "ServiceInfo",
        "default",
    ),
    ("alive/<service>", "liveliness token", "every service", "", "", "liveliness"),
    (
        "sim/emcy, sim/heartbeat, sim/freeze_encoder, sim/following_error, sim/bus_off",
        "queryable (with --sim)",
        "motor_bridge",
        '`{"axis": NAME, ...}` (docs/motor_bridge.md)',
        '`{"axis", "state"}`',
        "default",
    ),
]

#: What a field name means wherever it appears (units are in the names or here).
FIELD_NOTES = {
    "stamp_ns": "ns since the Unix epoch (`time.time_ns()` of the sender; for setpoints, when the "
    "arm should be there)",
    "position": "m (frame A) or, for six values, the joints: m, m, rad, rad, rad, rad",
    "velocity": "m/s or rad/s, in joint order",
    "effort": "N or N m, in joint order",
    "orientation": "unit quaternion [x, y, z, w] of the tool frame in frame A",
    "joints": "slider1, slider2 (m), joint1-joint4 (rad)",
    "speed_scale": "scales v, a, j limits by s, s^2, s^3",
    "pitch": "rad, the paper's mode (yaw free)",
    "roll": "rad (with pitch)",
    "step": "m along slider1 between solutions of the pitch family",
    "seed": "joints; solutions sorted nearest first",
    "under_height": "m, z in frame A",
    "travel": "m along the rail",
    "approach": "m, a reach goal's final straight approach along the tool's z axis",
    "plan": "a reach goal's: solution [6], ducked, clearance (m), duration (s)",
    "x": "m, base displacement along the rail in the world",
    "vx": "m/s",
    "drive_state": "CiA 402 state names",
    "fault": "the bridge's latched fault code (omitted when none)",
    "contract": f"the contract version (this document: {m.CONTRACT_VERSION})",
}

ERRORS = {
    "bad_request": "the request is malformed: the message names the field and what was expected",
    "too_large": "the request asks for more work or a bigger reply than the service allows",
    "not_ready": "valid, but the service cannot take it now (mode, drives)",
    "invalid_transition": "a mode request the current mode does not allow; the message names "
    "those it does",
    "busy": "the service is doing something that excludes this request",
    "internal": "a bug: please report it with the service's log",
    "collision": "a goal's path collides (body, obstacle id, time along the path, clearance)",
    "no_path": "no collision-free path to a reach goal",
}

MESSAGES = [
    m.IKRequest,
    m.IKReply,
    m.FKReply,
    m.JointState,
    m.ToolState,
    m.JointCommand,
    m.DriveCommand,
    m.HomeCommand,
    m.MotionGoal,
    m.MotionGoalReply,
    m.MotionCancel,
    m.MotionCancelReply,
    m.MotionStatus,
    m.ModeState,
    m.ModeRequest,
    m.ModeReply,
    m.BaseOdom,
    m.TeleopJog,
    m.Fault,
    m.BridgeStats,
    m.RecorderStats,
    m.TrajectoryLog,
    m.SupervisorLog,
    m.ServiceInfo,
    m.ErrorReply,
    w.WorldRequest,
    w.WorldReply,
    w.WorldState,
    w.BoxObstacle,
    w.CylinderObstacle,
    w.HalfspaceObstacle,
]


def _type(schema: dict) -> str:
    if "anyOf" in schema:
        return " or ".join(_type(s) for s in schema["anyOf"] if s)
    kind = schema.get("type", "any")
    if kind == "array":
        n = schema.get("minItems") if schema.get("minItems") == schema.get("maxItems") else None
        return f"[{n or ''} {_type(schema.get('items', {}))}]".replace("[ ", "[")
    if "enum" in schema:
        return " \\| ".join(f"`{v}`" for v in schema["enum"])
    return kind


def _range(schema: dict) -> str:
    for s in schema.get("anyOf", [schema]):
        parts = []
        if "minimum" in s:
            parts.append(f">= {s['minimum']:g}")
        if "exclusiveMinimum" in s:
            parts.append(f"> {s['exclusiveMinimum']:g}")
        if "maximum" in s:
            parts.append(f"<= {s['maximum']:g}")
        if "maxLength" in s:
            parts.append(f"at most {s['maxLength']} characters")
        if parts:
            return ", ".join(parts)
    return ""


def message_table(cls: type[m.Message]) -> str:
    schema = json_schema(cls)
    doc = " ".join((cls.__doc__ or "").split())
    lines = [f"### {cls.__name__}", ""] + (
        [doc, ""] if doc and not doc.startswith(cls.__name__ + "(") else []
    )
    if not schema["properties"]:
        return "\n".join(lines + ["A map with no fields (unknown keys are ignored).", ""])
    lines += ["| field | type | range | required | meaning |", "|---|---|---|---|---|"]
    defaults = {f.name: f.default for f in fields(cls)}
    for name, prop in schema["properties"].items():
        default = defaults.get(name, MISSING)
        shown = "null" if default is None else repr(default).replace("'", '"').replace("()", "[]")
        required = "yes" if name in schema["required"] else f"no (default `{shown}`)"
        lines.append(
            f"| `{name}` | {_type(prop)} | {_range(prop)} | {required} | "
            f"{FIELD_NOTES.get(name, '')} |"
        )
    return "\n".join(lines + [""])


def _header() -> list[str]:
    return [
        "# The protocol reference",
        "",
        "<!-- generated by `python -m common.protocol_doc --write` from common/messages.py; do not "
        "edit -->",
        "",
        f"Contract version **{m.CONTRACT_VERSION}** (`arm/info` answers it; `hybrid_arm.client` "
        "refuses another).",
        "Every key lives under a root, default `arm` (e.g. `robot7/arm/ik`). Payloads are msgpack "
        "maps with",
        "string keys, Zenoh encoding `application/msgpack`. Unknown keys are ignored; a missing "
        "required key,",
        "a wrong type or shape, a non-finite number or a value out of range is an error naming the "
        "field.",
        "SI units on the wire. Joint order in every array of six: slider1, slider2, joint1, "
        "joint2, joint3, joint4.",
        "",
    ]


def _keys() -> list[str]:
    out = ["## Keys", "", "| key | kind | from | payload / request | reply | QoS |"]
    out.append("|---|---|---|---|---|---|")
    for key, kind, who, payload, reply, qos in KEYS:
        keys = ", ".join(f"`arm/{k.strip()}`" for k in key.split(","))
        out.append(f"| {keys} | {kind} | {who} | {payload} | {reply} | {qos} |")
    return out + [
        "",
        "Everything that moves or enables hardware is under `arm/cmd/**`, `arm/motion/**` or",
        "`arm/mode/request`, so that access control can guard exactly those (docs/deployment.md).",
        "Stamped streams (setpoints, jogs, odometry) are judged on the receiver's clock: a sample "
        "outside",
        "the receiver's documented window is dropped and counted, and a rate-limited "
        "`dropped_inputs`",
        "warning on `arm/fault` names the key.",
        "",
    ]


def _errors() -> list[str]:
    out = [
        "## Errors",
        "",
        "A queryable answers a bad request with `reply_err` carrying ErrorReply "
        '`{"error": CODE, "message": TEXT}`.',
        "A valid request with no answer (an unreachable pose, a refused goal) is a normal reply "
        "with a `reason`.",
        "",
        "| code | meaning |",
        "|---|---|",
    ]
    return out + [f"| `{code}` | {text} |" for code, text in ERRORS.items()]


def render() -> str:
    out = _header() + _keys() + _errors()
    out += ["", "## Messages", ""] + [message_table(cls) for cls in MESSAGES]
    out += [
        "## Command lines",
        "",
        "`armctl` is the one entry point for people (`armctl --help`); connection flags follow "
        "Zenoh's tools:",
        "`--connect ENDPOINT` (default `tcp/127.0.0.1:7447`), `--listen`, `--mode`, `--config "
        "FILE.json5`;",
        "`--json` prints machine-readable output. Each service also runs alone:",
        "`python -m services.<name> --connect ENDPOINT`. Programs use `hybrid_arm.client` "
        "(examples/).",
        "",
    ]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m common.protocol_doc", description=__doc__.splitlines()[0]
    )
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--write", action="store_true", help=f"write {DOC.name}")
    what.add_argument("--check", action="store_true", help="exit 1 when the file is stale")
    args = parser.parse_args(argv)
    text = render()
    if args.write:
        DOC.write_text(text)
        return 0
    if not DOC.exists() or DOC.read_text() != text:
        print(
            f"docs/{DOC.name} is stale: run python -m common.protocol_doc --write", file=sys.stderr
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
