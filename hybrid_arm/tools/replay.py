"""The core of `armctl replay`: which recorded messages go out, under which key, and when.

No I/O here. A `ReplayPlan` turns a log's messages (anything with `topic`, `schema_name`,
`log_time_ns` and `data`, e.g. `common.mcaplog.LogMessage`) into `Due` items:
`(due_s, key, payload, kind)`, `due_s` being seconds after the start of a pass at the chosen
rate, `key` the (remapped) key expression, `kind` one of

- `put`: publish `payload` on `key`;
- `alive` / `gone`: declare / undeclare the liveliness token `key` (recorded `AliveEvent`s).

A `Pacer` paces the items of one or more passes against a `Clock` (absolute due times: an
oversleep delays one message, never the ones after it) and hands them to a `Sink`; the clock
and the sink are arguments, so the pacing is testable with a fake clock. `rate=math.inf`
(`--rate max`) sends everything as fast as the sink takes it, which is how a benchmark
measures replay speed:

    stats = run(ReplayPlan(ReplayOptions(rate=math.inf), start_ns, end_ns), lambda: read_log(path), sink)
    stats.speed          # log seconds replayed per wall second

The options (rate, window, Zenoh key-expression filter, remaps) are hybrid_arm.tools.replay_options.
"""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator, NamedTuple, Protocol

import msgpack

from hybrid_arm.tools.replay_options import (OptionError, Remapper, ReplayOptions, TopicFilter,
                                             canonical_glob, check_key, glob_match, make_options, parse_rate,
                                             parse_remap, parse_seconds)

ALIVE_SCHEMA = "AliveEvent"
PUT, ALIVE, GONE = "put", "alive", "gone"
PROGRESS_EVERY_S = 0.1        # on_progress is called at most this often (wall time)
_UNSEEN = object()
__all__ = ["ALIVE", "ALIVE_SCHEMA", "GONE", "PUT", "Clock", "CountingSink", "Due", "OptionError", "Pacer",
           "Remapper", "ReplayOptions", "ReplayPlan", "ReplayStats", "Sink", "TopicFilter", "alive_state",
           "canonical_glob", "check_key", "glob_match", "make_options", "parse_rate", "parse_remap",
           "parse_seconds", "restamp", "run"]


# ---------------------------------------------------------------------------- the plan
class Due(NamedTuple):
    due_s: float            # wall seconds after the pass starts (log offset / rate; 0 at rate max)
    key: str                # where it goes, remapped
    payload: bytes          # as recorded (empty for alive/gone)
    kind: str = PUT         # put, alive, gone
    log_time_ns: int = 0    # when it was recorded
    offset_s: float = 0.0   # log seconds after the window's start (for progress)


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

    def __init__(self, options: ReplayOptions, log_start_ns: int, log_end_ns: int,
                 alive_topics: Iterable[str] = ()):
        self.options = options
        self.log_start_ns, self.log_end_ns = int(log_start_ns), int(max(log_end_ns, log_start_ns))
        self.window_start_ns = self.log_start_ns + round(options.start_s * 1e9)
        end = self.log_end_ns if options.end_s is None else self.log_start_ns + round(options.end_s * 1e9)
        self.window_end_ns = min(end, self.log_end_ns)
        self.wanted = TopicFilter(options.topics)
        self.remap = Remapper(options.remaps)
        self.alive_topics = tuple(t for t in alive_topics if self.wanted(t))
        self.skipped = 0          # AliveEvents whose payload did not decode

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
            raise OptionError("--start", f"{self.options.start_s:g} s is past the log's end "
                                         f"({self.log_duration_s:.3f} s)")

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
        before: dict[str, bool] = {t: False for t in self.alive_topics}   # state at the window's start
        opened = False
        routes: dict[str, str | None] = {}      # topic -> its (remapped) key; None: filtered out
        rate = self.options.rate
        fast = math.isinf(rate)

        def opening() -> Iterator[Due]:
            for topic, alive in before.items():
                yield Due(0.0, self.remap(topic), b"", ALIVE if alive else GONE, start, 0.0)

        for msg in messages:           # the hot loop of a replay: one dict look-up per message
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
            yield Due(0.0 if fast else (t - start) / 1e9 / rate, key, payload, kind, t, (t - start) / 1e9)
        if not opened:
            yield from opening()


