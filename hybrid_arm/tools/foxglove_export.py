"""The arm's Foxglove channels, and the export of a recorded log to an MCAP Foxglove can draw.

Foxglove cannot decode the stack's msgpack, so both `armctl foxglove` (live) and
`export_log` (a recorded log) feed decoded messages to `ArmChannels`, which logs Foxglove's
built-in schemas through the foxglove SDK on a Context of its own (a live server and an export
in one process never see each other's messages):

    /tf          foxglove.FrameTransforms   the frame tree of the measured joints (foxglove_scene)
    /scene       foxglove.SceneUpdate       rail, carriages, linkage, serial links, tool, mode label
    /tf_cmd      foxglove.FrameTransforms   the same tree of the commanded joints, frames "cmd/..."
    /scene_cmd   foxglove.SceneUpdate       the commanded pose as a translucent ghost
    /joint_states foxglove.JointStates      names, positions, velocities, efforts
    /joints      JSON (arm.JointState)      every field of arm/state/joints, drive states included
    /tool_pose   foxglove.PoseInFrame       arm/state/tool in frame A (the kinematics service's FK)
    /mode        foxglove.Log               one line per mode change
    /faults      foxglove.Log               every fault
    /world       foxglove.SceneUpdate       the obstacles of arm/world/state (foxglove_world), in
                                            frames A and world; world -> A (arm/base/odom) on /tf

Rates: joint states, setpoints and tool poses come at 500 Hz; transforms, JointStates and tool
poses are thinned to `transform_rate_hz` (50) of log time, which is what a 3D view can show.
The export keeps every joint state in /joints, so plots of a log lose nothing.
"""

from __future__ import annotations

import logging
import os
from collections import Counter
from pathlib import Path

import foxglove
from foxglove.channels import (
    FrameTransformsChannel,
    JointStatesChannel,
    LogChannel,
    PoseInFrameChannel,
    SceneUpdateChannel,
)
from foxglove.messages import JointState as FoxgloveJoint
from foxglove.messages import JointStates, Log, LogLevel, Pose, PoseInFrame, Quaternion, Vector3

from common import messages as msgs
from common.config import JOINT_NAMES, load_arm_model
from common.errors import ArmError
from common.keys import Keys
from common.mcaplog import ReadResult, read_log, read_schemas
from common.schemas import json_schema
from common.world_messages import WorldState
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.tools import foxglove_scene as scene
from hybrid_arm.tools import foxglove_world as world

log = logging.getLogger("armctl.foxglove")

TOPIC_TF, TOPIC_SCENE = "/tf", "/scene"
TOPIC_TF_CMD, TOPIC_SCENE_CMD = "/tf_cmd", "/scene_cmd"
TOPIC_JOINT_STATES, TOPIC_JOINTS, TOPIC_TOOL = "/joint_states", "/joints", "/tool_pose"
TOPIC_MODE, TOPIC_FAULTS, TOPIC_WORLD = "/mode", "/faults", world.TOPIC_WORLD
TOPICS = (
    TOPIC_TF,
    TOPIC_SCENE,
    TOPIC_TF_CMD,
    TOPIC_SCENE_CMD,
    TOPIC_JOINT_STATES,
    TOPIC_JOINTS,
    TOPIC_TOOL,
    TOPIC_MODE,
    TOPIC_FAULTS,
    TOPIC_WORLD,
)

TRANSFORM_RATE_HZ = 50.0
SCENE_PERIOD_NS = 1_000_000_000  # the scene again every second: late joiners and seeks see the arm
GHOST_TIMEOUT_NS = 500_000_000  # no setpoint for this long (the trajectory is idle): no ghost
MCAP_MAGIC = b"\x89MCAP0\r\n"
FAULT_LEVELS = {
    "info": LogLevel.Info,
    "warning": LogLevel.Warning,
    "error": LogLevel.Error,
    "fatal": LogLevel.Fatal,
}


class ExportError(ArmError):
    """A log that cannot be exported (missing, no joint states, several arms); names why."""


