"""The figures: tracking path and speeds, hold_pose error (docs/figures/)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from bench.trajectory.harness import (
    BASE_SPEED_M_S,
    FIGURE_NOTE,
    FIGURES,
    PAPER_RMSE_MM,
    ROOT,
    TRANSIENT_S,
    A,
    B,
)
from bench.trajectory.series import joint_speed

log = logging.getLogger(__name__)


def _span(
    commanded: np.ndarray, measured: np.ndarray, lo: float = 0.0, hi: float = 0.0
) -> tuple[float, float]:
    """y limits that show the commanded curve and the bulk (1-99 %) of the measured one, not the
    drives' velocity spikes (those run off the top: the legend says so)."""
    both = np.concatenate(
        [commanded.ravel(), np.percentile(measured, [1, 99]) if measured.size else []]
    )
    lo, hi = min(lo, float(both.min())), max(hi, float(both.max()))
    margin = 0.15 * (hi - lo) or 1.0
    return lo - margin, hi + margin


def _note(fig) -> None:
    if FIGURE_NOTE:
        fig.suptitle(FIGURE_NOTE, fontsize=9, color="0.3")
    fig.tight_layout()


def _shown(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def _joint1_note(ax, s: dict) -> None:
    span = np.degrees(np.ptp(s["cmd"]["q"][:, 2]))
    if span < 0.1:
        ax.text(
            0.5,
            0.5,
            f"joint1 stays put on this path (commanded span {span:.1e} deg):\n"
            "A -> B with a fixed tool orientation is a pure carriage translation",
            transform=ax.transAxes,
            ha="center",
            va="center",
            fontsize=8,
            bbox=dict(facecolor="white", alpha=0.8, edgecolor="0.7"),
        )


def plot_tracking(series: dict[str, dict]) -> list[str]:
    if not series:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    FIGURES.mkdir(parents=True, exist_ok=True)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7), gridspec_kw={"height_ratios": [1, 1.3]})
    a, b = A * 1e3, B * 1e3
    top.plot([a[0], b[0]], [a[2], b[2]], "k-", lw=3, alpha=0.3, label="planned line A -> B")
    for i, (key, s) in enumerate(series.items()):
        pm, pc, color = s["p_meas"] * 1e3, s["p_cmd"] * 1e3, f"C{i}"
        top.plot(
            pm[:, 0],
            pm[:, 2],
            lw=1,
            color=color,
            label=f"measured, speed_scale {key} ({s['short']})",
        )
        bottom.plot(
            pm[:, 0], s["dev_meas"] * 1e3, lw=1, color=color, label=f"measured, speed_scale {key}"
        )
        bottom.plot(
            pc[:, 0],
            s["dev_cmd"] * 1e3,
            lw=1,
            ls="--",
            color=color,
            alpha=0.6,
            label=f"commanded, speed_scale {key}",
        )
    top.plot([a[0], b[0]], [a[2], b[2]], "ko")
    top.annotate("A", (a[0], a[2]), textcoords="offset points", xytext=(-12, 6))
    top.annotate("B", (b[0], b[2]), textcoords="offset points", xytext=(6, 6))
    top.set(
        xlabel="x [mm]", ylabel="z [mm]", title="End point in the x-z plane (frame A), y = 200 mm"
    )
    top.legend(fontsize=8)
    bottom.set(
        xlabel="x [mm]",
        ylabel="distance to the segment [mm]",
        title=f"Deviation from each run's planned segment (zoomed); paper: RMSE {PAPER_RMSE_MM} mm",
    )
    bottom.axhline(
        PAPER_RMSE_MM, color="0.5", ls=":", lw=1, label=f"paper's RMSE {PAPER_RMSE_MM} mm"
    )
    bottom.legend(fontsize=8)
    _note(fig)
    paths = [FIGURES / "tracking_path.png"]
    fig.savefig(paths[0], dpi=120)
    plt.close(fig)
    paths.append(_plot_tracking_speeds(plt, series))
    return [_shown(p) for p in paths]


