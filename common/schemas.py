"""Which message each key carries, and its JSON Schema, generated from the message dataclasses.

The recorder names an MCAP channel's schema after the message type and stores this schema
(encoding `jsonschema`); the messages themselves stay msgpack. A key with no known type is
recorded under the schema `unknown` (any msgpack value).
"""

from __future__ import annotations

from dataclasses import MISSING, fields

from common import messages as m
from common import world_messages as w

UNKNOWN = "unknown"

#: The published keys of the contract (and ours), relative to the root.
MESSAGE_BY_KEY: dict[str, type[m.Message]] = {
    "state/joints": m.JointState,
    "state/tool": m.ToolState,
    "cmd/joints": m.JointCommand,
    "motion/status": m.MotionStatus,
    "mode": m.ModeState,
    "base/odom": m.BaseOdom,
    "teleop/jog": m.TeleopJog,
    "fault": m.Fault,
    "bridge/stats": m.BridgeStats,
    "recorder/stats": m.RecorderStats,
    "log/trajectory": m.TrajectoryLog,
    "log/supervisor": m.SupervisorLog,
    "world/state": w.WorldState,
}
MESSAGE_TYPES: dict[str, type[m.Message]] = {
    cls.__name__: cls for cls in (*MESSAGE_BY_KEY.values(), m.AliveEvent)
}


def json_schema(cls: type[m.Message]) -> dict:
    """The JSON Schema of a message dataclass: its fields' validators' schemas. Unknown keys
    are allowed, as the contract says."""
    properties, required = {}, []
    for f in fields(cls):
        properties[f.name] = dict(getattr(f.metadata.get("check"), "schema", {}))
        if f.default is MISSING and f.default_factory is MISSING:
            required.append(f.name)
    return {"title": cls.__name__, "type": "object", "properties": properties, "required": required}


def message_type(key: str, root: str) -> str:
    """The schema name for a key under `root`: a message type, `AliveEvent` or `unknown`."""
    suffix = key[len(root) + 1 :] if key.startswith(root + "/") else None
    if suffix is None:
        return UNKNOWN
    if suffix.startswith("alive/"):
        return m.AliveEvent.__name__
    cls = MESSAGE_BY_KEY.get(suffix)
    return cls.__name__ if cls is not None else UNKNOWN


def schema_for(name: str) -> dict:
    cls = MESSAGE_TYPES.get(name)
    return json_schema(cls) if cls is not None else {"title": UNKNOWN}
