"""The core of `armctl replay`: which recorded messages go out, under which key, and when.

No I/O here. A `ReplayPlan` turns a log's messages (anything with `topic`, `schema_name`,
`log_time_ns` and `data`, e.g. `common.mcaplog.LogMessage`) into `Due` items:
`(due_s, key, payload, kind)`, `due_s` being seconds after the start of a pass at the chosen
rate, `key` the (remapped) key expression, `kind` one of

- `put`: publish `payload` on `key`;
- `alive` / `gone`: declare / undeclare the liveliness token `key` (recorded `AliveEvent`s).

`run()` paces the items of one or more passes against a monotonic clock (absolute due times:
an oversleep delays one message, never the ones after it) and hands them to a `Sink`; the
clock, the sleep and the sink are arguments, so the pacing is testable with a fake clock.
`rate=math.inf` (`--rate max`) sends everything as fast as the sink takes it, which is how a
benchmark measures replay speed:

    stats = run(ReplayPlan(ReplayOptions(rate=math.inf), start_ns, end_ns), lambda: read_log(path), sink)
    stats.speed          # log seconds replayed per wall second

Key-expression globs follow Zenoh: `*` is one chunk, `**` any number of chunks (also none),
`$*` any part of one chunk; wildcards never match a verbatim chunk (one starting with `@`).
"""
from __future__ import annotations

import itertools
import math
import re
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable, Iterable, Iterator, NamedTuple, Protocol

import msgpack

ALIVE_SCHEMA = "AliveEvent"
PUT, ALIVE, GONE = "put", "alive", "gone"
PROGRESS_EVERY_S = 0.1        # on_progress is called at most this often (wall time)
RATE_MAX_WORDS = ("max", "inf", "infinity")


class OptionError(ValueError):
    """A bad command-line option; str() is `OPTION: what was expected`."""

    def __init__(self, option: str, message: str):
        super().__init__(f"{option}: {message}")
        self.option, self.message = option, message


# ---------------------------------------------------------------------------- key expressions
_FORBIDDEN = set("#?")


def check_key(option: str, key: str, wildcards: bool = False) -> str:
    """`key` if it is a well-formed key expression (with `*`, `**`, `$*` when `wildcards`),
    else an OptionError naming `option`."""
    if not isinstance(key, str) or not key:
        raise OptionError(option, "expected a key expression, got an empty one")
    bad = sorted(_FORBIDDEN & set(key))
    if bad:
        raise OptionError(option, f"{key!r}: '{bad[0]}' is not allowed in a key expression")
    if key.startswith("/") or key.endswith("/") or "//" in key:
        raise OptionError(option, f"{key!r}: empty chunks (leading, trailing or double '/') are not allowed")
    for chunk in key.split("/"):
        if not wildcards:
            if "*" in chunk or "$" in chunk:
                raise OptionError(option, f"{key!r}: wildcards are not allowed here")
            continue
        if chunk in ("*", "**"):
            continue
        rest = chunk.replace("$*", "")
        if "$" in rest:
            raise OptionError(option, f"{key!r}: '$' is only allowed in '$*'")
        if "*" in rest:
            raise OptionError(option, f"{key!r}: '*' must be a whole chunk ('*', '**') or part of '$*'")
    return key


def canonical_glob(glob: str) -> str:
    """Zenoh's canonical form of a valid glob: `$*$*` -> `$*`, a chunk `$*` -> `*`,
    `**/**` -> `**`, `**/*` -> `*/**`."""
    chunks = []
    for chunk in glob.split("/"):
        while "$*$*" in chunk:
            chunk = chunk.replace("$*$*", "$*")
        chunks.append("*" if chunk == "$*" else chunk)
    changed = True
    while changed:
        changed = False
        for i in range(len(chunks) - 1):
            a, b = chunks[i], chunks[i + 1]
            if a == "**" and b == "**":
                del chunks[i + 1]
                changed = True
                break
            if a == "**" and b == "*":
                chunks[i], chunks[i + 1] = "*", "**"
                changed = True
                break
    return "/".join(chunks)


@lru_cache(maxsize=1024)
def _chunk_regex(chunk: str) -> re.Pattern:
    return re.compile("".join(".*" if i % 2 else re.escape(part)
                              for i, part in enumerate(_split_keep(chunk))) + r"\Z", re.S)


def _split_keep(chunk: str) -> list[str]:
    """'a$*b' -> ['a', '$*', 'b'] (literal, wildcard, literal, ...)."""
    out: list[str] = []
    for i, part in enumerate(chunk.split("$*")):
        if i:
            out.append("$*")
        out.append(part)
    return out


def _chunk_matches(pattern: str, chunk: str) -> bool:
    if pattern == chunk:
        return True
    if chunk.startswith("@"):            # verbatim chunks match only themselves
        return False
    if pattern == "*":
        return True
    if "$*" in pattern:
        return _chunk_regex(pattern).match(chunk) is not None
    return False


