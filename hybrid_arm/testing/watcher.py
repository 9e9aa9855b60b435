"""The subscribe-and-wait watcher every stack test and benchmark needs: subscribe to some keys,
keep the newest value of each (and, if asked, their history), wait for a predicate on them
with a timeout that names what was awaited and what was last seen."""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import zenoh

from common.messages import unpack

Decoder = Callable[[bytes], Any]
#: How much of each last value a timeout message shows.
SHOWN_CHARS = 300


@dataclass(frozen=True)
class Topic:
    """A key to watch: how its payloads decode, and how many values to keep (0: only the newest,
    None: every one; `Watcher.history`)."""

    key: str
    decode: Decoder = unpack
    keep: int | None = 0


def _topic(spec: str | tuple | Topic) -> Topic:
    if isinstance(spec, Topic):
        return spec
    if isinstance(spec, str):
        return Topic(spec)
    return Topic(*spec)


class Watcher:
    """`Watcher(session, *keys)`: each key a key expression (payloads msgpack-decoded to dicts),
    a `(key, decode[, keep])` tuple (e.g. `(keys.state_joints, JointState.from_bytes)`) or a
    `Topic`. Values are filed under the key as given, also for wildcard expressions.

    `wait(predicate, timeout_s, what)` calls `predicate(self)` under the watcher's lock each time
    a value arrives; on timeout it raises AssertionError naming `what` and the last values.
    Subclasses keep their own views of the stream in `on_value` (called under the lock) and add
    context to failures in `describe`."""

    def __init__(self, session: zenoh.Session, *keys: str | tuple | Topic):
        self.cond = threading.Condition()
        self.topics = {t.key: t for t in map(_topic, keys)}
        self._latest: dict[str, Any] = {}
        self._counts: dict[str, int] = dict.fromkeys(self.topics, 0)
        self._history: dict[str, collections.deque] = {
            key: collections.deque(maxlen=t.keep) for key, t in self.topics.items() if t.keep != 0
        }
        self.subs = [
            session.declare_subscriber(key, self._callback(t)) for key, t in self.topics.items()
        ]

    def _callback(self, topic: Topic) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            value = topic.decode(sample.payload.to_bytes())
            with self.cond:
                self._latest[topic.key] = value
                self._counts[topic.key] += 1
                if topic.key in self._history:
                    self._history[topic.key].append(value)
                self.on_value(topic.key, value)
                self.cond.notify_all()

        return on_sample

    def on_value(self, key: str, value: Any) -> None:
        """A subclass's hook, called under the lock for every value (before waiters wake)."""

    def latest(self, key: str) -> Any | None:
        """The newest value on `key`, None before the first."""
        with self.cond:
            return self._latest.get(key)

    def count(self, key: str) -> int:
        """How many values `key` has had since the watcher began (or since `clear`)."""
        with self.cond:
            return self._counts[key]

    def history(self, key: str) -> list:
        """The kept values of `key`, oldest first (its Topic's `keep`)."""
        with self.cond:
            return list(self._history[key])

    def clear(self, keys: Iterable[str] | None = None) -> None:
        """Forget the values (latest, count, history) of `keys` (default: all)."""
        with self.cond:
            for key in self.topics if keys is None else keys:
                self._latest.pop(key, None)
                self._counts[key] = 0
                if key in self._history:
                    self._history[key].clear()

    def wait(
        self, predicate: Callable[[Any], Any], timeout_s: float = 10.0, what: str = "condition"
    ) -> Any:
        """Block until `predicate(self)` is true; returns its value. AssertionError on timeout."""
        with self.cond:
            result = self.cond.wait_for(lambda: predicate(self), timeout_s)
            if not result:
                raise AssertionError(
                    f"timed out after {timeout_s:g} s waiting for {what}; {self.describe()}"
                )
            return result

    def describe(self) -> str:
        """What the watcher last saw, for a failure message (called under the lock)."""
        if not self._latest:
            return f"nothing received on {', '.join(self.topics)}"
        return "last: " + "; ".join(
            f"{key} = {_short(value)}" for key, value in self._latest.items()
        )

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.subs = []

    def __enter__(self) -> Watcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= SHOWN_CHARS else text[:SHOWN_CHARS] + "..."
