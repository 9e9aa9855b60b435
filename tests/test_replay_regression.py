"""Replay regression: a log recorded from the simulated arm (tests/data/session.mcap; regenerate
with `python -m tests.data.record_logs`) feeds its inputs, in log-time order, to the
trajectory's and the supervisor's pure cores; their outputs must match what the services
published in the recording.

Inputs carry the router's arrival times while the services used their own (a fraction of a
millisecond later), and the stream's ticks are rebuilt from the setpoints' stamps (tick time =
stamp - lead), so the comparison has tolerances, stated below.
"""

from __future__ import annotations

import json
from pathlib import Path

import msgpack
import numpy as np
import pytest

from common.config import arm_model_from_dict
from common.mcaplog import read_log, read_metadata
from common.messages import (
    AliveEvent,
    Fault,
    JointCommand,
    ModeState,
    MotionCancel,
    MotionGoal,
    MotionStatus,
    SupervisorLog,
    TrajectoryLog,
)
from hybrid_arm.kinematics.core import ArmKinematics
from services.supervisor.config import load_supervisor_config
from services.supervisor.machine import ModeMachine, apply_event
from services.trajectory.config import load_trajectory_config
from services.trajectory.executor import Executor

LOG = Path(__file__).resolve().parent / "data" / "session.mcap"
ROOT = "arm"
# The same plans sampled at the same times: only floating-point rounding may differ.
SETPOINT_TOLERANCE = 1e-9  # m and rad
SETPOINT_VELOCITY_TOLERANCE = 1e-6
# Where a stream stops (the tail after a goal settles, a stop on ESTOP) depends on when an input
# arrived: the service saw it later than the router did, so it may stream a few cycles longer.
STREAM_END_RACE_S = 0.05
STREAM_GAP_S = 0.1  # setpoint stamps further apart than this: a stream ended between them
ENABLED = "OPERATION ENABLED"


@pytest.fixture(scope="module")
def messages():
    if not LOG.exists():
        pytest.fail(f"{LOG} is missing: regenerate it with `python -m tests.data.record_logs`")
    return list(read_log(LOG))


def model_of(path: Path):
    return arm_model_from_dict(json.loads(read_metadata(path)["arm_model"]["config_json"]))


def test_the_log_holds_what_the_replays_need(messages):
    topics = {m.topic for m in messages}
    assert {
        f"{ROOT}/{k}"
        for k in (
            "state/joints",
            "cmd/joints",
            "mode",
            "motion/status",
            "log/trajectory",
            "log/supervisor",
        )
    } <= topics
    goals = [
        TrajectoryLog.from_bytes(m.data) for m in messages if m.topic == f"{ROOT}/log/trajectory"
    ]
    assert {g.request.get("type") for g in goals if g.event == "goal"} >= {"joint", "linear"}
    assert any(g.event == "cancel" for g in goals)


def service_time(m, lead_ns: int) -> int:
    """When the trajectory service acted on a message, on its own clock where the log has it:
    the time it took a goal, the tick that made a setpoint (its stamp less the lead). The
    network delivered setpoints in bursts (up to ~160 ms late), so their arrival is no guide."""
    key = m.topic[len(ROOT) + 1 :]
    if key == "log/trajectory":
        return TrajectoryLog.from_bytes(m.data).stamp_ns
    if key == "cmd/joints":
        return JointCommand.from_bytes(m.data).stamp_ns - lead_ns
    return m.log_time_ns


def replay_trajectory(messages, kin, config):
    """The executor driven by the log: inputs at their times, a tick for every recorded setpoint."""
    ex = Executor(kin, config)
    ids: dict[str, str] = {}  # recorded goal id -> replayed goal id
    produced, statuses = [], []
    for _, m in sorted(((service_time(m, ex.lead_ns), m) for m in messages), key=lambda tm: tm[0]):
        key = m.topic[len(ROOT) + 1 :]
        if key == "state/joints":
            ex.on_joint_state_payload(m.data, m.log_time_ns)
        elif key == "mode":
            ex.on_mode(ModeState.from_bytes(m.data), m.log_time_ns)
        elif key == "log/trajectory":
            entry = TrajectoryLog.from_bytes(m.data)
            if entry.event == "goal":
                reply = ex.submit(MotionGoal.from_dict(entry.request), entry.stamp_ns)
                if entry.reply.get("goal_id"):
                    ids[entry.reply["goal_id"]] = reply.goal_id
                first = ex.tick(entry.stamp_ns) if reply.accepted else None
                if first is not None:
                    produced.append(first)
            else:
                request = dict(entry.request)
                if request.get("goal_id"):
                    request["goal_id"] = ids.get(request["goal_id"], request["goal_id"])
                ex.cancel(MotionCancel.from_dict(request), entry.stamp_ns)
        elif key == "cmd/joints":
            recorded = JointCommand.from_bytes(m.data)
            now = recorded.stamp_ns - ex.lead_ns
            if not produced or produced[-1].stamp_ns < recorded.stamp_ns:
                setpoint = ex.tick(now)
                if setpoint is not None:
                    produced.append(setpoint)
        statuses += ex.drain_statuses()
    return produced, statuses, ids