def glob_match(glob: str, key: str) -> bool:
    """Whether the concrete key expression `key` matches `glob` (Zenoh semantics)."""
    pat, chunks = glob.split("/"), key.split("/")
    memo: dict[tuple[int, int], bool] = {}

    def match(i: int, j: int) -> bool:
        found = memo.get((i, j))
        if found is not None:
            return found
        if i == len(pat):
            result = j == len(chunks)
        elif pat[i] == "**":
            # none of the rest, or swallow one more non-verbatim chunk
            result = match(i + 1, j) or (j < len(chunks) and not chunks[j].startswith("@") and match(i, j + 1))
        else:
            result = j < len(chunks) and _chunk_matches(pat[i], chunks[j]) and match(i + 1, j + 1)
        memo[(i, j)] = result
        return result

    return match(0, 0)


class TopicFilter:
    """Keeps the keys matching any of `globs` (every key when there is none); cached per key."""

    def __init__(self, globs: Iterable[str] = ()):
        self.globs = tuple(globs)
        self._cache: dict[str, bool] = {}

    def __call__(self, key: str) -> bool:
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache[key] = not self.globs or any(glob_match(g, key) for g in self.globs)
        return hit


def parse_remap(text: str) -> tuple[str, str]:
    """'OLD=NEW' -> (OLD, NEW): plain key expressions (no wildcards), surrounding '/' stripped."""
    old, sep, new = text.partition("=")
    if not sep:
        raise OptionError("--remap", f"expected OLD=NEW, got {text!r}")
    old, new = old.strip().strip("/"), new.strip().strip("/")
    if not old or not new:
        raise OptionError("--remap", f"expected OLD=NEW with both sides non-empty, got {text!r}")
    return check_key("--remap", old), check_key("--remap", new)


class Remapper:
    """Replaces a key prefix, chunk-wise: ('arm', 'replay/arm') maps `arm/state/joints` to
    `replay/arm/state/joints` and `arm` to `replay/arm`, but leaves `armx/y` alone. The longest
    matching OLD wins. Cached per key."""

    def __init__(self, pairs: Iterable[tuple[str, str]] = ()):
        self.pairs = sorted(pairs, key=lambda p: -len(p[0].split("/")))
        self._cache: dict[str, str] = {}

    def __call__(self, key: str) -> str:
        out = self._cache.get(key)
        if out is None:
            out = key
            for old, new in self.pairs:
                if key == old or key.startswith(old + "/"):
                    out = new + key[len(old):]
                    break
            self._cache[key] = out
        return out


# ---------------------------------------------------------------------------- options
def parse_rate(text: str | float) -> float:
    """'2', '0.5' -> float > 0; 'max' (or 'inf') -> math.inf: as fast as possible."""
    if isinstance(text, str) and text.strip().lower() in RATE_MAX_WORDS:
        return math.inf
    try:
        rate = float(text)
    except (TypeError, ValueError):
        raise OptionError("--rate", f"expected a number > 0 or 'max', got {text!r}") from None
    if math.isnan(rate) or rate <= 0:
        raise OptionError("--rate", f"must be > 0 (or 'max'), got {text!r}")
    return rate