def _plot_tracking_speeds(plt, series: dict[str, dict]) -> Path:
    """Like the paper's Fig. 18, one column per run: (a) slider speeds, (b) joint1 speed against
    its displacement, (c) the deviation from the line over time. Measured speeds are finite
    differences of the measured positions over the state stamps (SMOOTH-sample average); the
    drives' own velocity reports are drawn faint (the simulated drives advance one fixed step
    per SYNC, so below 500 Hz their velocities are in simulated, not wall-clock, time)."""
    fig, axes = plt.subplots(3, len(series), figsize=(6.5 * len(series), 10.5), squeeze=False)
    for col, (key, s) in enumerate(series.items()):
        (a, b, c), cmd, meas, t0 = axes[:, col], s["cmd"], s["meas"], s["t0"]
        tm, v = joint_speed(meas["t"], meas["q"])
        for j, name, color in ((0, "slider1", "C0"), (1, "slider2", "C1")):
            a.plot(
                cmd["t"] - t0,
                cmd["qd"][:, j] * 1e3,
                ls="--",
                lw=1.5,
                color=color,
                label=f"{name} commanded",
            )
            a.plot(tm - t0, v[:, j] * 1e3, lw=1, color=color, alpha=0.8, label=f"{name} measured")
            a.plot(
                meas["t"] - t0,
                meas["qd"][:, j] * 1e3,
                lw=0.6,
                ls=":",
                color=color,
                alpha=0.5,
                label=f"{name} drive-reported (clipped)",
            )
        a.set(
            xlabel="t [s]",
            ylabel="speed [mm/s]",
            title=f"(a) sliders' speeds, speed_scale {key}: {s['short']}",
            ylim=_span(cmd["qd"][:, :2] * 1e3, v[:, :2] * 1e3),
        )
        q10 = cmd["q"][0, 2]
        b.plot(
            np.degrees(cmd["q"][:, 2] - q10),
            np.degrees(cmd["qd"][:, 2]),
            ls="--",
            label="commanded",
        )
        b.plot(
            np.degrees(np.interp(tm, meas["t"], meas["q"][:, 2]) - q10),
            np.degrees(v[:, 2]),
            lw=0.8,
            label="measured",
        )
        b.set(
            xlabel="joint1 displacement [deg]",
            ylabel="joint1 speed [deg/s]",
            title="(b) joint1: speed vs displacement",
        )
        _joint1_note(b, s)
        c.plot(meas["t"] - t0, s["dev_meas"] * 1e3, lw=0.8, label="measured")
        c.plot(cmd["t"] - t0, s["dev_cmd"] * 1e3, ls="--", label="commanded")
        c.set(
            xlabel="t [s] (from the first setpoint)",
            ylabel="distance to the segment AB [mm]",
            title="(c) deviation over time",
        )
        for ax in (a, b, c):
            ax.legend(fontsize=7)
            ax.grid(alpha=0.3)
    _note(fig)
    path = FIGURES / "tracking_speeds.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_hold(s: dict) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    FIGURES.mkdir(parents=True, exist_ok=True)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    t0, cmd, meas = s["t0"], s["cmd"], s["meas"]
    top.plot(
        meas["t"] - t0,
        s["err"] * 1e3,
        lw=1,
        label="|world end point - held point| (measured joints)",
    )
    top.axvspan(0, TRANSIENT_S, color="0.9", label=f"transient (first {TRANSIENT_S:g} s)")
    top.set(
        ylabel="world error [mm]",
        title=f"hold_pose while the base moves at {BASE_SPEED_M_S:g} m/s along x",
    )
    top.legend(fontsize=8)
    tm, v = joint_speed(meas["t"], meas["q"])
    for j, name, color in ((0, "slider1", "C0"), (1, "slider2", "C1")):
        bottom.plot(
            cmd["t"] - t0, cmd["qd"][:, j], ls="--", lw=1.5, color=color, label=f"{name} commanded"
        )
        bottom.plot(
            tm - t0,
            v[:, j],
            lw=1,
            color=color,
            alpha=0.8,
            label=f"{name} measured (positions over stamps)",
        )
        bottom.plot(
            meas["t"] - t0,
            meas["qd"][:, j],
            lw=0.6,
            ls=":",
            color=color,
            alpha=0.5,
            label=f"{name} drive-reported",
        )
    bottom.axhline(
        -BASE_SPEED_M_S, color="0.5", ls=":", label=f"-(base speed) = {-BASE_SPEED_M_S:g} m/s"
    )
    bottom.set(
        xlabel="t since the hold's first setpoint [s]",
        ylabel="carriage speed [m/s]",
        ylim=_span(cmd["qd"][:, :2], v[:, :2], -1.5 * BASE_SPEED_M_S, 0.5 * BASE_SPEED_M_S),
    )
    bottom.legend(fontsize=8)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    _note(fig)
    path = FIGURES / "hold_pose_error.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [_shown(path)]