class Throttle:
    """True at most once per `period_ns` of the times it is asked about (0: always)."""

    def __init__(self, period_ns: int):
        self.period_ns, self.last = period_ns, None

    def due(self, t_ns: int) -> bool:
        if (
            self.last is None or t_ns - self.last >= self.period_ns or t_ns < self.last
        ):  # < : clock went back
            self.last = t_ns
            return True
        return False


class ArmChannels:
    """The channels above on `context`, fed decoded messages and the time (ns) they count at
    (log time: arrival live, the recorder's log time in an export). Counts what it logged."""

    def __init__(
        self,
        context: foxglove.Context,
        kin: ArmKinematics,
        transform_rate_hz: float = TRANSFORM_RATE_HZ,
    ):
        period = int(1e9 / transform_rate_hz) if transform_rate_hz > 0 else 0
        self.kin = kin
        self.tf = FrameTransformsChannel(TOPIC_TF, context=context)
        self.scene = SceneUpdateChannel(TOPIC_SCENE, context=context)
        self.tf_cmd = FrameTransformsChannel(TOPIC_TF_CMD, context=context)
        self.scene_cmd = SceneUpdateChannel(TOPIC_SCENE_CMD, context=context)
        self.joint_states = JointStatesChannel(TOPIC_JOINT_STATES, context=context)
        self.joints = foxglove.Channel(
            TOPIC_JOINTS,
            schema={**json_schema(msgs.JointState), "title": "arm.JointState"},
            context=context,
        )
        self.tool = PoseInFrameChannel(TOPIC_TOOL, context=context)
        self.mode = LogChannel(TOPIC_MODE, context=context)
        self.faults = LogChannel(TOPIC_FAULTS, context=context)
        self.world = world.WorldChannel(context, self.tf, self._log, period)
        self.counts: Counter[str] = Counter()
        self.skipped: Counter[str] = Counter()
        self._tf_due, self._cmd_due, self._tool_due = (
            Throttle(period),
            Throttle(period),
            Throttle(period),
        )
        self._scene_due = Throttle(SCENE_PERIOD_NS)
        self._bodies = [scene.rail_body(kin.model)] + scene.arm_bodies(kin.model)
        self._ghost = scene.arm_bodies(kin.model, scene.GHOST_PREFIX, ghost=True)
        self._mode: tuple[str, str] | None = None
        self._last_cmd_ns: int | None = None
        self._ghost_shown = False
        self._scene_wanted = True

    def _log(self, channel, topic: str, message, t_ns: int) -> None:
        channel.log(message, log_time=t_ns)
        self.counts[topic] += 1

    # ------------------------------------------------------------------ inputs
    def joint_state(self, js: msgs.JointState, t_ns: int) -> None:
        self._log(self.joints, TOPIC_JOINTS, js.to_dict(), t_ns)
        if not self._tf_due.due(t_ns):
            return
        try:
            links = scene.link_transforms(self.kin, js.position)
        except ValueError as exc:
            self.skipped[TOPIC_TF] += 1
            log.debug("joint state not drawn: %s", exc)
            return
        self._log(self.tf, TOPIC_TF, scene.frame_transforms(links, js.stamp_ns), t_ns)
        joints = [
            FoxgloveJoint(name=n, position=p, velocity=v, effort=e)
            for n, p, v, e in zip(JOINT_NAMES, js.position, js.velocity, js.effort)
        ]
        self._log(
            self.joint_states,
            TOPIC_JOINT_STATES,
            JointStates(timestamp=scene.timestamp(js.stamp_ns), joints=joints),
            t_ns,
        )
        self.tick(t_ns)

    def command(self, cmd: msgs.JointCommand, t_ns: int) -> None:
        self._last_cmd_ns = t_ns
        if not self._cmd_due.due(t_ns):
            return
        try:
            links = scene.link_transforms(self.kin, cmd.position, scene.GHOST_PREFIX)
        except ValueError as exc:
            self.skipped[TOPIC_TF_CMD] += 1
            log.debug("setpoint not drawn: %s", exc)
            return
        self._log(self.tf_cmd, TOPIC_TF_CMD, scene.frame_transforms(links, cmd.stamp_ns), t_ns)
        if not self._ghost_shown:
            self._ghost_shown = True
            self._log(self.scene_cmd, TOPIC_SCENE_CMD, scene.scene_update(self._ghost, t_ns), t_ns)

    def tool_state(self, ts: msgs.ToolState, t_ns: int) -> None:
        if self._tool_due.due(t_ns):
            (x, y, z), (qx, qy, qz, qw) = ts.position, ts.orientation
            pose = Pose(
                position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)
            )
            self._log(
                self.tool,
                TOPIC_TOOL,
                PoseInFrame(
                    timestamp=scene.timestamp(ts.stamp_ns), frame_id=scene.FRAME_A, pose=pose
                ),
                t_ns,
            )

    def mode_state(self, ms: msgs.ModeState, t_ns: int) -> None:
        """Logged when the mode (or its reason) changes; the 1 Hz repeats only refresh the label."""
        if self._mode == (ms.mode, ms.reason):
            return
        self._mode = (ms.mode, ms.reason)
        text = (
            f"{ms.mode}"
            + (f": {ms.reason}" if ms.reason else "")
            + (f" (missing: {', '.join(ms.missing)})" if ms.missing else "")
        )
        level = LogLevel.Error if ms.mode in scene.ALARM_MODES else LogLevel.Info
        self._log(
            self.mode,
            TOPIC_MODE,
            Log(
                timestamp=scene.timestamp(ms.stamp_ns), level=level, message=text, name="supervisor"
            ),
            t_ns,
        )
        self._scene_wanted = True

    def fault(self, f: msgs.Fault, t_ns: int) -> None:
        self._log(
            self.faults,
            TOPIC_FAULTS,
            Log(
                timestamp=scene.timestamp(f.stamp_ns),
                level=FAULT_LEVELS.get(f.severity, LogLevel.Unknown),
                message=f"{f.code}: {f.message}",
                name=f.source,
            ),
            t_ns,
        )

    def request_scene(self) -> None:
        """Send the scene at the next tick (a client just subscribed)."""
        self._scene_wanted = True

    def tick(self, t_ns: int) -> None:
        """Periodic work: the scene once a second (or when wanted), the ghost gone when stale."""
        if self._scene_due.due(t_ns) or self._scene_wanted:
            self._scene_wanted = False
            self._scene_due.last = t_ns
            bodies = self._bodies + (
                [scene.mode_body(self.kin.model, *self._mode)] if self._mode else []
            )
            self._log(self.scene, TOPIC_SCENE, scene.scene_update(bodies, t_ns), t_ns)
            self.world.resend(t_ns)
            if self._ghost_shown:
                self._log(
                    self.scene_cmd, TOPIC_SCENE_CMD, scene.scene_update(self._ghost, t_ns), t_ns
                )
        if (
            self._ghost_shown
            and self._last_cmd_ns is not None
            and t_ns - self._last_cmd_ns > GHOST_TIMEOUT_NS
        ):
            self._ghost_shown = False
            self._log(self.scene_cmd, TOPIC_SCENE_CMD, scene.scene_clear(t_ns), t_ns)


