"""`armctl log plot`: one PNG of a recorded motion: commanded vs measured joints, the end-point
path (FK of the measured joints against FK of the setpoints) and the carriage speeds (the
paper's Fig. 18 (a)). Works on a cut-off log too: it plots what the complete chunks hold."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.config import JOINT_NAMES, load_arm_model
from common.errors import ArmError
from common.mcaplog import ReadResult, read_log, read_schemas
from common.messages import unpack

log = logging.getLogger("hybrid_arm.tools.log_plot")

MAX_POINTS_PER_LINE = 20_000  # more than the pixels of a panel: decimate before drawing
STREAM_GAP_S = 0.1  # setpoints further apart than this: the stream paused between them
SPEED_WINDOW_S = 0.02  # finite differences over 20 ms: 10 samples at 500 Hz, not the encoder noise
PRISMATIC = (True, True, False, False, False, False)


@dataclass
class JointSeries:
    """Samples of one joints channel (JointState or JointCommand fields), in m or rad."""

    stamp_ns: np.ndarray  # (N,) int64
    position: np.ndarray  # (N, 6)
    velocity: np.ndarray  # (N, 6)
    skipped: int = 0  # messages without a usable stamp_ns / position / velocity

    def __len__(self) -> int:
        return len(self.stamp_ns)


@dataclass(frozen=True)
class PlotResult:
    out: Path
    measured: int
    setpoints: int
    complete: bool


def expected_messages(path: Path, topics: list[str]) -> int | None:
    """How many messages of `topics` a complete file holds (from its summary), for the
    progress bar; None for a cut-off file, which has no summary to count from."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # no summary: the writer was killed
        return None
    if summary is None or summary.statistics is None:
        return None
    ids = [cid for cid, ch in summary.channels.items() if ch.topic in topics]
    return sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in ids)


