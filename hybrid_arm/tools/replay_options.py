"""`armctl replay`'s options: the rate, the window, the key filter and the remaps, checked, with an
OptionError naming the option for anything wrong. No I/O.

Key expressions are Zenoh's own (`zenoh.KeyExpr`): `*` is one chunk, `**` any number of chunks
(also none), `$*` any part of one chunk; wildcards never match a verbatim chunk (one starting
with `@`). A `--topics` glob is taken in Zenoh's canonical form (`KeyExpr.autocanonize`:
`**/**` -> `**`, `**/*` -> `*/**`, `$*$*` -> `$*`); a recorded key is kept when a glob
`includes` it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass

import zenoh

RATE_MAX_WORDS = ("max", "inf", "infinity")
#: Zenoh's message: "Invalid Key Expr `KEY`: WHY at SOURCE.rs:LINE." -> WHY
_ZENOH_WHY = re.compile(r"^Invalid Key Expr `.*`: (?P<why>.*?)(?: at \S+\.rs:\d+)?\.?$", re.S)


class OptionError(ValueError):
    """A bad command-line option; str() is `OPTION: what was expected`."""

    def __init__(self, option: str, message: str):
        super().__init__(f"{option}: {message}")
        self.option, self.message = option, message


# ---------------------------------------------------------------------------- key expressions
def _why(exc: Exception) -> str:
    found = _ZENOH_WHY.match(str(exc))
    return found.group("why") if found else str(exc)


def key_expr(option: str, key: str, wildcards: bool = False) -> zenoh.KeyExpr:
    """`key` as Zenoh's canonical KeyExpr, wildcards only when `wildcards`; else an OptionError
    naming `option` and saying what Zenoh found wrong."""
    if not isinstance(key, str) or not key:
        raise OptionError(option, "expected a key expression, got an empty one")
    try:
        expr = zenoh.KeyExpr.autocanonize(key)
    except zenoh.ZError as exc:
        raise OptionError(option, f"{key!r}: {_why(exc)}") from None
    if not wildcards and "*" in str(expr):
        raise OptionError(option, f"{key!r}: wildcards are not allowed here")
    return expr


def check_key(option: str, key: str, wildcards: bool = False) -> str:
    """`key` if it is a well-formed key expression (with `*`, `**`, `$*` when `wildcards`)."""
    key_expr(option, key, wildcards)
    return key


def canonical_glob(glob: str) -> str:
    """Zenoh's canonical form of a valid glob."""
    return str(zenoh.KeyExpr.autocanonize(glob))


def glob_match(glob: str, key: str) -> bool:
    """Whether the concrete key expression `key` matches `glob` (False for a `key` that is not a
    key expression at all)."""
    try:
        return zenoh.KeyExpr(glob).includes(zenoh.KeyExpr(key))
    except zenoh.ZError:
        return False


class TopicFilter:
    """Keeps the keys matching any of `globs` (every key when there is none); cached per key."""

    def __init__(self, globs: Iterable[str] = ()):
        self.globs = tuple(globs)
        self._exprs = tuple(zenoh.KeyExpr.autocanonize(g) for g in self.globs)
        self._cache: dict[str, bool] = {}

    def __call__(self, key: str) -> bool:
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache[key] = not self._exprs or self._matches(key)
        return hit

    def _matches(self, key: str) -> bool:
        try:
            concrete = zenoh.KeyExpr(key)
        except zenoh.ZError:  # a recorded topic that is no key expression: nothing to put it on
            return False
        return any(glob.includes(concrete) for glob in self._exprs)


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
                    out = new + key[len(old) :]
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
    rate: float = 1.0  # x real time; math.inf: as fast as possible
    start_s: float = 0.0  # window, seconds from the log's start
    end_s: float | None = None  # inclusive; None: the log's end
    topics: tuple[str, ...] = ()  # canonical globs on the recorded keys; () keeps all
    remaps: tuple[tuple[str, str], ...] = ()  # (OLD, NEW) key prefixes
    loop: bool = False
    restamp: bool = False

    def __post_init__(self) -> None:
        if not (self.rate > 0):
            raise OptionError("--rate", f"must be > 0, got {self.rate!r}")
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise OptionError(
                "--start", f"must be a finite number of seconds >= 0, got {self.start_s!r}"
            )
        if self.end_s is not None:
            if not (math.isfinite(self.end_s) and self.end_s >= 0):
                raise OptionError(
                    "--end", f"must be a finite number of seconds >= 0, got {self.end_s!r}"
                )
            if self.end_s <= self.start_s:
                raise OptionError(
                    "--end", f"must be after --start ({self.end_s:g} s <= {self.start_s:g} s)"
                )


def make_options(
    rate: str | float = "1",
    start: str | float | None = None,
    end: str | float | None = None,
    topics: Iterable[str] | None = None,
    remaps: Iterable[str] | None = None,
    loop: bool = False,
    restamp: bool = False,
) -> ReplayOptions:
    """ReplayOptions from command-line strings; an OptionError names the bad option."""
    globs = tuple(str(key_expr("--topics", g.strip(), wildcards=True)) for g in (topics or ()))
    pairs = tuple(parse_remap(r) for r in (remaps or ()))
    olds = [old for old, _ in pairs]
    for old in olds:
        if olds.count(old) > 1:
            raise OptionError("--remap", f"{old!r} is remapped twice")
    start_s = parse_seconds("--start", start)
    return ReplayOptions(
        rate=parse_rate(rate),
        start_s=0.0 if start_s is None else start_s,
        end_s=parse_seconds("--end", end),
        topics=globs,
        remaps=pairs,
        loop=loop,
        restamp=restamp,
    )