#: Key (below the root) -> (message class, the ArmChannels method it feeds).
INPUTS = {
    "state/joints": (msgs.JointState, ArmChannels.joint_state),
    "cmd/joints": (msgs.JointCommand, ArmChannels.command),
    "state/tool": (msgs.ToolState, ArmChannels.tool_state),
    "mode": (msgs.ModeState, ArmChannels.mode_state),
    "fault": (msgs.Fault, ArmChannels.fault),
    "world/state": (WorldState, lambda channels, ws, t_ns: channels.world.state(ws, t_ns)),
    "base/odom": (msgs.BaseOdom, lambda channels, odom, t_ns: channels.world.odom(odom, t_ns)),
}


# ---------------------------------------------------------------------------- the export
def _recorded_topics(src: Path) -> list[str]:
    """The log's topics: from the summary when the file has one, else a scan of its records."""
    from mcap.reader import make_reader

    try:
        with open(src, "rb") as f:
            summary = make_reader(f).get_summary()
        if summary is not None:
            return [c.topic for c in summary.channels.values()]
    except Exception as exc:  # a killed writer's file, or not an MCAP at all
        log.debug("%s: no summary (%s); scanning", src, exc)
    return list(read_schemas(src))


def _root_of(src: Path, topics: list[str], root: str | None) -> str:
    suffix = "/" + "state/joints"
    roots = sorted({t[: -len(suffix)] for t in topics if t.endswith(suffix)})
    if root is not None:
        root = Keys(root).root
        if root not in roots:
            raise ExportError(
                f"{src}: no joint states under {root}/ (found: {', '.join(roots) or 'none'})"
            )
        return root
    if not roots:
        raise ExportError(
            f"{src}: no joint states (<root>/state/joints) in the log: nothing to draw"
        )
    if len(roots) > 1:
        raise ExportError(
            f"{src}: joint states of several arms ({', '.join(roots)}); export one root at a time"
        )
    return roots[0]