def read_joint_series(path: Path, topics: list[str], result: ReadResult) -> dict[str, JointSeries]:
    """stamp_ns, position and velocity of every message on `topics` (JointState or JointCommand
    fields), with a progress bar on a terminal. Fields are taken from the msgpack maps
    directly: building validated dataclasses costs too much for an hour at 500 Hz."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    rows: dict[str, tuple[list, list, list]] = {t: ([], [], []) for t in topics}
    skipped = dict.fromkeys(topics, 0)
    console = Console(stderr=True)
    with Progress(
        TextColumn("reading {task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    ) as progress:
        task = progress.add_task(path.name, total=expected_messages(path, topics))
        for i, msg in enumerate(read_log(path, topics, result)):
            try:
                d = unpack(msg.data)
                stamp, pos, vel = (
                    int(d["stamp_ns"]),
                    [float(v) for v in d["position"]],
                    [float(v) for v in d["velocity"]],
                )
                if len(pos) != 6 or len(vel) != 6:
                    raise ValueError("not six joints")
            except (ArmError, KeyError, TypeError, ValueError):
                skipped[msg.topic] += 1
                continue
            stamps, positions, velocities = rows[msg.topic]
            stamps.append(stamp)
            positions.append(pos)
            velocities.append(vel)
            if i % 5000 == 0:
                progress.update(task, completed=i)
        progress.update(
            task, completed=sum(len(r[0]) for r in rows.values()) + sum(skipped.values())
        )
    out = {}
    for topic, (stamps, positions, velocities) in rows.items():
        if skipped[topic]:
            log.warning(
                "%s: skipped %d messages without a usable stamp_ns, position or velocity",
                topic,
                skipped[topic],
            )
        out[topic] = JointSeries(
            np.array(stamps, dtype=np.int64),
            np.array(positions, dtype=float).reshape(-1, 6),
            np.array(velocities, dtype=float).reshape(-1, 6),
            skipped[topic],
        )
    return out


def in_stamp_order(series: JointSeries) -> JointSeries:
    """Measured states sorted by their stamps (a cut-off log is in arrival order)."""
    order = np.argsort(series.stamp_ns, kind="stable")
    return JointSeries(
        series.stamp_ns[order], series.position[order], series.velocity[order], series.skipped
    )


def accepted_setpoints(series: JointSeries) -> JointSeries:
    """The setpoints the bridge would have used: in arrival order, it drops one whose stamp is
    not later than the newest it accepted (services/motor_bridge/setpoints.py), so a replan's
    overlapping stamps do not zig-zag the plan."""
    if len(series) == 0:
        return series
    newest_before = np.concatenate(
        [[np.iinfo(np.int64).min], np.maximum.accumulate(series.stamp_ns)[:-1]]
    )
    keep = series.stamp_ns > newest_before
    return JointSeries(
        series.stamp_ns[keep], series.position[keep], series.velocity[keep], series.skipped
    )


def speed_from_positions(
    t_s: np.ndarray, q: np.ndarray, window_s: float = SPEED_WINDOW_S
) -> np.ndarray:
    """Velocity (N, k) by differences across +-window/2 around each sample."""
    n = len(t_s)
    lo = np.clip(np.searchsorted(t_s, t_s - window_s / 2), 0, n - 1)
    hi = np.clip(np.searchsorted(t_s, t_s + window_s / 2, side="right") - 1, 0, n - 1)
    dt = t_s[hi] - t_s[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(dt[:, None] > 0, (q[hi] - q[lo]) / dt[:, None], np.nan)


def broken_at_gaps(t_s: np.ndarray, *series: np.ndarray, gap_s: float = STREAM_GAP_S):
    """The series with a NaN row wherever the stamps jump by more than gap_s, so a line is not
    drawn across a pause in the stream (e.g. from an emergency stop to the next goal)."""
    cut = np.flatnonzero(np.diff(t_s) > gap_s) + 1
    out = [np.insert(t_s.astype(float), cut, np.nan)]
    for y in series:
        out.append(np.insert(np.asarray(y, dtype=float), cut, np.nan, axis=0))
    return out


def _every(n: int) -> slice:
    return slice(None, None, max(1, math.ceil(n / MAX_POINTS_PER_LINE)))


@dataclass(frozen=True)
class _Traces:
    """What the panels draw: measured and commanded joints on one time axis (s from the first),
    each thinned to at most MAX_POINTS_PER_LINE points (sm, sc), and their end points (FK, mm)."""

    meas: Any
    cmd: Any
    tm: np.ndarray
    tc: np.ndarray
    sm: slice
    sc: slice
    pm: np.ndarray
    pc: np.ndarray


def _traces(meas, cmd) -> _Traces:
    from hybrid_arm.kinematics.core import ArmKinematics

    t0 = min(meas.stamp_ns[0], cmd.stamp_ns[0] if len(cmd) else meas.stamp_ns[0])
    kin = ArmKinematics(load_arm_model())
    sm, sc = _every(len(meas)), _every(len(cmd))
    pc = kin.fk(cmd.position[sc])[0] * 1e3 if len(cmd) else np.empty((0, 3))
    return _Traces(
        meas,
        cmd,
        (meas.stamp_ns - t0) * 1e-9,
        (cmd.stamp_ns - t0) * 1e-9,
        sm,
        sc,
        kin.fk(meas.position[sm])[0] * 1e3,
        pc,
    )


def _joint_panels(fig, grid, tr: _Traces) -> None:
    for j, name in enumerate(JOINT_NAMES):
        ax = fig.add_subplot(grid[j // 3, j % 3])
        scale, unit = (1e3, "mm") if PRISMATIC[j] else (180 / math.pi, "deg")
        if len(tr.cmd):
            ax.plot(
                *broken_at_gaps(tr.tc[tr.sc], tr.cmd.position[tr.sc, j] * scale),
                "--",
                lw=1.5,
                color="C1",
                label="commanded",
            )
        ax.plot(
            tr.tm[tr.sm], tr.meas.position[tr.sm, j] * scale, lw=1, color="C0", label="measured"
        )
        ax.set(title=name, xlabel="t [s]", ylabel=f"{name} [{unit}]")
        low, high = ax.get_ylim()
        if high - low < 1.0:  # a joint that did not move: no axis of 1e-15 noise
            middle = round((low + high) / 2, 3)
            ax.set_ylim(middle - 1.0, middle + 1.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)


def _path_panels(fig, grid, tr: _Traces) -> None:
    pm, pc = tr.pm, tr.pc
    for col, (h, v, view) in enumerate(((0, 2, "x-z"), (0, 1, "x-y"))):
        ax = fig.add_subplot(grid[2, col])
        if len(pc):
            _, ph, pv = broken_at_gaps(tr.tc[tr.sc], pc[:, h], pc[:, v])
            ax.plot(ph, pv, "--", lw=2, color="C1", alpha=0.8, label="plan (FK of setpoints)")
        ax.plot(pm[:, h], pm[:, v], lw=1, color="C0", label="measured (FK of joints)")
        ax.plot(pm[:1, h], pm[:1, v], "o", color="C0", label="start")
        ax.set(
            title=f"end point, {view} view (frame A)",
            xlabel=f"{'xyz'[h]} [mm]",
            ylabel=f"{'xyz'[v]} [mm]",
        )
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)


def _speed_panel(fig, grid, tr: _Traces) -> None:
    ax = fig.add_subplot(grid[2, 2])
    v_meas = speed_from_positions(tr.tm, tr.meas.position[:, :2]) * 1e3
    for j, color in ((0, "C0"), (1, "C3")):
        if len(tr.cmd):
            ax.plot(
                *broken_at_gaps(tr.tc[tr.sc], tr.cmd.velocity[tr.sc, j] * 1e3),
                "--",
                lw=1.5,
                color=color,
                label=f"{JOINT_NAMES[j]} commanded",
            )
        ax.plot(
            tr.tm[tr.sm],
            v_meas[tr.sm, j],
            lw=1,
            color=color,
            alpha=0.8,
            label=f"{JOINT_NAMES[j]} measured",
        )
    ax.set(title="carriage speeds", xlabel="t [s]", ylabel="speed [mm/s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def plot_log(path: Path, out: Path, root: str) -> PlotResult:
    measured_key, setpoint_key = f"{root}/state/joints", f"{root}/cmd/joints"
    result = ReadResult()
    series = read_joint_series(path, [measured_key, setpoint_key], result)
    meas, cmd = in_stamp_order(series[measured_key]), accepted_setpoints(series[setpoint_key])
    if len(meas) < 2:
        channels = ", ".join(sorted(read_schemas(path))) or "none"
        raise ArmError(
            f"{path}: missing {measured_key} (the measured joints): {len(meas)} usable messages, "
            f"need 2 or more; the log's channels: {channels} (another root? pass --root)"
        )
    if len(cmd) == 0:
        log.warning(
            "%s: no %s messages (setpoints): plotting the measured joints only", path, setpoint_key
        )
    # Imported only now: a log that cannot be plotted fails without paying for matplotlib.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    traces = _traces(meas, cmd)
    # Fixed margins: a constrained layout would double the drawing time.
    fig = Figure(figsize=(16, 13))
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(
        3, 3, left=0.06, right=0.98, bottom=0.05, top=0.94, wspace=0.25, hspace=0.32
    )
    _joint_panels(fig, grid, traces)
    _path_panels(fig, grid, traces)
    _speed_panel(fig, grid, traces)
    span = (meas.stamp_ns[-1] - meas.stamp_ns[0]) * 1e-9
    note = (
        ""
        if result.complete
        else "  CUT OFF: the complete chunks only (`armctl log recover` fixes the file)"
    )
    fig.suptitle(
        f"{path.name}: {span:.2f} s, {len(meas)} measured states, {len(cmd)} setpoints{note}"
    )
    try:
        fig.savefig(out, dpi=100)
    except OSError as exc:
        raise ArmError(f"{out}: cannot write: {exc.strerror}") from exc
    return PlotResult(out, len(meas), len(cmd), result.complete)
