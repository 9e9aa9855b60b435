"""The replay plan: which recorded messages of a log go out, under which key, and when (the
`Due` items of one pass). No I/O; the module doc of hybrid_arm.tools.replay says more.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from typing import NamedTuple

import msgpack

from hybrid_arm.tools.replay_options import (
    OptionError,
    Remapper,
    ReplayOptions,
    TopicFilter,
)

ALIVE_SCHEMA = "AliveEvent"
PUT, ALIVE, GONE = "put", "alive", "gone"
_UNSEEN = object()


class Due(NamedTuple):
    due_s: float  # wall seconds after the pass starts (log offset / rate; 0 at rate max)
    key: str  # where it goes, remapped
    payload: bytes  # as recorded (empty for alive/gone)
    kind: str = PUT  # put, alive, gone
    log_time_ns: int = 0  # when it was recorded
    offset_s: float = 0.0  # log seconds after the window's start (for progress)


def alive_state(data: bytes) -> bool | None:
    """The `alive` flag of a recorded AliveEvent payload, None when it does not decode."""
    try:
        obj = msgpack.unpackb(data, raw=False)
    except Exception:
        return None
    alive = obj.get("alive") if isinstance(obj, dict) else None
    return alive if isinstance(alive, bool) else None


def restamp(payload: bytes, shift_ns: int) -> bytes:
    """`payload` with its top-level `stamp_ns` moved by `shift_ns`; anything else (not msgpack,
    not a map, no integer `stamp_ns`) is returned unchanged."""
    try:
        obj = msgpack.unpackb(payload, raw=False)
    except Exception:
        return payload
    stamp = obj.get("stamp_ns") if isinstance(obj, dict) else None
    if not isinstance(stamp, int) or isinstance(stamp, bool):
        return payload
    obj["stamp_ns"] = max(0, stamp + shift_ns)
    return msgpack.packb(obj, use_bin_type=True)


class ReplayPlan:
    """What one pass over a log sends, and when. `log_start_ns` / `log_end_ns` are the first and
    last log times of the whole file (every channel): `--start` / `--end` count from the start.
    `alive_topics`: the file's AliveEvent channels; each pass then begins (due 0) by setting
    every one of them (that the filter keeps) to its state at the window's start, so a looped
    or windowed replay shows the tokens that were alive at that moment, and only those."""

    def __init__(
        self,
        options: ReplayOptions,
        log_start_ns: int,
        log_end_ns: int,
        alive_topics: Iterable[str] = (),
    ):
        self.options = options
        self.log_start_ns, self.log_end_ns = int(log_start_ns), int(max(log_end_ns, log_start_ns))
        self.window_start_ns = self.log_start_ns + round(options.start_s * 1e9)
        end = (
            self.log_end_ns
            if options.end_s is None
            else self.log_start_ns + round(options.end_s * 1e9)
        )
        self.window_end_ns = min(end, self.log_end_ns)
        self.wanted = TopicFilter(options.topics)
        self.remap = Remapper(options.remaps)
        self.alive_topics = tuple(t for t in alive_topics if self.wanted(t))
        self.skipped = 0  # AliveEvents whose payload did not decode

    @property
    def log_duration_s(self) -> float:
        return (self.log_end_ns - self.log_start_ns) / 1e9

    @property
    def duration_s(self) -> float:
        """Log seconds in the window."""
        return max(0, self.window_end_ns - self.window_start_ns) / 1e9

    @property
    def period_s(self) -> float:
        """Wall seconds of one pass (0 at rate max)."""
        return 0.0 if math.isinf(self.options.rate) else self.duration_s / self.options.rate

    def check_window(self) -> None:
        """OptionError when the window holds none of the log."""
        if self.window_start_ns > self.log_end_ns:
            raise OptionError(
                "--start",
                f"{self.options.start_s:g} s is past the log's end ({self.log_duration_s:.3f} s)",
            )

    def due_s(self, log_time_ns: int) -> float:
        if math.isinf(self.options.rate):
            return 0.0
        return (log_time_ns - self.window_start_ns) / 1e9 / self.options.rate

    def schedule(self, messages: Iterable, ordered: bool = True) -> Iterator[Due]:
        """The Due items of one pass, in the messages' order. `ordered`: the messages come in
        log-time order (a complete file), so reading stops after the window's end.

        Liveliness changes up to and including the window's start make the opening state,
        yielded (due 0) with the first message after the start: so a token that is alive at
        the end of one looped pass and at the start of the next simply stays."""
        start, end = self.window_start_ns, self.window_end_ns
        before: dict[str, bool] = {
            t: False for t in self.alive_topics
        }  # state at the window's start
        opened = False
        routes: dict[str, str | None] = {}  # topic -> its (remapped) key; None: filtered out
        rate = self.options.rate
        fast = math.isinf(rate)

        def opening() -> Iterator[Due]:
            for topic, alive in before.items():
                yield Due(0.0, self.remap(topic), b"", ALIVE if alive else GONE, start, 0.0)

        for msg in messages:  # the hot loop of a replay: one dict look-up per message
            t = msg.log_time_ns
            if t > end:
                if ordered:
                    break
                continue
            topic = msg.topic
            key = routes.get(topic, _UNSEEN)
            if key is _UNSEEN:
                key = routes[topic] = self.remap(topic) if self.wanted(topic) else None
            if key is None:
                continue
            if msg.schema_name == ALIVE_SCHEMA:
                state = alive_state(msg.data)
                if state is None:
                    self.skipped += 1
                    continue
                if t <= start:
                    before[topic] = state
                    continue
                kind, payload = ALIVE if state else GONE, b""
            else:
                if t < start:
                    continue
                kind, payload = PUT, msg.data
            if t > start and not opened:
                opened = True
                yield from opening()
            yield Due(
                0.0 if fast else (t - start) / 1e9 / rate, key, payload, kind, t, (t - start) / 1e9
            )
        if not opened:
            yield from opening()
