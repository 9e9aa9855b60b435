"""`armctl replay FILE`: publish an MCAP log back onto Zenoh with its original timing.

The timing and filtering are `hybrid_arm.tools.replay` (no I/O); this module reads the file, opens the
session, publishes (one publisher per key, encoding application/msgpack, payloads unchanged
unless `--restamp`), turns recorded AliveEvents back into liveliness tokens, draws the progress
bar and prints the summary. `replay_file(session, path, options)` is the same without the
command line (a benchmark: `ReplayOptions(rate=math.inf)`).
"""
from __future__ import annotations

import argparse
import gc
import math
import os
import queue
import signal
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import zenoh

from hybrid_arm.tools.replay import (ALIVE_SCHEMA, OptionError, ReplayOptions, ReplayPlan, ReplayStats, glob_match,
                           make_options, run)
from common.mcaplog import is_complete, read_log
from common.messages import ENCODING

MCAP_MAGIC = b"\x89MCAP0\r\n"
PACED_SWITCH_INTERVAL_S = 0.001


def add_replay_parser(sub, add_session_args) -> None:
    p = sub.add_parser("replay", help="publish an MCAP log back onto Zenoh with its original timing",
                       description="Publish the messages of an MCAP log (as `armctl up --record` writes it) on "
                                   "their recorded keys with their recorded spacing; recorded liveliness "
                                   "(AliveEvent channels) comes back as liveliness tokens.")
    add_session_args(p)
    p.add_argument("file", metavar="FILE", help="the MCAP log")
    p.add_argument("--rate", default="1", metavar="R",
                   help="speed as a multiple of real time, > 0, or 'max' for as fast as possible (default 1)")
    p.add_argument("--loop", action="store_true", help="replay again and again until Ctrl-C")
    p.add_argument("-t", "--topics", action="append", metavar="GLOB",
                   help="only keys matching this key-expression glob ('*' one chunk, '**' any number), "
                        "repeatable (default: every key)")
    p.add_argument("--start", metavar="S", help="start S seconds after the log's start (default 0)")
    p.add_argument("--end", metavar="S", help="stop S seconds after the log's start (default: its end)")
    p.add_argument("--remap", action="append", metavar="OLD=NEW",
                   help="publish keys under the prefix OLD under NEW instead, e.g. arm=replay/arm; repeatable")
    p.add_argument("--restamp", action="store_true",
                   help="move each payload's stamp_ns to the time it is replayed at (default: as recorded)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


# ---------------------------------------------------------------------------- the file
class LogFileError(Exception):
    def __init__(self, path, message: str):
        super().__init__(f"{path}: {message}")


@dataclass
class LogInfo:
    path: Path
    start_ns: int
    end_ns: int
    messages: int
    complete: bool
    topics: dict[str, str] = field(default_factory=dict)     # topic -> schema name

    @property
    def alive_topics(self) -> list[str]:
        return [t for t, s in self.topics.items() if s == ALIVE_SCHEMA]


def inspect_log(path: str | os.PathLike) -> LogInfo:
    """The log's time span and channels: from the summary of a complete file, from a scan of
    a killed writer's file. LogFileError (naming the file) when it cannot be replayed."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            magic = f.read(len(MCAP_MAGIC))
    except FileNotFoundError:
        raise LogFileError(path, "no such file") from None
    except IsADirectoryError:
        raise LogFileError(path, "is a directory, expected an MCAP file") from None
    except OSError as exc:
        raise LogFileError(path, f"cannot read it ({exc.strerror or exc})") from None
    if magic != MCAP_MAGIC:
        raise LogFileError(path, "not an MCAP file (no MCAP magic at its start)")
    complete = is_complete(path)
    info = None
    if complete:
        from mcap.reader import make_reader
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        stats = summary.statistics if summary is not None else None
        if stats is not None:
            counts = stats.channel_message_counts or {}
            info = LogInfo(path, stats.message_start_time, stats.message_end_time, stats.message_count, True)
            for cid, ch in summary.channels.items():
                if counts.get(cid, 1):
                    schema = summary.schemas.get(ch.schema_id)
                    info.topics[ch.topic] = schema.name if schema else ""
    if info is None:            # no summary (a killed writer) or no statistics: one scan
        start, end, n, topics = None, None, 0, {}
        try:
            for msg in read_log(path):
                n += 1
                start = msg.log_time_ns if start is None else min(start, msg.log_time_ns)
                end = msg.log_time_ns if end is None else max(end, msg.log_time_ns)
                topics.setdefault(msg.topic, msg.schema_name)
        except Exception as exc:        # the mcap reader raises several types on a damaged file
            raise LogFileError(path, f"cannot be read ({type(exc).__name__}: {exc})") from None
        info = LogInfo(path, start or 0, end or 0, n, complete, topics)
    if info.messages == 0:
        raise LogFileError(path, "has no messages")
    return info


# ---------------------------------------------------------------------------- publishing
class ZenohSink:
    """Puts through one declared publisher per key; liveliness tokens for alive/gone."""

    def __init__(self, session: zenoh.Session, express: bool = True):
        self.session, self.express = session, express
        self.publishers: dict[str, zenoh.Publisher] = {}
        self.tokens: dict[str, zenoh.LivelinessToken] = {}

    def publisher(self, key: str) -> zenoh.Publisher:
        pub = self.publishers.get(key)
        if pub is None:
            # BLOCK: a replay delivers every recorded message rather than dropping under load
            pub = self.publishers[key] = self.session.declare_publisher(
                key, encoding=ENCODING, congestion_control=zenoh.CongestionControl.BLOCK, express=self.express)
        return pub

    def put(self, key: str, payload: bytes) -> None:
        self.publisher(key).put(payload)

    def alive(self, key: str) -> None:
        if key not in self.tokens:
            self.tokens[key] = self.session.liveliness().declare_token(key)

    def gone(self, key: str) -> None:
        token = self.tokens.pop(key, None)
        if token is not None:
            token.undeclare()

    def close(self) -> None:
        for key in list(self.tokens):
            self.gone(key)
        for pub in self.publishers.values():
            pub.undeclare()
        self.publishers.clear()


PREFETCH_BATCH = 256        # messages handed over at a time
PREFETCH_DEPTH = 8          # batches read ahead (~2 000 messages: a small heap keeps GC pauses short)
_END = object()


def prefetched(messages: Iterable, batch: int = PREFETCH_BATCH, depth: int = PREFETCH_DEPTH) -> Iterator:
    """`messages`, read ahead by a thread: the MCAP reader parses a whole chunk at once (a
    tenth of a second and more for a 1 MB chunk of small messages), which would otherwise
    stall the paced loop; with the thread it costs the loop a GIL switch interval or so."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def send(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def read() -> None:
        try:
            chunk: list = []
            for msg in messages:
                chunk.append(msg)
                if len(chunk) >= batch:
                    if not send(chunk):
                        return
                    chunk = []
            if chunk and not send(chunk):
                return
            send(_END)
        except BaseException as exc:          # handed to the consumer, raised there
            send(exc)

    thread = threading.Thread(target=read, name="replay-reader", daemon=True)
    thread.start()
    try:
        while True:
            item = q.get()
            if item is _END:
                return
            if isinstance(item, BaseException):
                raise item
            yield from item
    finally:
        stop.set()


def plan_for(info: LogInfo, options: ReplayOptions) -> tuple[ReplayPlan, list[str] | None]:
    """The plan and the topics to read (None: all); OptionError when nothing would be replayed."""
    plan = ReplayPlan(options, info.start_ns, info.end_ns, info.alive_topics)
    plan.check_window()
    if not options.topics:
        return plan, None
    topics = [t for t in info.topics if plan.wanted(t)]
    if not topics:
        shown = ", ".join(sorted(info.topics)[:8]) + (", ..." if len(info.topics) > 8 else "")
        raise OptionError("--topics", f"no key of {info.path} matches {' or '.join(options.topics)} "
                                      f"(its keys: {shown})")
    return plan, topics


def command_keys(info: LogInfo, options: ReplayOptions) -> list[str]:
    """The recorded `.../cmd/...` keys (what moves or enables hardware) this replay would
    publish on as they are, not remapped: a live stack on the network would act on them."""
    plan = ReplayPlan(options, info.start_ns, info.end_ns)
    return sorted(t for t, s in info.topics.items() if s != ALIVE_SCHEMA and plan.wanted(t)
                  and plan.remap(t) == t and glob_match("**/cmd/**", t))


def replay_file(session: zenoh.Session, path: str | os.PathLike, options: ReplayOptions,
                on_progress=None, stats: ReplayStats | None = None, info: LogInfo | None = None) -> ReplayStats:
    """Replay `path` on `session` (blocking). rate=math.inf: as fast as possible, no pacing."""
    info = info or inspect_log(path)
    plan, topics = plan_for(info, options)
    sink = ZenohSink(session, express=not math.isinf(options.rate))
    try:
        for topic, schema in info.topics.items():       # declared up front: the first put is not late
            if schema != ALIVE_SCHEMA and plan.wanted(topic):
                sink.publisher(plan.remap(topic))
        def messages():
            log = read_log(info.path, topics=topics)
            return log if math.isinf(options.rate) else prefetched(log)   # rate max: no thread in between

        return run(plan, messages, sink, ordered=info.complete, on_progress=on_progress, stats=stats)
    finally:
        sink.close()


# ---------------------------------------------------------------------------- the command
class _Progress:
    def __init__(self, plan: ReplayPlan, loop: bool):
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
        self.total, self.loop = plan.duration_s, loop
        self.progress = Progress(TextColumn("{task.description}"), BarColumn(),
                                 TextColumn("{task.fields[text]}"), TimeElapsedColumn(), transient=False)
        self.task = self.progress.add_task("replay", total=max(self.total, 1e-9), text=self._text(0.0))

    def _text(self, offset: float) -> str:
        return f"{offset:.1f} / {self.total:.1f} s"

    def __call__(self, offset: float, pass_index: int) -> None:
        self.progress.update(self.task, completed=offset, text=self._text(offset),
                             description=f"replay (pass {pass_index + 1})" if self.loop else "replay")

    def __enter__(self):
        self.progress.start()
        return self

    def __exit__(self, *exc):
        self.progress.stop()


def _raise_interrupt(*_):
    raise KeyboardInterrupt


def summary_line(stats: ReplayStats, options: ReplayOptions) -> str:
    rate = "max" if math.isinf(options.rate) else f"{options.rate:g}"
    speed = "inf" if math.isinf(stats.speed) else f"{stats.speed:.2f}"
    text = (f"published {stats.published} messages and {stats.liveliness} liveliness changes in "
            f"{stats.wall_s:.2f} s: {stats.replayed_s:.2f} s of log, {speed}x real time (--rate {rate})")
    if options.loop:
        text += f", {stats.passes} full pass{'es' * (stats.passes != 1)}"
    if not math.isinf(options.rate):
        text += f"; at most {stats.late_max_s * 1e3:.1f} ms behind schedule"
    if stats.skipped:
        text += f"; {stats.skipped} undecodable AliveEvents skipped"
    if stats.interrupted:
        text += " (interrupted)"
    return text


def run_replay(args: argparse.Namespace) -> int:
    try:
        options = make_options(args.rate, args.start, args.end, args.topics, args.remap, args.loop, args.restamp)
        info = inspect_log(args.file)
        plan_for(info, options)                 # the window and the filter, before any connection
    except (OptionError, LogFileError) as exc:
        print(f"armctl replay: {exc}", file=sys.stderr)
        return 2
    commands = command_keys(info, options)
    if commands:
        print(f"armctl replay: warning: replaying {', '.join(commands)}: a motor bridge on this network acts "
              f"on these (setpoints, drive commands); --remap or --topics keeps them off the live keys",
              file=sys.stderr)
    from armctl.drives import open_session
    session = open_session(args)
    if session is None:
        return 2
    stats = ReplayStats()
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    if not math.isinf(options.rate):
        # this process only replays: the imports' objects leave the garbage collector's view (a
        # full collection then takes ~1 ms, not tens), and the pacing loop waits at most 1 ms
        # for the GIL while the reader thread parses a chunk (Python's default is 5 ms)
        gc.freeze()
        sys.setswitchinterval(PACED_SWITCH_INTERVAL_S)
    show = not args.quiet and sys.stdout.isatty()
    try:
        with session:
            try:
                if show:
                    plan, _ = plan_for(info, options)
                    with _Progress(plan, options.loop) as bar:
                        replay_file(session, info.path, options, on_progress=bar, stats=stats, info=info)
                else:
                    replay_file(session, info.path, options, stats=stats, info=info)
            except KeyboardInterrupt:
                stats.interrupted = True
            except zenoh.ZError as exc:
                print(f"armctl replay: publishing failed: {exc}", file=sys.stderr)
                return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(summary_line(stats, options), flush=True)
    return 130 if stats.interrupted and not options.loop else 0

