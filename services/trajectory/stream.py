"""The stream's clock: a thread that asks the executor for a setpoint every period and
publishes it, on an absolute schedule (a late cycle does not delay the next ones)."""
from __future__ import annotations

import logging
import threading
import time
from typing import Callable

from common.realtime import request_fifo

log = logging.getLogger("trajectory")


class StreamLoop:
    def __init__(self, period_s: float, cycle: Callable[[int], None], realtime_priority: int = 0):
        self.period_s, self.cycle, self.realtime_priority = period_s, cycle, realtime_priority
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="trajectory-stream", daemon=True)
        self.late_cycles = 0

    def start(self) -> "StreamLoop":
        self._thread.start()
        return self

    def _run(self) -> None:
        request_fifo(self.realtime_priority, "the setpoint stream")
        next_at = time.monotonic()
        while not self._stop.is_set():
            try:
                self.cycle(time.time_ns())
            except Exception:      # one bad cycle must not end the stream; it is logged
                log.exception("stream cycle failed")
            next_at += self.period_s
            delay = next_at - time.monotonic()
            if delay < 0:
                self.late_cycles += 1
                if delay < -10 * self.period_s:          # far behind (a paused process): resync
                    next_at = time.monotonic()
                continue
            self._stop.wait(delay)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
