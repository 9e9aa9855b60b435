"""`armctl can monitor` (heartbeats with NMT state names, EMCYs decoded, live) and
`armctl can record FILE` (every frame into a python-can log file). Both only listen.

The decoding of frames into events is `BusWatch` (armctl/can_watch.py), pure (frames in, events
out, no I/O), so the CLI and its tests share it; the commands around it open the bus and print.
"""

from __future__ import annotations

import json
import queue
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import can

from armctl.can_bus import bus_args, open_bus
from armctl.can_codec import UsageError, parse_nodes
from armctl.can_watch import BusWatch, event_text

RECORD_SUFFIXES = (".asc", ".blf", ".log")
REFRESH_S = 0.25


def add_monitor_parsers(csub, flags) -> None:
    mon = csub.add_parser(
        "monitor", parents=[flags], help="heartbeats (NMT states) and EMCYs, live"
    )
    mon.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)"
    )
    mon.add_argument("--nodes", default="1-127", help="only these node ids, e.g. 1-6 (default all)")
    rec = csub.add_parser(
        "record", parents=[flags], help="the bus into a python-can log file (.asc, .blf, .log)"
    )
    rec.add_argument(
        "file",
        metavar="FILE",
        help="by extension: .asc (Vector ASCII), .blf (Vector binary), .log (SocketCAN candump)",
    )
    rec.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)"
    )
    rec.add_argument("--count", type=int, metavar="N", help="stop after N frames")


