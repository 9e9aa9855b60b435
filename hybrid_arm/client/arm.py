"""`Arm`: the stack as one object for a program on another host.

    with Arm.connect("tcp/192.168.1.10:7447") as arm:
        arm.enable(); arm.home()
        goal = arm.move_linear([0.58, 0.2, 0.4])        # blocks until it ends (asynchronous=False)
        print(goal.status.state, arm.joints().position)

Every argument is checked here, with the services' own message classes and field names, before
anything is sent. Refusals raise the contract's error as an exception (errors.py); nothing ever
waits past its timeout.
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
import zenoh

from common.errors import MessageError
from common.keys import Keys
from common.messages import (
    CONTRACT_VERSION,
    ENCODING,
    BaseOdom,
    Fault,
    FKReply,
    IKRequest,
    JointState,
    MotionStatus,
    ServiceInfo,
    TeleopJog,
    ToolState,
)
from common.session import DEFAULT_CONNECT, session_config
from hybrid_arm.client import errors
from hybrid_arm.client.batch import ik_batch_request, ik_batch_results
from hybrid_arm.client.goal import Goal
from hybrid_arm.client.modes import HOMING_TIMEOUT_S, Modes
from hybrid_arm.client.motion import Motions
from hybrid_arm.client.query import DEFAULT_TIMEOUT_S, query
from hybrid_arm.client.streams import Stream
from hybrid_arm.client.types import IKResult, Jogger, Joints, Pose, _argument, _floats

__all__ = ["Arm", "DEFAULT_TIMEOUT_S", "HOMING_TIMEOUT_S", "query"]


class Arm(Modes, Motions):
    """A connection to one arm's stack (keys under `root`).

    Thread-safe; close it (or use `with`). The mode requests are in modes.py, the motion goals
    in motion.py.
    """

    def __init__(
        self,
        session: zenoh.Session,
        root: str = "arm",
        timeout_s: float = DEFAULT_TIMEOUT_S,
        owns_session: bool = False,
    ):
        self.session, self.keys, self.timeout_s = session, Keys(root), timeout_s
        self._owns_session = owns_session
        self._closed = False
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[bytes, float]] = {}  # key -> (payload, monotonic received)
        self._changed = threading.Condition()
        self._goals: dict[str, Goal] = {}
        # Statuses that came before their goal's reply.
        self._early: deque[MotionStatus] = deque(maxlen=256)
        self.alive: set[str] = set()
        self._subs = [
            session.declare_subscriber(key, self._keep(key))
            for key in (self.keys.state_joints, self.keys.state_tool, self.keys.mode)
        ]
        self._subs.append(session.declare_subscriber(self.keys.motion_status, self._on_status))
        self._subs.append(
            session.liveliness().declare_subscriber(
                self.keys.alive("*"), self._on_alive, history=True
            )
        )

    # ---------------------------------------------------------------- life
    @classmethod
    def connect(
        cls,
        endpoint: str | None = None,
        *,
        config: str | os.PathLike | None = None,
        root: str = "arm",
        timeout_s: float = DEFAULT_TIMEOUT_S,
        check_version: bool = True,
    ) -> Arm:
        """Open a client session to the router at `endpoint` (default tcp/127.0.0.1:7447) or as a
        Zenoh config file says, and check that the stack speaks this client's contract."""
        connect = [endpoint] if endpoint else (None if config else [DEFAULT_CONNECT])
        conf = session_config(connect, mode="client", config_file=str(config) if config else None)
        return cls.open(
            conf,
            root=root,
            timeout_s=timeout_s,
            check_version=check_version,
            where=endpoint or str(config),
        )

    @classmethod
    def open(
        cls,
        conf: zenoh.Config,
        *,
        root: str = "arm",
        timeout_s: float = DEFAULT_TIMEOUT_S,
        check_version: bool = True,
        where: str = "the configured endpoints",
    ) -> Arm:
        """`connect` with a whole zenoh.Config.

        E.g. one from common.session.session_config_from_args.
        """
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:
            raise errors.Disconnected(f"cannot reach a router at {where}: {exc}") from None
        arm = cls(session, root, timeout_s, owns_session=True)
        if check_version:
            try:
                arm.check_version()
            except BaseException:
                arm.close()
                raise
        return arm

    def check_version(self) -> list[ServiceInfo]:
        infos = self.info()
        if not infos:
            raise errors.Unavailable(
                f"no service answered {self.keys.info} within {self.timeout_s:g} s"
            )
        wrong = [i for i in infos if i.contract != CONTRACT_VERSION]
        if wrong:
            raise errors.IncompatibleStack(
                f"this client speaks contract {CONTRACT_VERSION}; "
                + ", ".join(f"{i.service} {i.version} speaks {i.contract}" for i in wrong)
            )
        return infos

    def info(self) -> list[ServiceInfo]:
        """One ServiceInfo per running service."""
        self._check_open()
        # One reply per service, all on the same key.
        replies = self.session.get(
            self.keys.info,
            target=zenoh.QueryTarget.ALL,
            timeout=self.timeout_s,
            consolidation=zenoh.ConsolidationMode.NONE,
        )
        out = []
        for reply in replies:
            if reply.ok is not None:
                try:
                    out.append(ServiceInfo.from_bytes(reply.ok.payload.to_bytes()))
                except MessageError:
                    continue
        return sorted(out, key=lambda i: i.service)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for sub in self._subs:
            sub.undeclare()
        for goal in list(self._goals.values()):
            goal._lose("the client was closed")
        if self._owns_session:
            self.session.close()

    def __enter__(self) -> Arm:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise errors.ClientClosed("this Arm was closed")

    @property
    def connected(self) -> bool:
        """Whether the session has a router now (it reconnects by itself)."""
        return not self._closed and bool(list(self.session.info.routers_zid()))

    # ---------------------------------------------------------------- queries
    def _query(self, key: str, request: Any, timeout_s: float | None = None) -> Any:
        self._check_open()
        try:  # no router: the get finds no queryable and ends at once, so no check before it
            return query(
                self.session, key, request, self.timeout_s if timeout_s is None else timeout_s
            )
        except errors.Unavailable:
            if not self.connected:
                raise errors.Disconnected(
                    f"no router: {key} cannot be reached (the session keeps trying)"
                ) from None
            raise

    def ik(
        self,
        position: Sequence[float],
        orientation: Sequence[float] | None = None,
        *,
        pitch: float | None = None,
        roll: float | None = None,
        seed: Sequence[float] | None = None,
        max_solutions: int | None = None,
        step: float | None = None,
    ) -> IKResult:
        """Every IK solution of one pose (full `orientation`, or the paper's `pitch` [+ `roll`])."""
        request = _argument(
            lambda: IKRequest(
                position=_floats(position, "position", (3,)).tolist(),
                orientation=None
                if orientation is None
                else _floats(orientation, "orientation", (4,)).tolist(),
                pitch=pitch,
                roll=roll,
                step=step,
                max_solutions=max_solutions,
                seed=None if seed is None else _floats(seed, "seed", (6,)).tolist(),
            )
        )
        reply = self._query(self.keys.ik, request.to_dict())
        return IKResult(
            np.asarray(reply["solutions"], dtype=float).reshape(-1, 6), str(reply.get("reason", ""))
        )

    def ik_batch(
        self,
        positions,
        orientations=None,
        *,
        pitch=None,
        roll=None,
        max_solutions: int | None = None,
        step: float | None = None,
    ) -> list[IKResult]:
        """IK of many poses in one request: `positions` (n, 3) with `orientations` (n, 4), or with
        `pitch` (a number or n numbers; `roll` likewise)."""
        request = ik_batch_request(positions, orientations, pitch, roll, max_solutions, step)
        return ik_batch_results(self._query(self.keys.ik, request))

    def fk(self, joints) -> Pose | list[Pose]:
        """The tool pose of `joints` (6,), or of each row of (n, 6)."""
        q = _floats(joints, "joints", (6,))
        reply = self._query(self.keys.fk, {"joints": q.tolist()})
        if q.ndim == 1:
            r = FKReply.from_dict(reply)
            return Pose(np.array(r.position), np.array(r.orientation), r.within_limits)
        return [
            Pose(np.array(p), np.array(o), bool(w))
            for p, o, w in zip(reply["position"], reply["orientation"], reply["within_limits"])
        ]

    def sim(self, name: str, axis: str, **fields) -> dict:
        """A simulated drive's fault injection (`armctl up --sim` only; docs/motor_bridge.md):
        `sim("emcy", axis="joint3", code=0x2310)`, `sim("heartbeat", axis=..., lost=True)`, ..."""
        return self._query(self.keys.sim(name), {"axis": axis, **fields})

    # ---------------------------------------------------------------- state
    def joints(self, timeout_s: float | None = None) -> Joints:
        """The latest arm/state/joints (waits for the first up to the timeout)."""
        payload, received = self._wait_latest(self.keys.state_joints, timeout_s)
        s = JointState.from_bytes(payload)
        return Joints(
            np.array(s.position),
            np.array(s.velocity),
            np.array(s.effort),
            s.drive_state,
            s.stamp_ns,
            time.monotonic() - received,
            s.fault,
        )

    def tool(self, timeout_s: float | None = None) -> Pose:
        payload, _ = self._wait_latest(self.keys.state_tool, timeout_s)
        s = ToolState.from_bytes(payload)
        return Pose(np.array(s.position), np.array(s.orientation))

    def stream_joints(self, maxsize: int = 1000) -> Stream[JointState]:
        return self._stream(self.keys.state_joints, JointState.from_bytes, maxsize)

    def stream_tool(self, maxsize: int = 1000) -> Stream[ToolState]:
        return self._stream(self.keys.state_tool, ToolState.from_bytes, maxsize)

    def faults(self, maxsize: int = 1000) -> Stream[Fault]:
        return self._stream(self.keys.fault, Fault.from_bytes, maxsize)

    def _stream(self, key: str, decode, maxsize: int) -> Stream:
        self._check_open()
        stream = Stream(decode, maxsize)
        sub = self.session.declare_subscriber(
            key, lambda sample: stream._push(sample.payload.to_bytes())
        )
        stream._undeclare = sub.undeclare
        return stream

    # ---------------------------------------------------------------- publications
    def jog(self, velocity, frame: str = "joint") -> None:
        """One teleop jog (TELEOP mode); silence past the deadman stops it. See `jogging()`."""
        self._check_open()
        msg = _argument(
            lambda: TeleopJog(
                stamp_ns=time.time_ns(),
                frame=frame,
                velocity=_floats(velocity, "velocity", (6,)).tolist(),
            )
        )
        self.session.put(self.keys.teleop_jog, msg.to_bytes(), encoding=ENCODING)

    def jogging(self, frame: str = "joint") -> Jogger:
        """A context whose `.velocity` is re-sent every 50 ms (the deadman refresh) until exit,
        which sends zero velocity."""
        return Jogger(self, frame)

    def base_odom(self, x: float, vx: float, stamp_ns: int | None = None) -> None:
        """Publish the mobile base's displacement and speed along the rail (for hold_pose)."""
        self._check_open()
        msg = _argument(
            lambda: BaseOdom(stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns, x=x, vx=vx)
        )
        self.session.put(self.keys.base_odom, msg.to_bytes(), encoding=ENCODING)

    # ---------------------------------------------------------------- receiving
    def _keep(self, key: str):
        def on_sample(sample: zenoh.Sample) -> None:
            with self._changed:
                self._latest[key] = (sample.payload.to_bytes(), time.monotonic())
                self._changed.notify_all()

        return on_sample

    def _wait_latest(self, key: str, timeout_s: float | None) -> tuple[bytes, float]:
        self._check_open()
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while key not in self._latest:
                left = deadline - time.monotonic()
                if left <= 0:
                    if not self.connected:
                        raise errors.Disconnected(f"no router: nothing on {key}")
                    raise errors.Unavailable(f"nothing published on {key} within {timeout_s:g} s")
                self._changed.wait(left)
            return self._latest[key]

    def _on_alive(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
                return
            self.alive.discard(name)
            goals = list(self._goals.values()) if name == "trajectory" else []
        for goal in goals:
            goal._lose("the trajectory service went away (or the router did) while the goal ran")