def test_the_trajectory_core_reproduces_the_recorded_setpoints_and_goal_outcomes(messages):
    kin = ArmKinematics(model_of(LOG))
    produced, statuses, ids = replay_trajectory(messages, kin, load_trajectory_config())
    recorded = [
        JointCommand.from_bytes(m.data) for m in messages if m.topic == f"{ROOT}/cmd/joints"
    ]
    by_stamp = {c.stamp_ns: c for c in produced}
    matched = [(r, by_stamp[r.stamp_ns]) for r in recorded if r.stamp_ns in by_stamp]
    assert len(matched) == len(produced), "the replay made setpoints the service did not"
    stamps = np.array([r.stamp_ns for r in recorded]) / 1e9
    ends = stamps[np.append(np.diff(stamps) > STREAM_GAP_S, True)]
    for r in recorded:
        if r.stamp_ns not in by_stamp:
            to_end = ends[ends >= r.stamp_ns / 1e9][0] - r.stamp_ns / 1e9
            assert to_end <= STREAM_END_RACE_S, (
                f"setpoint {r.seq} not reproduced, {to_end * 1e3:.0f} ms before its stream's end"
            )
    assert len(matched) >= 0.98 * len(recorded)
    position_error = max(np.max(np.abs(np.subtract(r.position, p.position))) for r, p in matched)
    velocity_error = max(np.max(np.abs(np.subtract(r.velocity, p.velocity))) for r, p in matched)
    assert position_error <= SETPOINT_TOLERANCE and velocity_error <= SETPOINT_VELOCITY_TOLERANCE
    # Every goal ends the same way (ids mapped), in the same order.
    ends = ("succeeded", "aborted", "cancelled")
    recorded_ends = [
        (ids.get(s.goal_id), s.type, s.state, s.reason)
        for s in (
            MotionStatus.from_bytes(m.data) for m in messages if m.topic == f"{ROOT}/motion/status"
        )
        if s.state in ends
    ]
    replayed_ends = [(s.goal_id, s.type, s.state, s.reason) for s in statuses if s.state in ends]
    assert recorded_ends and replayed_ends == recorded_ends


def replay_supervisor(messages, required: tuple[str, ...]):
    """The mode machine driven by the log, as the supervisor's worker drives it."""
    m = ModeMachine(since_ns=messages[0].log_time_ns)
    all_enabled, summary, pending = None, "", None
    modes = [(m.mode, m.reason)]

    def note():
        if (m.mode, m.reason) != modes[-1]:
            modes.append((m.mode, m.reason))

    for msg in messages:
        key, now = msg.topic[len(ROOT) + 1 :], msg.log_time_ns
        if key.startswith("alive/"):
            event = AliveEvent.from_bytes(msg.data)
            name = key.removeprefix("alive/")
            if name == "supervisor" and not event.alive:
                break  # the stack stopping: what follows, the supervisor never saw
            if name in required:
                apply_event(m, "alive", (name, event.alive), now, all_enabled, summary)
        elif key == "fault":
            f = Fault.from_bytes(msg.data)
            if f.source != "supervisor":
                apply_event(
                    m, "fault", (f.source, f.code, f.message, f.severity), now, all_enabled, summary
                )
        elif key == "state/joints":
            states = msgpack.unpackb(msg.data)["drive_state"]
            enabled = all(s == ENABLED for s in states)
            if enabled != all_enabled:
                all_enabled, summary = enabled, ", ".join(sorted(set(states)))
                apply_event(m, "drives", (enabled, summary), now, all_enabled, summary)
        elif key == "motion/status":
            s = MotionStatus.from_bytes(msg.data)
            apply_event(m, "goal", (s.goal_id, s.type, s.state), now, all_enabled, summary)
        elif key == "log/supervisor":
            entry = SupervisorLog.from_bytes(msg.data)
            if entry.event == "request":
                pending = m.request(entry.request, entry.stamp_ns)
            else:
                assert pending is not None and pending.request == entry.request
                apply_event(
                    m, "finish", (pending, entry.error), entry.stamp_ns, all_enabled, summary
                )
        note()
    return modes


def test_the_mode_machine_reproduces_the_recorded_modes(messages):
    required = load_supervisor_config().required_services
    # The services were alive before the supervisor's token: the log's first AliveEvents.
    replayed = replay_supervisor(messages, required)
    recorded = [
        (s.mode, s.reason)
        for s in (ModeState.from_bytes(m.data) for m in messages if m.topic == f"{ROOT}/mode")
    ]
    changes = [recorded[0]] + [b for a, b in zip(recorded, recorded[1:]) if b != a]
    assert {"READY", "MOVING", "ESTOP", "FAULT", "OFF"} <= {mode for mode, _ in changes}
    # The recording starts after the supervisor's own start-up (its first arm/mode).
    start = replayed.index(changes[0])
    assert replayed[start:] == changes