def parse_seconds(option: str, text: str | float | None) -> float | None:
    if text is None:
        return None
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise OptionError(option, f"expected seconds from the log's start, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise OptionError(option, f"must be a finite number of seconds >= 0, got {text!r}")
    return value


@dataclass(frozen=True)
class ReplayOptions:
    rate: float = 1.0                                   # x real time; math.inf: as fast as possible
    start_s: float = 0.0                                # window, seconds from the log's start
    end_s: float | None = None                          # inclusive; None: the log's end
    topics: tuple[str, ...] = ()                        # globs on the recorded keys; () keeps all
    remaps: tuple[tuple[str, str], ...] = ()            # (OLD, NEW) key prefixes
    loop: bool = False
    restamp: bool = False

    def __post_init__(self) -> None:
        if not (self.rate > 0):
            raise OptionError("--rate", f"must be > 0, got {self.rate!r}")
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise OptionError("--start", f"must be a finite number of seconds >= 0, got {self.start_s!r}")
        if self.end_s is not None:
            if not (math.isfinite(self.end_s) and self.end_s >= 0):
                raise OptionError("--end", f"must be a finite number of seconds >= 0, got {self.end_s!r}")
            if self.end_s <= self.start_s:
                raise OptionError("--end", f"must be after --start ({self.end_s:g} s <= {self.start_s:g} s)")


def make_options(rate: str | float = "1", start: str | float | None = None, end: str | float | None = None,
                 topics: Iterable[str] | None = None, remaps: Iterable[str] | None = None,
                 loop: bool = False, restamp: bool = False) -> ReplayOptions:
    """ReplayOptions from command-line strings; an OptionError names the bad option."""
    globs = tuple(canonical_glob(check_key("--topics", g.strip(), wildcards=True)) for g in (topics or ()))
    pairs = tuple(parse_remap(r) for r in (remaps or ()))
    olds = [old for old, _ in pairs]
    for old in olds:
        if olds.count(old) > 1:
            raise OptionError("--remap", f"{old!r} is remapped twice")
    start_s = parse_seconds("--start", start)
    return ReplayOptions(rate=parse_rate(rate), start_s=0.0 if start_s is None else start_s,
                         end_s=parse_seconds("--end", end), topics=globs, remaps=pairs, loop=loop, restamp=restamp)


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

        def opening() -> Iterator[Due]:
            for topic, alive in before.items():
                yield Due(0.0, self.remap(topic), b"", ALIVE if alive else GONE, start, 0.0)

        for msg in messages:
            t = msg.log_time_ns
            if t > end:
                if ordered:
                    break
                continue
            topic = msg.topic
            if not self.wanted(topic):
                continue
            is_alive = msg.schema_name == ALIVE_SCHEMA
            state = alive_state(msg.data) if is_alive else None
            if is_alive and state is None:
                self.skipped += 1
                continue
            if t <= start:
                if is_alive:
                    before[topic] = state
                    continue
                if t < start:
                    continue
            elif not opened:
                opened = True
                yield from opening()
            offset_s = (t - start) / 1e9
            if is_alive:
                yield Due(self.due_s(t), self.remap(topic), b"", ALIVE if state else GONE, t, offset_s)
            else:
                yield Due(self.due_s(t), self.remap(topic), msg.data, PUT, t, offset_s)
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


def _primed(items: Iterator[Due]) -> Iterator[Due]:
    """`items` with its first element already read (opening a file, decompressing its first
    chunk), so that this cost falls before the pass's clock starts rather than on its first item."""
    first = next(items, None)
    return iter(()) if first is None else itertools.chain((first,), items)


def run(plan: ReplayPlan, messages: Callable[[], Iterable], sink: Sink, *, ordered: bool = True,
        clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], object] = time.sleep,
        wall_ns: Callable[[], int] = time.time_ns, on_progress: Callable[[float, int], object] | None = None,
        should_stop: Callable[[], bool] | None = None, stats: ReplayStats | None = None,
        max_passes: int | None = None) -> ReplayStats:
    """Replay `plan` (once, or until stopped with `options.loop`); `messages()` gives one pass's
    log messages. Pass k starts at t0 + k * period: due times are absolute, so neither a late
    wake-up nor a slow sink shifts what follows. `should_stop` is checked before each item;
    KeyboardInterrupt propagates, with `stats` (pass your own to read it then) up to date.
    `on_progress(offset_s, pass_index)` is called at most every PROGRESS_EVERY_S."""
    stats = stats if stats is not None else ReplayStats()
    opts = plan.options
    fast = math.isinf(opts.rate)
    period = plan.period_s
    upcoming = _primed(plan.schedule(messages(), ordered=ordered))   # the file is open before t0
    t0 = clock()
    last_progress = -math.inf
    tokens: set[str] = stats.tokens
    k = 0
    offset = 0.0             # log seconds into the current pass
    done_s = 0.0             # log seconds of the passes completed
    try:
        while True:
            pass_t0 = t0 + k * period
            wall0 = wall_ns() + round((pass_t0 - clock()) * 1e9)      # wall clock at the pass's t0
            offset = 0.0
            items, upcoming = upcoming, None
            for due in items:
                if should_stop is not None and should_stop():
                    stats.interrupted = True
                    return stats
                if not fast:
                    target = pass_t0 + due.due_s
                    wait = target - clock()
                    if wait > 0:
                        sleep(wait)
                    late = clock() - target
                    if late > stats.late_max_s:
                        stats.late_max_s = late
                    if late > stats.LATE_S:
                        stats.late_items += 1
                if due.kind == PUT:
                    payload = due.payload
                    if opts.restamp:     # to the wall time it is due at (sent at, at rate max)
                        now_ns = wall_ns() if fast else wall0 + round(due.due_s * 1e9)
                        payload = restamp(payload, now_ns - due.log_time_ns)
                    sink.put(due.key, payload)
                    stats.published += 1
                elif due.kind == ALIVE:
                    if due.key not in tokens:
                        sink.alive(due.key)
                        tokens.add(due.key)
                        stats.liveliness += 1
                elif due.key in tokens:
                    sink.gone(due.key)
                    tokens.discard(due.key)
                    stats.liveliness += 1
                offset = due.offset_s
                if on_progress is not None:
                    now = clock()
                    if now - last_progress >= PROGRESS_EVERY_S:
                        last_progress = now
                        on_progress(offset, k)
            if opts.loop:          # a looped pass lasts its whole window, even if its last message is earlier
                if max_passes is None or k + 1 < max_passes:
                    upcoming = _primed(plan.schedule(messages(), ordered=ordered))
                if not fast:
                    wait = pass_t0 + period - clock()
                    if wait > 0:
                        sleep(wait)
                offset = plan.duration_s
            done_s, offset = done_s + offset, 0.0
            stats.passes += 1
            k += 1
            if on_progress is not None:
                on_progress(plan.duration_s, k - 1)
            if not opts.loop or (max_passes is not None and k >= max_passes):
                return stats
    finally:
        stats.replayed_s = done_s + offset
        stats.wall_s = clock() - t0
        stats.skipped = plan.skipped
