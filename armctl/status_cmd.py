"""armctl status: a live terminal view of the arm.

It shows the mode, drives, joints, tool pose, goal, faults, the bridge and the world (the
obstacle count and the nearest clearance, computed here: armctl/status_world.py).

Callbacks only keep the newest raw payload and its arrival time; decoding happens when a view is
rendered, so the 500 Hz joint state costs next to nothing. A payload that does not decode is
skipped and counted. `--once` waits (up to `--timeout`) for the periodic keys (mode, joints,
tool, bridge stats), prints one snapshot and exits; `--once --json` prints one object keyed by
the key expression below the root (`mode`, `state/joints`, ...), SI values as on the wire, null
for nothing received, plus `age_s`, `bad_payloads` and `world` (the summary: version, obstacle
count, nearest clearance; null with no world).
"""

from __future__ import annotations

import collections
import json
import logging
import math
import sys
import time

from common.config import JOINT_NAMES
from common.errors import MessageError
from common.keys import Keys
from common.messages import (
    BaseOdom,
    Fault,
    JointState,
    ModeState,
    MotionStatus,
    ToolState,
    unpack,
)
from common.session import add_session_args
from common.world_messages import WorldState

log = logging.getLogger("armctl.status")
FAULTS_KEPT = 5
# Published periodically (the world at 1 Hz, by the world service every stack runs).
WAIT_FOR = ("mode", "state/joints", "state/tool", "bridge/stats", "world/state")


def add_parser(sub) -> None:
    status = sub.add_parser(
        "status",
        help="live view: mode, drives, joints, tool pose, goal, faults, bridge stats, world",
    )
    add_session_args(status)
    status.add_argument(
        "--once", action="store_true", help="print one snapshot instead of the live view"
    )
    status.add_argument(
        "--json", action="store_true", help="with --once: the latest SI values as one JSON object"
    )
    status.add_argument(
        "--timeout", type=float, default=3.0, metavar="S", help="--once waits up to S s (default 3)"
    )
    status.set_defaults(run=run_status)


class Slot:
    """The newest payload of one key, decoded lazily (at most once per new sample)."""

    def __init__(self, decode):
        self.decode, self.sample, self.bad = decode, None, 0
        self._from, self.value, self.value_t = None, None, None

    def on_sample(self, sample) -> None:  # the hot path: no decoding here
        self.sample = (sample.payload.to_bytes(), time.monotonic())

    def latest(self):
        sample = self.sample
        if sample is not None and sample is not self._from:
            self._from = sample
            try:
                self.value, self.value_t = self.decode(sample[0]), sample[1]
            except Exception as exc:  # MessageError, or anything a hostile payload provokes
                self.bad += 1
                log.debug("bad payload skipped: %s", exc)
        return self.value


class FaultLog:
    """The last few faults; rare, so decoded on arrival."""

    def __init__(self):
        self.items, self.bad, self.sample, self.value_t = (
            collections.deque(maxlen=FAULTS_KEPT),
            0,
            None,
            None,
        )

    def on_sample(self, sample) -> None:
        try:
            self.items.append(Fault.from_bytes(sample.payload.to_bytes()))
            self.sample = self.value_t = time.monotonic()
        except Exception as exc:
            self.sample, self.bad = time.monotonic(), self.bad + 1
            log.debug("bad fault payload skipped: %s", exc)

    def latest(self):
        return list(self.items) or None


def _stats(payload: bytes) -> dict:
    data = unpack(payload)
    if not isinstance(data, dict):
        raise MessageError("payload", f"expected a map, got {type(data).__name__}")
    return data


class StatusView:
    def __init__(self, session, keys: Keys):
        self.keys = keys
        self.slots = {
            "mode": Slot(ModeState.from_bytes),
            "state/joints": Slot(JointState.from_bytes),
            "state/tool": Slot(ToolState.from_bytes),
            "motion/status": Slot(MotionStatus.from_bytes),
            "fault": FaultLog(),
            "bridge/stats": Slot(_stats),
            "world/state": Slot(WorldState.from_bytes),
            "base/odom": Slot(BaseOdom.from_bytes),
        }
        from armctl.status_world import NearestClearance  # numpy, only when a view is made

        self.nearest = NearestClearance()
        self.subs = [
            session.declare_subscriber(f"{keys.root}/{name}", slot.on_sample)
            for name, slot in self.slots.items()
        ]

    def heard(self, names=None) -> bool:
        return (
            all(self.slots[n].sample is not None for n in names)
            if names
            else any(s.sample is not None for s in self.slots.values())
        )

    def age_s(self, name: str) -> float | None:
        slot = self.slots[name]
        slot.latest()
        t = slot.value_t
        return None if t is None else max(0.0, time.monotonic() - t)

    def snapshot(self) -> dict:
        out: dict = {"root": self.keys.root}
        for name, slot in self.slots.items():
            value = slot.latest()
            out[name] = (
                [f.to_dict() for f in value]
                if name == "fault" and value
                else (value if isinstance(value, dict) or value is None else value.to_dict())
            )
        summary = self.world_summary()
        out["world"] = None if summary is None else summary.to_dict()
        out["age_s"] = {n: self.age_s(n) for n in self.slots}
        out["bad_payloads"] = {n: s.bad for n, s in self.slots.items()}
        return out

    def world_summary(self):
        return self.nearest.summary(
            self.slots["world/state"].latest(),
            self.slots["state/joints"].latest(),
            self.slots["base/odom"].latest(),
        )

    # ------------------------------------------------------------------ rendering
    def _panel(self, name: str, title: str, body_of, empty: str = "no data"):
        from rich.panel import Panel
        from rich.text import Text

        value, age = self.slots[name].latest(), self.age_s(name)
        bad = self.slots[name].bad
        subtitle = ", ".join(
            ([f"{age:.1f} s ago"] if age is not None else [])
            + ([f"{bad} bad payloads skipped"] if bad else [])
        )
        body = Text(empty, style="dim") if value is None else body_of(value)
        return Panel(
            body,
            title=Text(f"{title} ({self.keys.root}/{name})"),
            title_align="left",
            subtitle=Text(subtitle) if subtitle else None,
            subtitle_align="right",
        )

    def render(self):
        from rich.console import Group

        return Group(
            self._panel("mode", "mode", _mode_body),
            self._panel("state/joints", "drives and joints", _joints_body),
            self._panel("state/tool", "tool pose", _tool_body),
            self._panel("motion/status", "goal", _goal_body),
            self._panel("fault", f"last {FAULTS_KEPT} faults", _faults_body),
            self._panel("bridge/stats", "bridge", _stats_body),
            self._panel(
                "world/state",
                "world",
                lambda _: _world_body(self.world_summary()),
                empty="none (no arm/world/state: is the world service running?)",
            ),
        )


