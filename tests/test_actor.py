"""common/actor.py: the single-owner inbox and its thread (pure, no network)."""

from __future__ import annotations

import concurrent.futures
import logging
import threading
from dataclasses import dataclass

import pytest

from common.actor import Actor, Call, Inbox, InboxFull, call

WAIT_S = 5.0


@dataclass(frozen=True)
class Tick:
    n: int


def test_an_inbox_gives_events_back_in_order():
    inbox: Inbox[Tick] = Inbox()
    for n in range(5):
        assert inbox.post(Tick(n))
    assert [inbox.take(0).n for _ in range(3)] == [0, 1, 2]
    assert inbox.drain() == [Tick(3), Tick(4)]
    assert inbox.take(0) is None


def test_a_full_inbox_refuses_and_counts():
    inbox: Inbox[Tick] = Inbox(maxsize=2)
    assert inbox.post(Tick(0)) and inbox.post(Tick(1))
    assert not inbox.post(Tick(2))
    assert not inbox.post(Tick(3))
    assert inbox.dropped == 2
    assert inbox.drain() == [Tick(0), Tick(1)]  # the refused ones were never queued
    assert inbox.post(Tick(4))


def test_a_bad_size_is_refused():
    with pytest.raises(ValueError, match="maxsize"):
        Inbox(maxsize=0)


def test_wakeup_ends_a_blocked_take_at_once():
    inbox: Inbox[Tick] = Inbox()
    got = []
    taker = threading.Thread(target=lambda: got.append(inbox.take(timeout_s=60.0)))
    taker.start()
    inbox.wakeup()  # before or after take() blocks: either way it returns None
    taker.join(WAIT_S)
    assert not taker.is_alive()
    assert got == [None]
    inbox.post(Tick(1))
    assert inbox.take(0) == Tick(1)  # the wakeup is spent; events flow as before


def test_actor_handles_events_in_order_on_its_own_thread():
    seen, threads, done = [], set(), threading.Event()

    def handle(event: Tick) -> None:
        seen.append(event.n)
        threads.add(threading.current_thread().name)
        if event.n == 99:
            done.set()

    actor = Actor("test-owner", handle)
    actor.start()
    try:
        for n in [*range(50), 99]:
            assert actor.post(Tick(n))
        assert done.wait(WAIT_S)
    finally:
        actor.close()
    assert seen == [*range(50), 99]
    assert threads == {"test-owner"}


def test_a_call_is_answered_from_the_owner_thread():
    actor = Actor("test-owner", lambda event: None)
    actor.start()
    try:
        assert actor.call(lambda: threading.current_thread().name, timeout_s=WAIT_S) == "test-owner"
        assert call(actor.inbox, lambda: 6 * 7, timeout_s=WAIT_S) == 42
        with pytest.raises(ZeroDivisionError):  # the caller gets the owner's exception
            actor.call(lambda: 1 / 0, timeout_s=WAIT_S)
        assert actor.call(lambda: "still running", timeout_s=WAIT_S) == "still running"
    finally:
        actor.close()


def test_a_call_that_times_out_is_never_run():
    release, ran = threading.Event(), []
    actor = Actor("test-owner", lambda event: release.wait(WAIT_S))
    actor.start()
    try:
        actor.post(Tick(0))  # keeps the owner busy
        with pytest.raises(TimeoutError):
            actor.call(lambda: ran.append("late"), timeout_s=0.05)
        release.set()
        assert actor.call(lambda: "after", timeout_s=WAIT_S) == "after"
    finally:
        actor.close()
    assert ran == []


def test_a_full_actor_refuses_posts_and_calls_and_counts():
    release, entered = threading.Event(), threading.Event()

    def handle(event: Tick) -> None:
        entered.set()
        release.wait(WAIT_S)

    actor = Actor("test-owner", handle, maxsize=2)
    actor.start()
    try:
        actor.post(Tick(0))
        assert entered.wait(WAIT_S)  # the owner holds Tick(0); inbox empty
        assert actor.post(Tick(1)) and actor.post(Tick(2))
        assert not actor.post(Tick(3))
        with pytest.raises(InboxFull):
            actor.call(lambda: None, timeout_s=WAIT_S)
        assert actor.dropped == 2
    finally:
        release.set()
        actor.close()


def test_a_handler_exception_is_logged_and_the_actor_goes_on(caplog):
    seen = []

    def handle(event: Tick) -> None:
        if event.n == 1:
            raise RuntimeError("boom")
        seen.append(event.n)

    actor = Actor("test-owner", handle)
    actor.start()
    try:
        with caplog.at_level(logging.ERROR, logger="common.actor"):
            for n in range(3):
                actor.post(Tick(n))
            assert actor.call(lambda: list(seen), timeout_s=WAIT_S) == [0, 2]
    finally:
        actor.close()
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and "Tick" in errors[0].getMessage()
    assert "boom" in errors[0].exc_text


def test_close_joins_the_owner_and_fails_queued_calls():
    release, entered = threading.Event(), threading.Event()

    def handle(event: Tick) -> None:
        entered.set()
        release.wait(WAIT_S)

    actor = Actor("test-owner", handle)
    actor.start()
    actor.post(Tick(0))
    assert entered.wait(WAIT_S)
    queued = Call(lambda: "never", concurrent.futures.Future())
    actor.post(queued)
    release.set()
    actor.close(timeout_s=WAIT_S)
    assert not actor._thread.is_alive()
    # Either it ran before close took effect, or it was refused: the caller never hangs.
    assert queued.reply.done()


def test_close_on_an_idle_actor_joins_at_once():
    actor = Actor("test-owner", lambda event: None)
    actor.start()
    actor.close(timeout_s=WAIT_S)
    assert not actor._thread.is_alive()


def test_on_idle_runs_on_the_owner_thread_without_events():
    runs, threads, enough = [], set(), threading.Event()

    def on_idle() -> None:
        runs.append(1)
        threads.add(threading.current_thread().name)
        if len(runs) >= 3:
            enough.set()

    actor = Actor("test-owner", lambda event: None, on_idle=on_idle, idle_s=0.01)
    actor.start()
    try:
        assert enough.wait(WAIT_S)
    finally:
        actor.close()
    assert threads == {"test-owner"}


def test_on_idle_and_idle_s_go_together():
    with pytest.raises(ValueError):
        Actor("x", lambda event: None, on_idle=lambda: None)
    with pytest.raises(ValueError):
        Actor("x", lambda event: None, idle_s=1.0)


def test_on_start_runs_first_on_the_owner_thread():
    order, done = [], threading.Event()
    gate = threading.Event()

    def on_start() -> None:
        gate.wait(WAIT_S)  # events posted meanwhile wait for it
        order.append(("start", threading.current_thread().name))

    def handle(event: Tick) -> None:
        order.append(("event", event.n))
        done.set()

    actor = Actor("test-owner", handle, on_start=on_start)
    actor.start()
    try:
        actor.post(Tick(1))
        gate.set()
        assert done.wait(WAIT_S)
    finally:
        actor.close()
    assert order == [("start", "test-owner"), ("event", 1)]
