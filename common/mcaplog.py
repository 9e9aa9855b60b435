"""The stack's MCAP logs: one channel per key expression, msgpack messages, a JSON Schema per
message type, zstd chunks with full indexes, metadata. Writing, reading (also a file whose
writer was killed), summarizing and recovering.

A killed writer leaves no summary or footer: the indexed reader fails on such a file, so
`read_log` falls back to a linear scan that keeps every complete chunk and stops at the first
incomplete record.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

log = logging.getLogger("common.mcaplog")

MESSAGE_ENCODING = "msgpack"  # MCAP's well-known message encoding
SCHEMA_ENCODING = "jsonschema"
PROFILE = ""  # no ROS profile: plain MCAP
CHUNK_SIZE = 1 << 20  # a chunk closes at this size, or at every flush
UINT64_END = 1 << 64  # MCAP's times are uint64 ns ...
UINT32_END = 1 << 32  # ... and its message sequence a uint32


def record_fields(
    log_time_ns: int, publish_time_ns: int | None, sequence: int
) -> tuple[int, int, int]:
    """Times and sequence as MCAP's record can hold them: a publish time outside uint64 (a
    negative or absurd `stamp_ns`) is the log time, a sequence wraps modulo 2^32 (a negative
    one is 0). The payload keeps the sender's values; a writer never dies on them."""
    if not 0 <= log_time_ns < UINT64_END:
        raise ValueError(f"log_time_ns: {log_time_ns} is outside uint64")
    if publish_time_ns is None or not 0 <= publish_time_ns < UINT64_END:
        publish_time_ns = log_time_ns
    return log_time_ns, publish_time_ns, sequence % UINT32_END if sequence > 0 else 0


@dataclass(frozen=True)
class LogMessage:
    topic: str
    schema_name: str
    log_time_ns: int  # when the recorder received it
    publish_time_ns: int  # the sender's stamp_ns where it has one, else log_time_ns
    data: bytes
    sequence: int = 0


class LogWriter:
    """Append messages to one MCAP file. `flush()` closes the chunk in progress and hands it to
    the OS (a kill then loses nothing before it); `close()` writes the indexes and summary."""

    def __init__(
        self,
        path: str | os.PathLike,
        metadata: dict[str, dict[str, str]] | None = None,
        library: str = "hybrid-arm",
        chunk_size: int = CHUNK_SIZE,
    ):
        self.path = Path(path)
        self._file: IO[bytes] = open(self.path, "wb")
        self._writer = Writer(
            self._file,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
        )
        self._writer.start(profile=PROFILE, library=library)
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.messages = 0
        self.closed = False

    def channel(self, topic: str, schema_name: str, schema: dict) -> int:
        """The channel id for `topic`, registering it (and its schema) on first use."""
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema_name)
            if sid is None:
                sid = self._writer.register_schema(
                    schema_name, SCHEMA_ENCODING, json.dumps(schema).encode()
                )
                self._schemas[schema_name] = sid
            cid = self._writer.register_channel(topic, MESSAGE_ENCODING, sid, {"key": topic})
            self._channels[topic] = cid
        return cid

    def write(
        self,
        topic: str,
        schema_name: str,
        schema: dict,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None:
        cid = self.channel(topic, schema_name, schema)
        log_time_ns, publish_time_ns, sequence = record_fields(
            log_time_ns, publish_time_ns, sequence
        )
        self._writer.add_message(
            cid, log_time=log_time_ns, data=data, publish_time=publish_time_ns, sequence=sequence
        )
        self.messages += 1

    def flush(self) -> None:
        self._writer.flush()

    @property
    def bytes_written(self) -> int:
        return self._file.tell()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._writer.finish()
            self._file.close()


# ---------------------------------------------------------------------------- reading
@dataclass
class ReadResult:
    """What a linear scan found: whether the file was complete, and where it stopped."""

    complete: bool = True
    stopped_at: str = ""


def _indexed(
    path: Path, topics: Iterable[str] | None, ordered: bool = True
) -> Iterator[LogMessage]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        reader.get_summary()  # raises on a file without a summary (a killed writer)
        for schema, channel, msg in reader.iter_messages(topics=topics, log_time_order=ordered):
            yield LogMessage(
                channel.topic,
                schema.name if schema else "",
                msg.log_time,
                msg.publish_time,
                msg.data,
                msg.sequence,
            )


def _linear(path: Path, topics: Iterable[str] | None, result: ReadResult) -> Iterator[LogMessage]:
    wanted = set(topics) if topics is not None else None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        records = StreamReader(f, validate_crcs=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as exc:  # a cut-off record: the reader raises several types
                result.complete, result.stopped_at = (
                    False,
                    f"{type(exc).__name__} at byte {f.tell()}",
                )
                return
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None or (wanted is not None and channel.topic not in wanted):
                    continue
                schema = schemas.get(channel.schema_id)
                yield LogMessage(
                    channel.topic,
                    schema.name if schema else "",
                    record.log_time,
                    record.publish_time,
                    record.data,
                    record.sequence,
                )


def is_complete(path: str | os.PathLike) -> bool:
    try:
        with open(path, "rb") as f:
            make_reader(f).get_summary()
        return True
    except Exception:
        return False


def read_log(
    path: str | os.PathLike,
    topics: Iterable[str] | None = None,
    result: ReadResult | None = None,
    ordered: bool = True,
) -> Iterator[LogMessage]:
    """Every message (of `topics`), in log-time order for a complete file (`ordered`; file order
    is 4-5x faster), in file order (the recorder writes in arrival order) for a killed writer's
    file."""
    path = Path(path)
    result = result if result is not None else ReadResult()
    if is_complete(path):
        yield from _indexed(path, topics, ordered)
    else:
        log.info("%s has no summary (its writer stopped early): scanning its complete chunks", path)
        yield from _linear(path, topics, result)


def read_metadata(path: str | os.PathLike) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Metadata):
                    out[record.name] = dict(record.metadata)
        except Exception:  # a cut-off file: what came before the cut
            pass
    return out


def read_schemas(path: str | os.PathLike) -> dict[str, dict[str, str | dict]]:
    """topic -> {"schema_name", "schema": dict, "message_encoding"} from a linear scan."""
    schemas: dict[int, Schema] = {}
    out: dict[str, dict] = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel) and record.topic not in out:
                    s = schemas.get(record.schema_id)
                    out[record.topic] = {
                        "schema_name": s.name if s else "",
                        "schema": json.loads(s.data) if s and s.encoding == SCHEMA_ENCODING else {},
                        "message_encoding": record.message_encoding,
                    }
        except Exception:
            pass
    return out


