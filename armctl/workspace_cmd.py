"""`armctl workspace`: Monte Carlo workspace of the hybrid arm, a UR3 and an IRB 360-1/800.

Samples each arm (a progress bar on stderr), prints the paper's Table II side by side with
what we measure (mm, mm^2, mm^3), writes Fig. 9-like views of our arm's point cloud as PNGs.
`--json` prints the SI metrics instead of the tables. Definitions live in
hybrid_arm/kinematics/workspace.py.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from pathlib import Path

import numpy as np

from common.config import load_arm_model
from common.errors import ArmError
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.workspace import (
    PAPER_ENVELOPE_LOWER_M,
    PAPER_ENVELOPE_UPPER_M,
    PAPER_TABLE_II,
    WorkspaceMetrics,
    hybrid_point_chunks,
    irb360_point_chunks,
    ur3_point_chunks,
    voxel_volume,
    workspace_metrics,
)

log = logging.getLogger("armctl.workspace")

ARMS = ("ours", "ur3", "irb360")
LABELS = {"ours": "Ours", "ur3": "UR3", "irb360": "IRB 360-1/800"}
SHORT_LABELS = {"ours": "Ours", "ur3": "UR3", "irb360": "IRB 360"}
PLOT_POINTS = 50_000
AXES = "xyz"
#: (file, horizontal axis, vertical axis, axis shown as colour)
VIEWS = (
    ("workspace_xoz.png", 0, 2, 1),
    ("workspace_yoz.png", 1, 2, 0),
    ("workspace_xy.png", 0, 1, 2),
)


def run_workspace(args) -> int:
    if args.samples < 1:
        raise ArmError("--samples must be at least 1")
    if not args.voxel > 0:
        raise ArmError("--voxel must be a positive edge in mm")
    voxel_m = args.voxel / 1000
    kin = ArmKinematics(load_arm_model())
    seeds = np.random.SeedSequence(args.seed).spawn(len(ARMS) + 1)

    started = time.perf_counter()
    clouds = sample_clouds(kin, args.samples, [np.random.default_rng(s) for s in seeds[:-1]])
    rail_y = {"ours": kin.model.e4_m, "ur3": None, "irb360": None}
    metrics = {name: workspace_metrics(clouds[name], voxel_m, rail_y[name]) for name in ARMS}
    # The voxel count of half the samples shows how far the count still is from converging.
    half_volumes = {
        name: voxel_volume(clouds[name][: max(1, args.samples // 2)], voxel_m) for name in ARMS
    }
    log.info(
        "sampled and measured %d points per arm in %.1f s",
        args.samples,
        time.perf_counter() - started,
    )

    figures = write_views(clouds["ours"], Path(args.out), np.random.default_rng(seeds[-1]))
    if args.json:
        print(json.dumps(metrics_json(metrics, half_volumes, args.samples, voxel_m, figures)))
    else:
        print_report(metrics, half_volumes, args.samples, voxel_m, figures)
    return 0


def sample_clouds(
    kin: ArmKinematics, n: int, rngs: list[np.random.Generator]
) -> dict[str, np.ndarray]:
    """n end points per arm, with one progress bar per arm (on stderr, so --json stays clean)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    sources = {
        "ours": hybrid_point_chunks(kin, n, rngs[0]),
        "ur3": ur3_point_chunks(n, rngs[1]),
        "irb360": irb360_point_chunks(n, rngs[2]),
    }
    clouds = {}
    columns = (
        TextColumn("{task.description:<14}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=Console(stderr=True)) as progress:
        for name, chunks in sources.items():
            task = progress.add_task(LABELS[name], total=n)
            parts = []
            for part in chunks:
                parts.append(part)
                progress.advance(task, len(part))
            clouds[name] = np.concatenate(parts)
    return clouds


# ---------------------------------------------------------------------- figures


def write_views(points: np.ndarray, out_dir: Path, rng: np.random.Generator) -> list[Path]:
    """The paper's Fig. 9 views (xoz, yoz, top) of a point cloud in m, drawn in mm."""
    from matplotlib.figure import Figure  # no pyplot: no global backend, no display needed

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ArmError(f"--out {out_dir}: cannot create: {exc.strerror}") from exc
    keep = rng.choice(len(points), size=min(PLOT_POINTS, len(points)), replace=False)
    shown = points[keep] * 1000
    paths = []
    for file_name, h, v, depth in VIEWS:
        fig = Figure(figsize=_figure_size(shown[:, h], shown[:, v]), layout="constrained")
        ax = fig.add_subplot()
        dots = ax.scatter(
            shown[:, h], shown[:, v], c=shown[:, depth], s=0.3, linewidths=0, cmap="viridis"
        )
        ax.set_aspect("equal")
        ax.set_xlabel(f"{AXES[h]} [mm]")
        ax.set_ylabel(f"{AXES[v]} [mm]")
        ax.set_title(
            f"Hybrid arm workspace, {AXES[h]}{'o' if v == 2 else ''}{AXES[v]} view "
            f"({len(shown):,} of {len(points):,} points)"
        )
        fig.colorbar(
            dots, ax=ax, label=f"{AXES[depth]} [mm]", location="bottom", shrink=0.6, aspect=40
        )
        path = out_dir / file_name
        try:
            fig.savefig(path, dpi=150)
        except OSError as exc:
            raise ArmError(f"{path}: cannot write: {exc.strerror}") from exc
        paths.append(path)
    return paths


def _figure_size(
    horizontal: np.ndarray, vertical: np.ndarray, width_in: float = 9.0
) -> tuple[float, float]:
    """Inches that fit an equal-aspect plot of this extent, plus room for title and colour bar."""
    ratio = np.ptp(vertical) / max(np.ptp(horizontal), 1e-9)
    return width_in, float(np.clip(width_in * ratio + 1.8, 3.5, 12.0))


# ---------------------------------------------------------------------- output


def metrics_json(
    metrics: dict[str, WorkspaceMetrics],
    half_volumes: dict[str, float],
    samples: int,
    voxel_m: float,
    figures: list[Path],
) -> dict:
    """SI metrics per arm, each with the paper's Table II values beside them."""
    return {
        "samples_per_arm": samples,
        "voxel_m": voxel_m,
        "arms": {
            name: {
                **dataclasses.asdict(m),
                "volume_m3_half_samples": half_volumes[name],
                "paper": dataclasses.asdict(PAPER_TABLE_II[name]),
            }
            for name, m in metrics.items()
        },
        "figures": [str(p) for p in figures],
    }


def sci(value: float, digits: int = 3) -> str:
    """Compact scientific notation for humans: 1.4e9, 6.07e5."""
    mantissa, exponent = f"{value:.{digits - 1}e}".split("e")
    if "." in mantissa:
        mantissa = mantissa.rstrip("0").rstrip(".")
    return f"{mantissa}e{int(exponent)}"


def print_report(
    metrics: dict[str, WorkspaceMetrics],
    half_volumes: dict[str, float],
    samples: int,
    voxel_m: float,
    figures: list[Path],
) -> None:
    from rich.console import Console

    console = Console(markup=False, highlight=False)  # "[mm]" is a unit here, not markup
    voxel_mm = voxel_m * 1000
    console.print(f"Monte Carlo workspace: {samples:,} samples per arm, voxel edge {voxel_mm:g} mm")
    console.print(_table_ii(metrics))
    growth = {
        LABELS[n]: f"{(metrics[n].volume_m3 / half_volumes[n] - 1) * 100:+.0f}%" for n in ARMS
    }
    console.print(
        "Volume gained from the first half of the samples to all of them (still growing means "
        "the count has not converged; more --samples give a larger value): "
        + ", ".join(f"{k} {v}" for k, v in growth.items())
    )
    console.print(
        f"Radius: maximum horizontal working radius, ours perpendicular to the rail (|y - e4|, "
        f"the base axis rides the rail), UR3 and IRB from the base's vertical axis. "
        f"Cross-section: largest occupied area of one vertical voxel slice (xz or yz). "
        f"Volume: occupied voxels x ({voxel_mm:g} mm)^3, not a convex hull. "
        f"IRB 360-1/800: uniform in its working cylinder, diameter 800 mm, height 200 mm."
    )
    console.print(_envelope_table(metrics["ours"]))
    console.print(
        "The paper's envelope is in the axes of its own figure, which the source does not include."
    )
    for path in figures:
        console.print(f"wrote {path}", soft_wrap=True)  # whole paths, to copy


def _table_ii(metrics: dict[str, WorkspaceMetrics]):
    """The paper's Table II (radius, cross-section, volume), measured and published, per arm."""
    from rich import box
    from rich.table import Table

    table = Table(
        title="Table II, measured here vs. the paper",
        box=box.SIMPLE_HEAD,
        pad_edge=False,
        collapse_padding=True,
    )
    table.add_column("", no_wrap=True)
    for name in ARMS:
        table.add_column(f"{SHORT_LABELS[name]}\nmeasured", justify="right")
        table.add_column(f"{SHORT_LABELS[name]}\npaper", justify="right")
    rows = (
        ("Radius [mm]", lambda r: f"{r.max_horizontal_radius_m * 1e3:.0f}"),
        ("Cross-section [mm^2]", lambda r: sci(r.max_vertical_cross_section_m2 * 1e6)),
        ("Volume [mm^3]", lambda r: sci(r.volume_m3 * 1e9)),
    )
    for label, show in rows:
        cells = []
        for name in ARMS:
            cells += [show(metrics[name].as_row()), show(PAPER_TABLE_II[name])]
        table.add_row(label, *cells)
    return table


def _envelope_table(ours: WorkspaceMetrics):
    """Our arm's envelope in frame A against the paper's, in mm."""
    from rich import box
    from rich.table import Table

    envelope = Table(
        title="Envelope of our arm [mm], frame A (x along the rail, z up)", box=box.SIMPLE_HEAD
    )
    for col in ("axis", "min", "max", "paper min", "paper max"):
        envelope.add_column(col, justify="right")
    for k, axis in enumerate(AXES):
        envelope.add_row(
            axis,
            *(
                f"{v * 1000:.1f}"
                for v in (
                    ours.lower_m[k],
                    ours.upper_m[k],
                    PAPER_ENVELOPE_LOWER_M[k],
                    PAPER_ENVELOPE_UPPER_M[k],
                )
            ),
        )
    return envelope