def _checked_paths(src: str, dst: str) -> tuple[Path, Path]:
    """Both paths; ExportError unless `src` is an MCAP file and `dst` another file in a
    directory."""
    src_p, dst_p = Path(src), Path(dst)
    if not src_p.is_file():
        raise ExportError(f"{src}: no such log file")
    if dst_p.exists() and dst_p.resolve() == src_p.resolve():
        raise ExportError(f"{dst}: the output must not be the log being exported")
    with open(src_p, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ExportError(f"{src}: not an MCAP file")
    if not dst_p.parent.is_dir():
        raise ExportError(f"{dst}: directory {dst_p.parent} does not exist")
    return src_p, dst_p


def export_log(
    src: str, dst: str, root: str | None = None, transform_rate_hz: float = TRANSFORM_RATE_HZ
) -> dict:
    """Write `dst`, an MCAP with Foxglove's schemas (module doc), from the recorded log `src`.

    The root is the one arm whose joint states the log holds (or `root`). `dst` is written
    under a temporary name and renamed at the end, so a failed export leaves no partial file;
    an existing `dst` is replaced. Returns a summary: per output topic the messages written,
    what was skipped, whether the source was complete. Raises ExportError for a log it cannot
    export (missing, not MCAP, no joint states, several arms).
    """
    src_p, dst_p = _checked_paths(src, dst)
    root = _root_of(src_p, _recorded_topics(src_p), root)
    handlers = {f"{root}/{key}": value for key, value in INPUTS.items()}
    kin = ArmKinematics(load_arm_model())
    tmp = dst_p.with_name(f".{dst_p.name}.partial")
    context = foxglove.Context()
    writer = foxglove.open_mcap(tmp, allow_overwrite=True, context=context)
    channels = ArmChannels(context, kin, transform_rate_hz)
    result, bad, first_ns, last_ns = ReadResult(), Counter(), None, None
    try:
        for m in read_log(src_p, topics=list(handlers), result=result):
            cls, feed = handlers[m.topic]
            try:
                message = cls.from_bytes(m.data)
            except Exception as exc:  # MessageError, or anything a damaged payload provokes
                bad[m.topic] += 1
                log.debug("%s: bad payload skipped: %s", m.topic, exc)
                continue
            first_ns = m.log_time_ns if first_ns is None else first_ns
            last_ns = m.log_time_ns
            feed(channels, message, m.log_time_ns)
        if channels.counts[TOPIC_JOINTS] == 0:
            raise ExportError(
                f"{src}: no readable joint states under {root}/state/joints: nothing to draw"
            )
        writer.close()
        os.replace(tmp, dst_p)
    except BaseException:
        writer.close()
        tmp.unlink(missing_ok=True)
        raise
    if bad:
        log.warning("%s: %d messages that did not decode were skipped", src, sum(bad.values()))
    return {
        "source": str(src_p),
        "output": str(dst_p),
        "root": root,
        "source_complete": result.complete,
        "messages": {t: channels.counts[t] for t in TOPICS if channels.counts[t]},
        "skipped": {**{f"bad payload {t}": n for t, n in bad.items()}, **channels.skipped},
        "transform_rate_hz": transform_rate_hz,
        "start_ns": first_ns,
        "end_ns": last_ns,
    }