# ---------------------------------------------------------------------------- summary and recovery
@dataclass
class ChannelSummary:
    schema_name: str
    count: int = 0
    first_ns: int = 0
    last_ns: int = 0

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclass
class LogSummary:
    channels: dict[str, ChannelSummary] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = True
    stopped_at: str = ""  # where a cut-off file's scan stopped
    start_ns: int = 0
    end_ns: int = 0

    @property
    def messages(self) -> int:
        return sum(c.count for c in self.channels.values())


def summarize(path: str | os.PathLike) -> LogSummary:
    result = ReadResult()
    out = LogSummary(metadata=read_metadata(path))
    for msg in read_log(path, result=result, ordered=False):
        ch = out.channels.get(msg.topic)
        if ch is None:
            ch = out.channels[msg.topic] = ChannelSummary(msg.schema_name, first_ns=msg.log_time_ns)
        ch.count += 1
        ch.first_ns, ch.last_ns = (
            min(ch.first_ns, msg.log_time_ns),
            max(ch.last_ns, msg.log_time_ns),
        )
    out.complete, out.stopped_at = result.complete, result.stopped_at
    if out.channels:
        out.start_ns = min(c.first_ns for c in out.channels.values())
        out.end_ns = max(c.last_ns for c in out.channels.values())
    return out


def recover(src: str | os.PathLike, dst: str | os.PathLike) -> LogSummary:
    """Rewrite `src` (complete or cut off) as a complete indexed file `dst`: the same channels,
    schemas, metadata and every message that `read_log` finds."""
    if Path(src).resolve() == Path(dst).resolve():
        raise ValueError("dst: must not be the file being recovered")
    schemas = read_schemas(src)
    writer = LogWriter(dst, read_metadata(src))
    try:
        for msg in read_log(src):
            s = schemas.get(msg.topic, {"schema_name": msg.schema_name, "schema": {}})
            writer.write(
                msg.topic,
                msg.schema_name,
                s["schema"],
                msg.data,
                msg.log_time_ns,
                msg.publish_time_ns,
                msg.sequence,
            )
    finally:
        writer.close()
    return summarize(dst)
