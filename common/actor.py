"""The single-owner inbox: one thread owns a service's state, everyone else posts events.

Zenoh callbacks (and any helper thread) only `post` frozen dataclass events; the owner thread
takes them in order and is the only one that reads or changes the state or publishes, so the
state needs no lock and no callback ever calls into Zenoh (which can deadlock against a
declaration in progress). An event that wants an answer is a `Call`: the owner runs its
function and answers through its future.

The inbox is bounded and `post` never blocks: a full inbox refuses the event and counts it in
`dropped` (a callback thread of the network library must never wait on the owner).

A service whose owner is a periodic loop (the trajectory's 500 Hz stream) needs no `Actor`: its
loop owns an `Inbox`, waits with `take(timeout_s=time_to_next_tick)` so a posted event is
handled at once, and runs the `Call`s it takes with `run_call`.
"""

from __future__ import annotations

import concurrent.futures
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

log = logging.getLogger(__name__)

E = TypeVar("E")
T = TypeVar("T")


class InboxFull(TimeoutError):
    """A Call could not even be queued: the owner is that far behind (a TimeoutError, since the
    caller's question is the same: no answer in time)."""


class Inbox(Generic[E]):
    """A thread-safe bounded FIFO of events with one owner that takes them."""

    def __init__(self, maxsize: int = 1024) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize: expected at least 1, got {maxsize}")
        self.maxsize = maxsize
        self.dropped = 0  # events refused because the inbox was full
        self._events: deque = deque()
        self._cond = threading.Condition()
        self._woken = False

    def post(self, event: E) -> bool:
        """Queue `event`; never blocks. False (and counted in `dropped`) when full."""
        with self._cond:
            if len(self._events) >= self.maxsize:
                self.dropped += 1
                return False
            self._events.append(event)
            self._cond.notify()
            return True

    def take(self, timeout_s: float | None) -> E | None:
        """The oldest event, waiting at most `timeout_s` (None: without limit); None on timeout
        or after `wakeup()`."""
        deadline = None if timeout_s is None else time.monotonic() + max(0.0, timeout_s)
        with self._cond:
            while not self._events and not self._woken:
                if deadline is None:
                    self._cond.wait()
                    continue
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return None
                self._cond.wait(left)
            if self._events:
                return self._events.popleft()
            self._woken = False
            return None

    def drain(self) -> list[E]:
        """Everything queued now, oldest first, without waiting."""
        with self._cond:
            events = list(self._events)
            self._events.clear()
            return events

    def wakeup(self) -> None:
        """Make a blocked (or the next) `take()` return None at once."""
        with self._cond:
            self._woken = True
            self._cond.notify_all()

    def __len__(self) -> int:
        with self._cond:
            return len(self._events)


@dataclass(frozen=True)
class Call(Generic[T]):
    """An event that wants an answer: the owner runs `fn` and sets `reply`."""

    fn: Callable[[], T]
    reply: concurrent.futures.Future


def run_call(event: Call) -> None:
    """Run a Call on the owner's thread: its result or its exception goes to the caller (a
    caller that gave up already is skipped)."""
    if not event.reply.set_running_or_notify_cancel():
        return
    try:
        event.reply.set_result(event.fn())
    except BaseException as exc:  # the caller re-raises it; the owner goes on
        event.reply.set_exception(exc)


def call(inbox: Inbox, fn: Callable[[], T], timeout_s: float) -> T:
    """Post Call(fn) and wait for the owner to run it; its result, or its exception re-raised.
    Raises TimeoutError when no answer came within `timeout_s` (then `fn` is not run later),
    InboxFull (a TimeoutError) when the inbox refused it."""
    future: concurrent.futures.Future = concurrent.futures.Future()
    if not inbox.post(Call(fn, future)):
        raise InboxFull(f"inbox full ({inbox.maxsize} events): call not queued")
    try:
        return future.result(timeout=timeout_s)
    except concurrent.futures.TimeoutError:
        if future.cancel():
            raise TimeoutError(f"no answer within {timeout_s:g} s") from None
        return future.result()  # it started just now: its answer is moments away


def _cancel_pending(events: list) -> None:
    for event in events:
        if isinstance(event, Call) and event.reply.set_running_or_notify_cancel():
            event.reply.set_exception(RuntimeError("the actor closed before running this call"))


class Actor(Generic[E]):
    """An Inbox plus its own owner thread. The thread runs `Call` events itself and passes every
    other event to `handle`; an exception in `handle` is logged and the actor goes on. With
    `on_idle` and `idle_s`, `on_idle()` runs on the owner thread every `idle_s` seconds
    (events do not postpone it; `defer_idle()` from the owner does). `on_start()`, when given,
    runs on the owner thread before the first event (events posted meanwhile wait)."""

    def __init__(
        self,
        name: str,
        handle: Callable[[E], None],
        *,
        maxsize: int = 1024,
        on_idle: Callable[[], None] | None = None,
        idle_s: float | None = None,
        on_start: Callable[[], None] | None = None,
    ) -> None:
        if (on_idle is None) != (idle_s is None):
            raise ValueError("on_idle and idle_s go together")
        if idle_s is not None and idle_s <= 0.0:
            raise ValueError(f"idle_s: expected > 0, got {idle_s}")
        self.name, self.handle = name, handle
        self.on_idle, self.idle_s, self.on_start = on_idle, idle_s, on_start
        self.inbox: Inbox = Inbox(maxsize)
        self._closing = False
        self._next_idle = float("inf")
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    @property
    def dropped(self) -> int:
        return self.inbox.dropped

    def start(self) -> None:
        self._thread.start()

    def post(self, event: E) -> bool:
        return self.inbox.post(event)

    def call(self, fn: Callable[[], T], timeout_s: float) -> T:
        """`fn()` run by the owner thread (directly when called from it)."""
        if threading.current_thread() is self._thread:
            return fn()
        return call(self.inbox, fn, timeout_s)

    def defer_idle(self) -> None:
        """From the owner thread: the next on_idle comes idle_s from now (e.g. a handler just
        published what on_idle would have)."""
        if self.idle_s is not None:
            self._next_idle = time.monotonic() + self.idle_s

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the owner thread and join it; Calls still queued fail with RuntimeError."""
        self._closing = True
        self.inbox.wakeup()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.warning("%s: the owner thread did not stop within %g s", self.name, timeout_s)
        if not self._thread.is_alive():
            _cancel_pending(self.inbox.drain())

    def _run(self) -> None:
        if self.on_start is not None:
            try:
                self.on_start()
            except Exception:  # a bug must not stop the owner
                log.exception("%s: on_start", self.name)
        self.defer_idle()
        while not self._closing:
            event = self.inbox.take(
                max(0.0, self._next_idle - time.monotonic()) if self.idle_s is not None else None
            )
            if self._closing:
                break
            if event is not None:
                self._dispatch(event)
            if self.on_idle is not None and time.monotonic() >= self._next_idle:
                self.defer_idle()
                try:
                    self.on_idle()
                except Exception:  # a bug must not stop the owner
                    log.exception("%s: on_idle", self.name)
        _cancel_pending(self.inbox.drain())

    def _dispatch(self, event) -> None:
        if isinstance(event, Call):
            run_call(event)
            return
        try:
            self.handle(event)
        except Exception:  # a bug must not stop the owner
            log.exception("%s: handling %s", self.name, type(event).__name__)
