"""Streams of published state for a client: a bounded queue that drops the oldest sample when
the reader falls behind, and counts what it dropped (a 500 Hz joint stream must never grow a
client's memory or stall its network thread)."""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

T = TypeVar("T")


class Stream(Generic[T]):
    """Iterate to get samples in order; `dropped` counts those lost to a full queue; `close()`
    (or leaving a `with` block) ends the iteration and the subscription."""

    def __init__(self, decode: Callable[[bytes], T], maxsize: int = 1000):
        if maxsize < 1:
            raise ValueError("maxsize: expected >= 1")
        self._decode = decode
        self._queue: deque[bytes] = deque(maxlen=maxsize)
        self._changed = threading.Condition()
        self._closed = False
        self._undeclare: Callable[[], None] | None = None
        self.dropped = 0
        self.received = 0

    def _push(self, payload: bytes) -> None:
        with self._changed:
            if self._closed:
                return
            if len(self._queue) == self._queue.maxlen:
                self.dropped += 1
            self._queue.append(payload)
            self.received += 1
            self._changed.notify()

    def get(self, timeout: float | None = None) -> T:
        """The next sample.

        TimeoutError when none comes within `timeout` s, StopIteration once closed.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._changed:
            while not self._queue:
                if self._closed:
                    raise StopIteration
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise TimeoutError(f"no sample within {timeout:g} s")
                self._changed.wait(left)
            payload = self._queue.popleft()
        return self._decode(payload)

    def __iter__(self) -> Iterator[T]:
        while True:
            try:
                yield self.get()
            except StopIteration:
                return

    def close(self) -> None:
        with self._changed:
            self._closed = True
            self._changed.notify_all()
        if self._undeclare is not None:
            self._undeclare()
            self._undeclare = None

    def __enter__(self) -> Stream[T]:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