# ---------------------------------------------------------------------------- pacing
class Sink(Protocol):
    def put(self, key: str, payload: bytes) -> None: ...
    def alive(self, key: str) -> None: ...
    def gone(self, key: str) -> None: ...


class CountingSink:
    """A sink that only counts (and keeps the declared tokens): measures the core alone."""

    def __init__(self):
        self.puts, self.tokens = 0, set()

    def put(self, key: str, payload: bytes) -> None:
        self.puts += 1

    def alive(self, key: str) -> None:
        self.tokens.add(key)

    def gone(self, key: str) -> None:
        self.tokens.discard(key)


@dataclass
class ReplayStats:
    published: int = 0          # puts
    liveliness: int = 0         # token declarations and undeclarations sent to the sink
    passes: int = 0             # passes completed
    replayed_s: float = 0.0     # log seconds covered (all passes)
    wall_s: float = 0.0
    late_max_s: float = 0.0     # the latest any item went out after its due time
    late_items: int = 0         # items that went out more than LATE_S after their due time
    skipped: int = 0            # AliveEvents that did not decode
    interrupted: bool = False
    tokens: set = field(default_factory=set)   # alive at the end

    LATE_S = 0.005

    @property
    def speed(self) -> float:
        """Achieved speed, log seconds per wall second (a multiple of real time)."""
        return self.replayed_s / self.wall_s if self.wall_s > 0 else math.inf


@dataclass(frozen=True)
class Clock:
    """Where the pacing reads the time: monotonic seconds and a sleep for the schedule, the
    wall clock (ns) for `--restamp`."""
    monotonic: Callable[[], float] = time.monotonic
    sleep: Callable[[float], object] = time.sleep
    wall_ns: Callable[[], int] = time.time_ns


def _primed(items: Iterator[Due]) -> Iterator[Due]:
    """`items` with its first element already read (opening a file, decompressing its first
    chunk), so that this cost falls before the pass's clock starts rather than on its first item."""
    first = next(items, None)
    return iter(()) if first is None else itertools.chain((first,), items)


