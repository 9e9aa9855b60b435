"""`armctl log info|recover|plot|export-foxglove`: the stack's MCAP logs (common/mcaplog.py).

A bad input (no such file, not an MCAP file, an output that exists) is an ArmError naming the
file: armctl prints it on one line and exits with 2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from datetime import datetime
from pathlib import Path

from common.errors import ArmError

MCAP_MAGIC = b"\x89MCAP0\r\n"
RECOVER_HINT = "`armctl log recover {file} OUT` rewrites it as a complete, indexed file"


def add_parser(sub) -> None:
    p = sub.add_parser("log", help="inspect, recover, plot and export MCAP logs")
    cmds = p.add_subparsers(dest="log_command", required=True)
    info = cmds.add_parser(
        "info", help="channels, counts, rates, time span, completeness, metadata"
    )
    info.add_argument("file")
    info.add_argument("--json", action="store_true", help="machine-readable output")
    rec = cmds.add_parser(
        "recover", help="rewrite a log (e.g. cut off by a kill) as a complete indexed file"
    )
    rec.add_argument("src", metavar="IN")
    rec.add_argument("dst", metavar="OUT")
    rec.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    rec.add_argument("--json", action="store_true")
    plot = cmds.add_parser(
        "plot", help="PNG: commanded vs measured joints, end-point path, carriage speeds"
    )
    plot.add_argument("file")
    plot.add_argument("--out", metavar="PNG", help="output file (default: FILE with .png)")
    plot.add_argument(
        "--root", help="key prefix (default: the recorder's root in the metadata, else arm)"
    )
    fox = cmds.add_parser(
        "export-foxglove", help="rewrite a log with Foxglove schemas (3D scene, plots)"
    )
    fox.add_argument("src", metavar="IN")
    fox.add_argument("dst", metavar="OUT")
    fox.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    fox.add_argument(
        "--root", help="key prefix of the arm to export (default: the one the log holds)"
    )
    fox.add_argument("--json", action="store_true")
    p.set_defaults(run=run_log)


def run_log(args: argparse.Namespace) -> int:
    handlers = {
        "info": run_info,
        "recover": run_recover,
        "plot": run_plot,
        "export-foxglove": run_export_foxglove,
    }
    return handlers[args.log_command](args)


# ---------------------------------------------------------------------------- checks
def mcap_file(name: str) -> Path:
    """`name` as a Path, or an ArmError saying why it is not a readable MCAP file."""
    path = Path(name)
    if not path.exists():
        raise ArmError(f"{path}: no such file")
    if not path.is_file():
        raise ArmError(f"{path}: not a file")
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise ArmError(f"{path}: cannot read: {exc.strerror}") from None
    if head != MCAP_MAGIC:
        raise ArmError(f"{path}: not an MCAP file (no MCAP magic at its start)")
    return path


def output_file(src: Path, name: str, force: bool) -> Path:
    dst = Path(name)
    if dst.resolve() == src.resolve() or (dst.exists() and os.path.samefile(src, dst)):
        raise ArmError(f"{dst}: OUT must not be IN; write to a new file")
    if dst.exists() and not force:
        raise ArmError(f"{dst}: exists; pass --force to overwrite it")
    if dst.exists() and not dst.is_file():
        raise ArmError(f"{dst}: not a file")
    return dst


def _when(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9).astimezone().isoformat(timespec="milliseconds")


# ---------------------------------------------------------------------------- info
def info_json(path: Path, summary) -> dict:
    has_messages = summary.messages > 0
    return {
        "file": str(path),
        "bytes": path.stat().st_size,
        "complete": summary.complete,
        "messages": summary.messages,
        "start_ns": summary.start_ns if has_messages else None,
        "end_ns": summary.end_ns if has_messages else None,
        "duration_s": (summary.end_ns - summary.start_ns) / 1e9 if has_messages else 0.0,
        "channels": {
            topic: {
                "schema": ch.schema_name,
                "count": ch.count,
                "first_ns": ch.first_ns,
                "last_ns": ch.last_ns,
                "rate_hz": ch.rate_hz,
            }
            for topic, ch in sorted(summary.channels.items())
        },
        "metadata": summary.metadata,
    }


def run_info(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.markup import escape

    from common.mcaplog import summarize

    path = mcap_file(args.file)
    console = Console(stderr=True)
    with (
        console.status(f"reading {path.name}", spinner="dots")
        if console.is_terminal
        else contextlib.nullcontext()
    ):
        summary = summarize(path)
    report = info_json(path, summary)
    if args.json:
        print(json.dumps(report))
        return 0
    out = Console(width=None if sys.stdout.isatty() else 120)  # pipes get the whole table
    out.print(
        f"[bold]{escape(str(path))}[/bold]  {report['bytes']:,} bytes,"
        f" {report['messages']:,} messages"
    )
    if summary.complete:
        out.print("complete: yes (indexed, summary and footer present)")
    else:
        out.print(
            "complete: [bold red]NO, cut off[/bold red] (its writer stopped early); the counts "
            "below are the messages of its complete chunks",
            soft_wrap=True,
        )
        out.print(f"fix: {escape(RECOVER_HINT.format(file=path))}", soft_wrap=True)
    if report["start_ns"] is None:
        out.print("time span: no messages")
    else:
        out.print(
            f"time span: {_when(summary.start_ns)} to {_when(summary.end_ns)}, "
            f"{report['duration_s']:.3f} s"
        )
    out.print(_channels_table(report))
    out.print(_metadata_table(summary.metadata) if summary.metadata else "metadata: none")
    return 0


def _channels_table(report: dict):
    from rich.markup import escape
    from rich.table import Table

    table = Table(title="channels")
    for col, justify in (
        ("topic", "left"),
        ("schema", "left"),
        ("count", "right"),
        ("rate [Hz]", "right"),
    ):
        table.add_column(escape(col), justify=justify, no_wrap=True)
    for topic, ch in report["channels"].items():
        table.add_row(
            escape(topic), escape(ch["schema"]), f"{ch['count']:,}", f"{ch['rate_hz']:.1f}"
        )
    return table


def _metadata_table(metadata: dict):
    """Every metadata record's keys and values, a value cut at 200 characters."""
    from rich.markup import escape
    from rich.table import Table

    meta = Table(title="metadata")
    for col in ("record", "key", "value"):
        meta.add_column(col)
    for name, record in sorted(metadata.items()):
        for key, value in sorted(record.items()):
            meta.add_row(
                escape(name),
                escape(key),
                escape(value if len(value) <= 200 else value[:200] + "..."),
            )
    return meta