# The bodies of the panels, one per key (rich is imported when a view is drawn).
def _mode_body(m: ModeState):
    from rich.text import Text

    in_mode = max(0.0, (time.time_ns() - m.since_ns) / 1e9)
    return Text(
        f"{m.mode} for {in_mode:.1f} s" + (f" ({m.reason})" if m.reason else ""),
        style="bold",
    )


def _joints_body(js: JointState):
    from rich.table import Table
    from rich.text import Text

    table = Table(box=None, pad_edge=False)
    for col in ("joint", "drive state", "position", "velocity"):
        table.add_column(col, justify="left" if col in ("joint", "drive state") else "right")
    for i, n in enumerate(JOINT_NAMES):
        lin = i < 2
        p, v = (
            (js.position[i] * 1e3, js.velocity[i] * 1e3)
            if lin
            else (math.degrees(js.position[i]), math.degrees(js.velocity[i]))
        )
        unit = "mm" if lin else "deg"
        table.add_row(n, Text(js.drive_state[i]), f"{p:.3f} {unit}", f"{v:.3f} {unit}/s")
    return table


def _tool_body(ts: ToolState):
    import numpy as np
    from rich.text import Text

    from hybrid_arm.kinematics.rotations import matrix_to_rpy, quat_to_matrix

    rpy = np.degrees(matrix_to_rpy(quat_to_matrix(np.array(ts.orientation))))
    x, y, z = (v * 1e3 for v in ts.position)
    return Text(
        f"position: x {x:.3f} mm  y {y:.3f} mm  z {z:.3f} mm\n"
        f"orientation [x y z w]: {' '.join(f'{q:.4f}' for q in ts.orientation)}\n"
        f"rpy: roll {rpy[0]:.2f} deg  pitch {rpy[1]:.2f} deg  yaw {rpy[2]:.2f} deg"
    )


def _goal_body(st: MotionStatus):
    from rich.text import Text

    return Text(
        f"{st.goal_id}  {st.type}  {st.state}  {st.progress * 100:.0f} %"
        + (f"  reason: {st.reason}" if st.reason else "")
    )


def _faults_body(items):
    from rich.table import Table
    from rich.text import Text

    table = Table(box=None, pad_edge=False)
    for col in ("time", "source", "code", "severity", "message"):
        table.add_column(col)
    for f in reversed(items):
        table.add_row(
            time.strftime("%H:%M:%S", time.localtime(f.stamp_ns / 1e9)),
            Text(f.source),
            Text(f.code),
            Text(f.severity),
            Text(f.message),
        )
    return table


def _stats_body(d: dict):
    from rich.text import Text

    def num(k, fmt):
        return format(d[k], fmt) if isinstance(d.get(k), (int, float)) else "?"

    return Text(
        f"rate {num('rate_hz', '.1f')} Hz  period p99 {num('period_p99_us', '.0f')} us  "
        f"overruns {num('overruns', 'd')}  bus load {num('bus_load', '.1%')}"
    )


def _world_body(summary):
    from rich.text import Text

    alarm = summary.clearance_m is not None and summary.clearance_m < summary.margin_m
    return Text(summary.text(), style="bold red" if alarm else "")


def _once(view: StatusView, keys: Keys, args) -> int:
    deadline = time.monotonic() + args.timeout
    while time.monotonic() < deadline and not view.heard(WAIT_FOR):
        time.sleep(0.02)
    if not view.heard():
        print(
            f"armctl: nothing arrived under {keys.root}/ (mode, state, motion, fault, "
            f"bridge stats, world) within {args.timeout:g} s; is the stack running?",
            file=sys.stderr,
        )
        return 2
    if args.json:
        print(json.dumps(view.snapshot(), default=str))
    else:
        from rich.console import Console

        Console(width=None if sys.stdout.isatty() else 120).print(view.render())
    return 0


def run_status(args) -> int:
    from armctl.connect import session_for

    keys = Keys(args.root)
    with session_for(args) as session:
        view = StatusView(session, keys)
        if args.once:
            return _once(view, keys, args)
        from rich.live import Live

        try:
            with Live(get_renderable=view.render, refresh_per_second=4):
                while True:
                    time.sleep(0.25)
        except KeyboardInterrupt:
            log.debug("interrupted: closing the live view")
        return 0