class Pacer:
    """Sends a plan's passes to a sink on time. Pass k starts at t0 + k * period: due times are
    absolute, so neither a late wake-up nor a slow sink shifts what follows. `should_stop` is
    checked before each item; KeyboardInterrupt propagates, with `stats` (pass your own to read
    it then) up to date. `on_progress(offset_s, pass_index)` is called at most every
    PROGRESS_EVERY_S."""

    def __init__(self, plan: ReplayPlan, sink: Sink, clock: Clock = Clock(), *,
                 on_progress: Callable[[float, int], object] | None = None,
                 should_stop: Callable[[], bool] | None = None, stats: ReplayStats | None = None):
        self.plan, self.sink, self.clock = plan, sink, clock
        self.on_progress, self.should_stop = on_progress, should_stop
        self.stats = stats if stats is not None else ReplayStats()
        self.fast = math.isinf(plan.options.rate)
        self._last_progress = -math.inf
        self._offset = 0.0          # log seconds into the current pass

    def run(self, messages: Callable[[], Iterable], ordered: bool = True,
            max_passes: int | None = None) -> ReplayStats:
        """Replay once, or until stopped (or `max_passes`) with `options.loop`; `messages()`
        gives one pass's log messages."""
        plan, stats, clock = self.plan, self.stats, self.clock
        loop, period = plan.options.loop, plan.period_s
        upcoming = _primed(plan.schedule(messages(), ordered=ordered))   # the file is open before t0
        t0 = clock.monotonic()
        done_s, k = 0.0, 0           # log seconds of the passes completed, passes begun
        try:
            while True:
                pass_t0 = t0 + k * period
                if not self._pass(upcoming, pass_t0, k):
                    stats.interrupted = True
                    return stats
                more = loop and (max_passes is None or k + 1 < max_passes)
                upcoming = _primed(plan.schedule(messages(), ordered=ordered)) if more else iter(())
                done_s += self._end_pass(pass_t0 + period, k)
                k += 1
                if not more:
                    return stats
        finally:
            stats.replayed_s = done_s + self._offset
            stats.wall_s = clock.monotonic() - t0
            stats.skipped = plan.skipped

    def _pass(self, items: Iterator[Due], pass_t0: float, k: int) -> bool:
        """One pass's items; False when `should_stop` said so."""
        wall0 = self.clock.wall_ns() + round((pass_t0 - self.clock.monotonic()) * 1e9)   # wall time at t0
        self._offset = 0.0
        should_stop, on_progress, stats = self.should_stop, self.on_progress, self.stats
        put = self.sink.put
        plain = self.fast and not self.plan.options.restamp     # a put goes out as it is, at once
        for due in items:
            if should_stop is not None and should_stop():
                return False
            if plain and due.kind == PUT:
                put(due.key, due.payload)
                stats.published += 1
            else:
                if not self.fast:
                    self._wait_for(pass_t0 + due.due_s)
                self._emit(due, wall0)
            self._offset = due.offset_s
            if on_progress is not None:
                now = self.clock.monotonic()
                if now - self._last_progress >= PROGRESS_EVERY_S:
                    self._last_progress = now
                    on_progress(self._offset, k)
        return True

    def _wait_for(self, target: float) -> None:
        clock, stats = self.clock, self.stats
        wait = target - clock.monotonic()
        if wait > 0:
            clock.sleep(wait)
        late = clock.monotonic() - target
        if late > stats.late_max_s:
            stats.late_max_s = late
        if late > stats.LATE_S:
            stats.late_items += 1

    def _emit(self, due: Due, wall0: int) -> None:
        stats, tokens = self.stats, self.stats.tokens
        if due.kind == PUT:
            payload = due.payload
            if self.plan.options.restamp:     # to the wall time it is due at (sent at, at rate max)
                now_ns = self.clock.wall_ns() if self.fast else wall0 + round(due.due_s * 1e9)
                payload = restamp(payload, now_ns - due.log_time_ns)
            self.sink.put(due.key, payload)
            stats.published += 1
        elif due.kind == ALIVE:
            if due.key not in tokens:
                self.sink.alive(due.key)
                tokens.add(due.key)
                stats.liveliness += 1
        elif due.key in tokens:
            self.sink.gone(due.key)
            tokens.discard(due.key)
            stats.liveliness += 1

    def _end_pass(self, pass_end: float, k: int) -> float:
        """Close pass k: a looped pass lasts its whole window, even if its last message is
        earlier. The log seconds it covered."""
        covered = self._offset
        if self.plan.options.loop:
            if not self.fast:
                wait = pass_end - self.clock.monotonic()
                if wait > 0:
                    self.clock.sleep(wait)
            covered = self.plan.duration_s
        self._offset = 0.0
        self.stats.passes += 1
        if self.on_progress is not None:
            self.on_progress(self.plan.duration_s, k)
        return covered


def run(plan: ReplayPlan, messages: Callable[[], Iterable], sink: Sink, *, ordered: bool = True,
        clock: Clock = Clock(), max_passes: int | None = None, **pacer_options) -> ReplayStats:
    """`Pacer(plan, sink, clock, **pacer_options).run(messages, ordered, max_passes)`."""
    return Pacer(plan, sink, clock, **pacer_options).run(messages, ordered=ordered, max_passes=max_passes)
