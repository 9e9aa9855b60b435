"""SCHED_FIFO for a time-critical thread (a control cycle, a setpoint stream) where the OS
permits it. Only that thread: the others of the process (the simulated drives, Zenoh's
callbacks) must keep getting the GIL, and a real-time thread that spins would starve them."""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)


def request_fifo(priority: int, what: str) -> bool:
    """SCHED_FIFO at `priority` for the calling thread; 0 means: keep normal scheduling."""
    if not priority:
        return False
    try:  # pid 0 is the calling thread on Linux
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        log.info("%s keep normal scheduling (SCHED_FIFO refused: %s)", what, exc)
        return False
    log.info("%s run SCHED_FIFO priority %d", what, priority)
    return True