@contextmanager
def stop_on_signals():
    """SIGINT/SIGTERM set the event instead of raising: the file or summary is still written."""
    stop = threading.Event()
    old = {
        sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        yield stop
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _duration(args) -> float | None:
    if args.duration is not None and not 0 < args.duration <= 7 * 86400:
        raise UsageError("--duration", f"expected 0 < S <= 604800, got {args.duration:g}")
    return args.duration


class _Queue(can.Listener):
    def __init__(self):
        self.q: queue.Queue = queue.Queue()

    def on_message_received(self, msg: can.Message) -> None:
        self.q.put((msg, time.monotonic()))


# ------------------------------------------------------------------ monitor
def run_monitor(args) -> int:
    duration = _duration(args)
    watch = BusWatch(frozenset(parse_nodes(args.nodes)), warning_codes=emcy_warning_codes(args))
    where = bus_args(args)
    bus = open_bus(where)
    listener = _Queue()
    started = time.monotonic()
    notifier = can.Notifier(bus, [listener], timeout=0.1)
    show = _Display(args.json)
    print(
        f"monitoring {where.interface}/{where.channel}"
        + (f" for {duration:g} s" if duration else " (Ctrl-C stops)"),
        file=sys.stderr,
        flush=True,
    )
    try:
        with stop_on_signals() as stop:
            while not stop.is_set():
                now = time.monotonic() - started
                if duration is not None and now >= duration:
                    break
                try:
                    msg, t = listener.q.get(timeout=REFRESH_S)
                    events = watch.frame(msg, round(t - started, 4))
                except queue.Empty:
                    events = []
                show.events(events + watch.silence(round(time.monotonic() - started, 4)), watch)
    finally:
        notifier.stop()
        bus.shutdown()
    show.close(watch.summary(time.monotonic() - started))
    return 0


def emcy_warning_codes(args) -> frozenset[int]:
    """cycle.emcy_warning_codes of bridge.toml: the EMCYs the bridge reports without stopping."""
    from common.config import load_overlaid_toml

    cycle = load_overlaid_toml("services.motor_bridge", "bridge.toml", args.bridge_config).get(
        "cycle", {}
    )
    codes = cycle.get("emcy_warning_codes", [])
    return (
        frozenset(c for c in codes if isinstance(c, int))
        if isinstance(codes, list)
        else frozenset()
    )


class _Display:
    """JSON lines, or rich: events as lines and, on a terminal, a live table of the nodes."""

    def __init__(self, as_json: bool):
        self.as_json = as_json
        self.live = None
        self._drawn = 0.0  # a busy bus brings thousands of frames/s: redraw 4 times/s
        if not as_json:
            from armctl.can_cmd import console

            self.console = console()
            if self.console.is_terminal:
                from rich.live import Live

                self.live = Live(console=self.console, refresh_per_second=4, transient=True)
                self.live.start()

    def events(self, events: list[dict], watch: BusWatch) -> None:
        for e in events:
            if self.as_json:
                print(json.dumps(e), flush=True)
            else:
                alarm = e["event"] in ("heartbeat_lost", "error_frame") or e.get("class") == "error"
                style = "bold red" if alarm else "yellow" if e["event"] == "emcy" else None
                self.console.print(event_text(e), style=style, markup=False)
        if self.live is not None and time.monotonic() - self._drawn >= REFRESH_S:
            self._drawn = time.monotonic()
            self.live.update(_table(watch.summary(1.0)["nodes"]))

    def close(self, summary: dict) -> None:
        if self.live is not None:
            self.live.stop()
        if self.as_json:
            print(json.dumps(summary), flush=True)
            return
        self.console.print(_table(summary["nodes"]))
        self.console.print(
            f"{summary['frames']} frames in {summary['duration_s']:.1f} s, SYNC "
            f"{summary['sync_hz']:g} Hz, {summary['error_frames']} error frames",
            markup=False,
        )


def _table(nodes: list[dict]):
    from rich.markup import escape
    from rich.table import Table

    table = Table(title="nodes heard")
    for col in ("node", "NMT state", "heartbeats", "period [ms]", "EMCYs", "last EMCY"):
        table.add_column(escape(col), no_wrap=True)
    for n in nodes:
        emcy = n["last_emcy"]
        table.add_row(
            str(n["node"]),
            n["state"] or "-",
            str(n["heartbeats"]),
            "-" if n["period_ms"] is None else f"{n['period_ms']:g}",
            str(n["emcys"]),
            f"0x{emcy['code']:04X} {emcy['text']}" if emcy else "-",
        )
    return table


# ------------------------------------------------------------------ record
class _Counter(can.Listener):
    def __init__(self, limit: int | None):
        self.count, self.limit = 0, limit
        self.done = threading.Event()

    def on_message_received(self, msg: can.Message) -> None:
        self.count += 1
        if self.limit is not None and self.count >= self.limit:
            self.done.set()


def record_path(text: str) -> Path:
    path = Path(text)
    if path.suffix.lower() not in RECORD_SUFFIXES:
        raise UsageError(
            "FILE",
            f"expected a name ending in {', '.join(RECORD_SUFFIXES)} (the format), got {text!r}",
        )
    if not path.parent.is_dir():
        raise UsageError("FILE", f"directory {str(path.parent)!r} does not exist")
    return path


def run_record(args) -> int:
    path, duration = record_path(args.file), _duration(args)
    if args.count is not None and args.count < 1:
        raise UsageError("--count", f"expected N >= 1, got {args.count}")
    where = bus_args(args)
    bus = open_bus(where)
    try:
        writer = can.Logger(str(path))
    except OSError as exc:
        bus.shutdown()
        raise UsageError("FILE", f"cannot write {str(path)!r}: {exc.strerror}") from None
    counter = _Counter(args.count)
    # The writer runs in the notifier's thread: a slow disk delays frames, it does not lose them.
    notifier = can.Notifier(bus, [writer, counter], timeout=0.1)
    started = time.monotonic()
    print(f"recording {where.interface}/{where.channel} to {path}", file=sys.stderr, flush=True)
    try:
        with stop_on_signals() as stop:
            while not (stop.is_set() or counter.done.is_set()):
                left = None if duration is None else duration - (time.monotonic() - started)
                if left is not None and left <= 0:
                    break
                counter.done.wait(min(REFRESH_S, left) if left is not None else REFRESH_S)
    finally:
        # Stops its listeners too: the writer closes (BLF writes its last container).
        notifier.stop()
        bus.shutdown()
    elapsed = time.monotonic() - started
    report = {"file": str(path), "frames": counter.count, "duration_s": round(elapsed, 3)}
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{counter.count} frames in {elapsed:.1f} s written to {path}")
    return 0
