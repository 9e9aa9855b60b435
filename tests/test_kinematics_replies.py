"""arm/ik and arm/fk replies have the shape of IKReply and FKReply (common/messages.py), the one
definition: every reply the handlers make, single or batch, parses and validates as those.
Pure: the handlers, no network."""

import math

import msgpack
import pytest

from common.config import load_arm_model
from common.messages import FKReply, IKReply, JointState, pack
from services.kinematics.handlers import KinematicsHandlers

MODEL = load_arm_model()
HANDLERS = KinematicsHandlers(MODEL)
HOME = [0.4, 0.6, 0.0, 0.0, math.pi / 2, 0.0]


def fk_pose() -> FKReply:
    return FKReply.from_bytes(HANDLERS.fk(pack({"joints": HOME})))


def test_single_fk_is_an_fk_reply():
    pose = fk_pose()
    assert pose.within_limits is True and len(pose.position) == 3 and len(pose.orientation) == 4


def test_batch_fk_is_fk_reply_fields_as_lists():
    out = msgpack.unpackb(HANDLERS.fk(pack({"joints": [HOME, HOME]})))
    assert set(out) == {"position", "orientation", "within_limits"}
    for i in range(2):
        FKReply.from_dict({k: v[i] for k, v in out.items()})


@pytest.mark.parametrize(
    "request_of",
    [
        lambda p: {
            "position": list(p.position),
            "orientation": list(p.orientation),
        },  # the scalar path
        lambda p: {"position": list(p.position), "orientation": list(p.orientation), "step": 0.01},
        lambda p: {"position": list(p.position), "pitch": 0.0},  # the paper's mode
    ],
)
def test_single_ik_is_an_ik_reply(request_of):
    reply = IKReply.from_bytes(HANDLERS.ik(pack(request_of(fk_pose()))))
    assert reply.solutions and reply.reason == ""


def test_each_batch_result_is_an_ik_reply():
    pose = fk_pose()
    poses = [
        {"position": list(pose.position), "orientation": list(pose.orientation)},
        {"position": [5.0, 0.0, 0.0], "pitch": 0.0},
    ]  # out of reach
    results = msgpack.unpackb(HANDLERS.ik(pack({"poses": poses})))["results"]
    replies = [IKReply.from_dict(r) for r in results]
    assert replies[0].solutions and not replies[1].solutions and replies[1].reason


def test_the_tool_state_is_a_tool_state():
    state = JointState(
        stamp_ns=5,
        cycle=1,
        position=HOME,
        velocity=[0.0] * 6,
        effort=[0.0] * 6,
        drive_state=["OPERATION ENABLED"] * 6,
    )
    from common.messages import ToolState

    tool = ToolState.from_bytes(HANDLERS.tool_state(state.to_bytes()))
    assert tool.stamp_ns == 5 and tool.position == fk_pose().position


def test_pack_trusted_checks_the_field_names():
    assert msgpack.unpackb(IKReply.pack_trusted(solutions=[], reason="x")) == {
        "solutions": [],
        "reason": "x",
    }
    with pytest.raises(TypeError, match="IKReply"):
        IKReply.pack_trusted(solutions=[], why="x")
    with pytest.raises(TypeError, match="required"):
        FKReply.pack_trusted(position=[0.0] * 3)
