"""Input hygiene shared by every service: time windows for stamped streams and counted,
rate-limited drops.

The rule (docs/protocol-hygiene in each service's doc): a sample whose `stamp_ns` lies outside
a window around the receiver's clock is dropped and counted, never acted on; ages are taken
on the receiver's clock, and a negative age (a stamp from the future) is stale, not fresh.
Every drop is counted per key; an operator sees a misbehaving host through a rate-limited
`dropped_inputs` warning on `arm/fault` naming the key, and a log line per period, not one
per sample.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import TypeVar

from common.errors import MessageError
from common.fields import _short as short  # one rule for quoting bad values
from common.messages import Fault, now_ns

log = logging.getLogger(__name__)

DROP_REPORT_PERIOD_S = 1.0  # at most one dropped_inputs warning per key per period
T = TypeVar("T")


def stamp_problem(stamp_ns: int, now: int, max_age_s: float, max_lead_s: float) -> str | None:
    """None when `stamp_ns` lies in [now - max_age_s, now + max_lead_s], else why not."""
    offset_s = (stamp_ns - now) / 1e9
    if offset_s > max_lead_s:
        return f"stamp {offset_s:.3g} s in the future (allowed {max_lead_s:g} s)"
    if -offset_s > max_age_s:
        return f"stamp {-offset_s:.3g} s old (allowed {max_age_s:g} s)"
    return None


def age_s(stamp_ns: int, now: int) -> float:
    """The age of a stamp on the receiver's clock; a stamp from the future counts as infinitely
    old (stale), so a wrong clock can never make old data look fresh."""
    age = (now - stamp_ns) / 1e9
    return age if age >= 0.0 else float("inf")


class DropCounter:
    """Counts dropped inputs per key; logs and publishes a `dropped_inputs` warning at most once
    per period per key (the first drop at once, then a summary of the rest). Thread-safe."""

    def __init__(
        self,
        source: str,
        publish: Callable[[Fault], None] | None = None,
        period_s: float = DROP_REPORT_PERIOD_S,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.source, self.publish, self.period_s, self.clock = source, publish, period_s, clock
        self.totals: dict[str, int] = {}
        self._pending: dict[str, tuple[int, str]] = {}  # key -> (count since report, last reason)
        self._reported: dict[str, float] = {}
        self._lock = threading.Lock()

    def drop(self, key: str, reason: str) -> None:
        with self._lock:
            self.totals[key] = self.totals.get(key, 0) + 1
            count, _ = self._pending.get(key, (0, ""))
            self._pending[key] = (count + 1, reason)
            due = self.clock() - self._reported.get(key, float("-inf")) >= self.period_s
        if due:
            self._report(key)

    def decode(
        self,
        key: str,
        decode: Callable[[bytes], T],
        payload: bytes,
        window_s: tuple[float, float] | None = None,
    ) -> T | None:
        """`decode(payload)` (e.g. `JointState.from_bytes`: validated in full); with window_s =
        (max_age_s, max_lead_s) its `stamp_ns` must also lie inside the window on this clock.
        None, dropped and counted under `key` (reported rate-limited), when it fails either."""
        try:
            msg = decode(payload)
        except MessageError as exc:
            self.drop(key, str(exc))
            return None
        if window_s is not None:
            problem = stamp_problem(msg.stamp_ns, now_ns(), *window_s)
            if problem:
                self.drop(key, f"stamp_ns: {problem}")
                return None
        return msg

    def flush(self) -> None:
        """Report every key whose period has passed (call now and then, e.g. with the stats)."""
        with self._lock:
            due = [
                k
                for k in self._pending
                if self.clock() - self._reported.get(k, float("-inf")) >= self.period_s
            ]
        for key in due:
            self._report(key)

    def total(self) -> int:
        with self._lock:
            return sum(self.totals.values())

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.totals)

    def _report(self, key: str) -> None:
        with self._lock:
            count, reason = self._pending.pop(key, (0, ""))
            if not count:
                return
            self._reported[key] = self.clock()
            total = self.totals[key]
        message = (
            f"{key}: {count} input(s) dropped ({total} since start); last: {short(reason, 200)}"
        )
        log.warning("%s", message)
        if self.publish is not None:
            try:
                self.publish(
                    Fault(
                        stamp_ns=now_ns(),
                        source=self.source,
                        code="dropped_inputs",
                        message=message,
                        severity="warning",
                    )
                )
            except Exception:  # reporting must never take down the input path
                log.exception("could not publish a dropped_inputs warning")