# ---------------------------------------------------------------------------- recover
def run_recover(args: argparse.Namespace) -> int:
    from common.mcaplog import is_complete, recover

    src = mcap_file(args.src)
    dst = output_file(src, args.dst, args.force)
    source_complete = is_complete(src)
    # Write beside OUT, then rename: an overwritten OUT is never left half written.
    partial = dst.with_name(dst.name + ".partial")
    try:
        summary = recover(src, partial)
        os.replace(partial, dst)
    except OSError as exc:
        raise ArmError(f"{src if exc.filename == str(src) else dst}: {exc.strerror}") from None
    finally:
        partial.unlink(missing_ok=True)
    kept = {topic: ch.count for topic, ch in sorted(summary.channels.items())}
    if args.json:
        print(
            json.dumps(
                {
                    "in": str(src),
                    "out": str(dst),
                    "in_complete": source_complete,
                    "complete": is_complete(dst),
                    "messages": summary.messages,
                    "channels": kept,
                }
            )
        )
        return 0
    print(
        f"{src}: "
        f"{'complete' if source_complete else 'cut off: kept the messages of its complete chunks'}"
    )
    width = max((len(t) for t in kept), default=5)
    for topic, count in kept.items():
        print(f"  {topic:<{width}}  {count:>9,} messages kept")
    print(
        f"wrote {dst}: {summary.messages:,} messages in {len(kept)} channels, "
        f"{len(summary.metadata)} metadata records, complete and indexed"
    )
    return 0


# ---------------------------------------------------------------------------- plot
def log_root(path: Path, explicit: str | None) -> str:
    """--root, else the root the recorder wrote into the metadata, else `arm`."""
    from common.keys import DEFAULT_ROOT, Keys
    from common.mcaplog import read_metadata

    root = explicit or read_metadata(path).get("recorder", {}).get("root") or DEFAULT_ROOT
    try:
        return Keys(root).root
    except ValueError as exc:
        raise ArmError(f"--root: {exc}") from None


def run_plot(args: argparse.Namespace) -> int:
    from hybrid_arm.tools.log_plot import plot_log

    path = mcap_file(args.file)
    out = Path(args.out) if args.out else path.with_suffix(".png")
    if out.resolve() == path.resolve():
        raise ArmError(f"{out}: --out must not be the log itself")
    result = plot_log(path, out, log_root(path, args.root))
    cut = "" if result.complete else " (the log is cut off: plotted its complete chunks)"
    print(
        f"wrote {result.out}: {result.measured:,} measured states, {result.setpoints:,} "
        f"setpoints{cut}"
    )
    return 0


# ---------------------------------------------------------------------------- export-foxglove
def run_export_foxglove(args: argparse.Namespace) -> int:
    src = mcap_file(args.src)
    dst = output_file(src, args.dst, args.force)
    try:
        from hybrid_arm.tools.foxglove_export import export_log
    except ImportError as exc:
        print(
            f"armctl log export-foxglove: the Foxglove exporter is not available ({exc})",
            file=sys.stderr,
        )
        return 2
    try:
        summary = export_log(src, dst, root=args.root) if args.root else export_log(src, dst)
    except ValueError as exc:
        raise ArmError(f"{src}: {exc}") from None
    except OSError as exc:
        raise ArmError(f"{exc.filename or dst}: {exc.strerror}") from None
    if args.json:
        print(json.dumps(summary, default=str))
    else:
        print(f"wrote {dst}")
        for key, value in (summary or {}).items():
            if isinstance(value, dict):
                print(f"  {key}:" + ("" if value else " none"))
                for name, item in value.items():
                    print(f"    {name}: {item}")
            else:
                print(f"  {key}: {value}")
    return 0
