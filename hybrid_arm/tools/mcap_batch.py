"""A complete MCAP log read fast, for replay: chunk by chunk, each decompressed chunk's message
records decoded at once with `struct` (no record object per message), in log-time order.

The order is exactly mcap's own `iter_messages(log_time_order=True)`: log time, then the
chunk's offset in the file, then the record's place in its chunk. Chunks are taken by their
start time; a message is yielded once no chunk still to be read can hold an earlier one (its
log time is below the next chunk's start), so memory holds the overlapping chunks only.
The summary (schemas, channels, chunk indexes) comes from mcap's reader.
"""

from __future__ import annotations

import heapq
import os
import struct
from collections.abc import Iterable, Iterator
from typing import NamedTuple

from mcap.reader import make_reader

MESSAGE, CHUNK = 0x05, 0x06
_RECORD = struct.Struct("<BQ")  # opcode, length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length


class Recorded(NamedTuple):
    """One message as the replay needs it (the fields of common.mcaplog.LogMessage it reads)."""

    topic: str
    schema_name: str
    log_time_ns: int
    data: bytes


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.decompress(data, size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unsupported chunk compression {compression!r}")


def _chunk_records(f, offset: int) -> bytes:
    """The decompressed records of the chunk record at `offset`."""
    f.seek(offset)
    opcode, _ = _RECORD.unpack(f.read(_RECORD.size))
    if opcode != CHUNK:
        raise ValueError(f"no chunk at byte {offset} (opcode {opcode:#x})")
    _, _, size, _, name_len = _CHUNK.unpack(f.read(_CHUNK.size))
    compression = f.read(name_len).decode()
    (data_len,) = struct.unpack("<Q", f.read(8))
    return _decompress(compression, f.read(data_len), size)


def _messages(
    records: bytes, chunk_offset: int, channels: dict[int, tuple[str, str]]
) -> list[tuple]:
    """(log time, chunk offset, place, Recorded) of each message of `channels` in `records`."""
    out, pos, end, place = [], 0, len(records), 0
    unpack_record, unpack_message = _RECORD.unpack_from, _MESSAGE.unpack_from
    head, head_size = _RECORD.size, _MESSAGE.size
    while pos < end:
        opcode, length = unpack_record(records, pos)
        body = pos + head
        pos = body + length
        if opcode != MESSAGE:
            continue
        channel_id, _, log_time, _ = unpack_message(records, body)
        channel = channels.get(channel_id)
        if channel is not None:
            out.append(
                (
                    log_time,
                    chunk_offset,
                    place,
                    Recorded(channel[0], channel[1], log_time, records[body + head_size : pos]),
                )
            )
        place += 1
    out.sort()  # within a chunk by log time, then place (the recorder writes nearly in order)
    return out


def read_ordered(
    path: str | os.PathLike, topics: Iterable[str] | None = None, batch: int = 4096
) -> Iterator[list[Recorded]]:
    """Lists of up to about `batch` messages (of `topics`; None: all) of a complete MCAP file,
    in log-time order. ValueError for a file without a summary (use common.mcaplog.read_log)."""
    wanted = None if topics is None else set(topics)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        if summary is None:
            raise ValueError(f"{path}: no summary (its writer stopped early)")
        channels = {
            cid: (
                ch.topic,
                summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else "",
            )
            for cid, ch in summary.channels.items()
            if wanted is None or ch.topic in wanted
        }
        chunks = sorted(
            (
                c
                for c in summary.chunk_indexes
                if not c.message_index_offsets or channels.keys() & c.message_index_offsets.keys()
            ),
            key=lambda c: (c.message_start_time, c.chunk_start_offset),
        )
        pending: list[tuple] = []
        for i, chunk in enumerate(chunks):
            found = _messages(
                _chunk_records(f, chunk.chunk_start_offset), chunk.chunk_start_offset, channels
            )
            pending = list(heapq.merge(pending, found)) if pending else found
            horizon = chunks[i + 1].message_start_time if i + 1 < len(chunks) else None
            ready = len(pending) if horizon is None else _count_before(pending, horizon)
            for k in range(0, ready, batch):
                yield [item[3] for item in pending[k : min(k + batch, ready)]]
            pending = pending[ready:]


def _count_before(items: list[tuple], horizon: int) -> int:
    """How many of the sorted `items` have a log time below `horizon`."""
    lo, hi = 0, len(items)
    while lo < hi:
        mid = (lo + hi) // 2
        if items[mid][0] < horizon:
            lo = mid + 1
        else:
            hi = mid
    return lo
