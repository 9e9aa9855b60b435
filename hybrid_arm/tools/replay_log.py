"""Replaying an MCAP log onto Zenoh: the file's time span and channels (`inspect_log`), one
declared publisher per key (`ZenohSink`: encoding application/msgpack, congestion control BLOCK,
payloads unchanged unless `--restamp`), recorded AliveEvents back as liveliness tokens, and
`replay_file(session, path, options)`, which `armctl replay` and the benchmarks call
(`ReplayOptions(rate=math.inf)`: as fast as possible). The timing and filtering are
hybrid_arm.tools.replay (no I/O).
"""

from __future__ import annotations

import itertools
import math
import os
import queue
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from common.mcaplog import is_complete, read_log
from common.messages import ENCODING
from hybrid_arm.tools.mcap_batch import read_ordered
from hybrid_arm.tools.replay import (
    ALIVE_SCHEMA,
    OptionError,
    ReplayOptions,
    ReplayPlan,
    ReplayStats,
    glob_match,
    run,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"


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
    topics: dict[str, str] = field(default_factory=dict)  # topic -> schema name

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
            info = LogInfo(
                path, stats.message_start_time, stats.message_end_time, stats.message_count, True
            )
            for cid, ch in summary.channels.items():
                if counts.get(cid, 1):
                    schema = summary.schemas.get(ch.schema_id)
                    info.topics[ch.topic] = schema.name if schema else ""
    if info is None:  # no summary (a killed writer) or no statistics: one scan
        start, end, n, topics = None, None, 0, {}
        try:
            for msg in read_log(path):
                n += 1
                start = msg.log_time_ns if start is None else min(start, msg.log_time_ns)
                end = msg.log_time_ns if end is None else max(end, msg.log_time_ns)
                topics.setdefault(msg.topic, msg.schema_name)
        except Exception as exc:  # the mcap reader raises several types on a damaged file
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
                key,
                encoding=ENCODING,
                congestion_control=zenoh.CongestionControl.BLOCK,
                express=self.express,
            )
        return pub

    def put(self, key: str, payload: bytes) -> None:
        pub = self.publishers.get(key)  # declared up front by replay_file: one look-up
        (pub if pub is not None else self.publisher(key)).put(payload)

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


PREFETCH_BATCH = 256  # messages handed over at a time
PREFETCH_DEPTH = 8  # batches read ahead (~2 000 messages: a small heap keeps GC pauses short)
_END = object()


def prefetched(
    messages: Iterable, batch: int = PREFETCH_BATCH, depth: int = PREFETCH_DEPTH
) -> Iterator:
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
        except BaseException as exc:  # handed to the consumer, raised there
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
        raise OptionError(
            "--topics",
            f"no key of {info.path} matches {' or '.join(options.topics)} (its keys: {shown})",
        )
    return plan, topics


def command_keys(info: LogInfo, options: ReplayOptions) -> list[str]:
    """The recorded `.../cmd/...` keys (what moves or enables hardware) this replay would
    publish on as they are, not remapped: a live stack on the network would act on them."""
    plan = ReplayPlan(options, info.start_ns, info.end_ns)
    return sorted(
        t
        for t, s in info.topics.items()
        if s != ALIVE_SCHEMA
        and plan.wanted(t)
        and plan.remap(t) == t
        and glob_match("**/cmd/**", t)
    )


def recorded(info: LogInfo, topics: list[str] | None) -> Iterator:
    """One pass's messages (of `topics`; None: all): a complete file's in log-time order, decoded a
    chunk at a time (hybrid_arm.tools.mcap_batch, the order of mcap's own reader); a killed
    writer's in file order (common.mcaplog.read_log scans its complete chunks)."""
    if not info.complete:
        return read_log(info.path, topics=topics)
    return itertools.chain.from_iterable(read_ordered(info.path, topics))


def replay_file(
    session: zenoh.Session,
    path: str | os.PathLike,
    options: ReplayOptions,
    on_progress=None,
    stats: ReplayStats | None = None,
    info: LogInfo | None = None,
) -> ReplayStats:
    """Replay `path` on `session` (blocking). rate=math.inf: as fast as possible, no pacing."""
    info = info or inspect_log(path)
    plan, topics = plan_for(info, options)
    sink = ZenohSink(session, express=not math.isinf(options.rate))
    try:
        for topic, schema in info.topics.items():  # declared up front: the first put is not late
            if schema != ALIVE_SCHEMA and plan.wanted(topic):
                sink.publisher(plan.remap(topic))

        def messages():
            log = recorded(info, topics)
            # At rate max no thread in between.
            return log if math.isinf(options.rate) else prefetched(log)

        return run(
            plan, messages, sink, ordered=info.complete, on_progress=on_progress, stats=stats
        )
    finally:
        sink.close()
