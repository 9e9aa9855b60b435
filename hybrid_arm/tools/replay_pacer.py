"""The replay pacing: a plan's passes handed to a sink on time against a clock (absolute due
times), and the statistics of a run. No I/O of its own: the clock and the sink are arguments.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Protocol

from hybrid_arm.tools.replay_plan import ALIVE, PUT, Due, ReplayPlan, restamp

PROGRESS_EVERY_S = 0.1  # on_progress is called at most this often (wall time)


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
    published: int = 0  # puts
    liveliness: int = 0  # token declarations and undeclarations sent to the sink
    passes: int = 0  # passes completed
    replayed_s: float = 0.0  # log seconds covered (all passes)
    wall_s: float = 0.0
    late_max_s: float = 0.0  # the latest any item went out after its due time
    late_items: int = 0  # items that went out more than LATE_S after their due time
    skipped: int = 0  # AliveEvents that did not decode
    interrupted: bool = False
    tokens: set = field(default_factory=set)  # alive at the end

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

    def __init__(
        self,
        plan: ReplayPlan,
        sink: Sink,
        clock: Clock = Clock(),
        *,
        on_progress: Callable[[float, int], object] | None = None,
        should_stop: Callable[[], bool] | None = None,
        stats: ReplayStats | None = None,
    ):
        self.plan, self.sink, self.clock = plan, sink, clock
        self.on_progress, self.should_stop = on_progress, should_stop
        self.stats = stats if stats is not None else ReplayStats()
        self.fast = math.isinf(plan.options.rate)
        self._last_progress = -math.inf
        self._offset = 0.0  # log seconds into the current pass

    def run(
        self, messages: Callable[[], Iterable], ordered: bool = True, max_passes: int | None = None
    ) -> ReplayStats:
        """Replay once, or until stopped (or `max_passes`) with `options.loop`; `messages()`
        gives one pass's log messages."""
        plan, stats, clock = self.plan, self.stats, self.clock
        loop, period = plan.options.loop, plan.period_s
        upcoming = _primed(plan.schedule(messages(), ordered=ordered))  # the file is open before t0
        t0 = clock.monotonic()
        done_s, k = 0.0, 0  # log seconds of the passes completed, passes begun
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
        # The wall time at t0.
        wall0 = self.clock.wall_ns() + round((pass_t0 - self.clock.monotonic()) * 1e9)
        self._offset = 0.0
        should_stop, on_progress, stats = self.should_stop, self.on_progress, self.stats
        put = self.sink.put
        plain = self.fast and not self.plan.options.restamp  # a put goes out as it is, at once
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
            if self.plan.options.restamp:  # to the wall time it is due at (sent at, at rate max)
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


def run(
    plan: ReplayPlan,
    messages: Callable[[], Iterable],
    sink: Sink,
    *,
    ordered: bool = True,
    clock: Clock = Clock(),
    max_passes: int | None = None,
    **pacer_options,
) -> ReplayStats:
    """`Pacer(plan, sink, clock, **pacer_options).run(messages, ordered, max_passes)`."""
    return Pacer(plan, sink, clock, **pacer_options).run(
        messages, ordered=ordered, max_passes=max_passes
    )
