"""A drive's mode of operation changed over SDO by the cycle thread, a step per cycle.

ros2_control switches modes inside its loop (ControllerManager::manage_switch); here the
cycle thread, which owns the bus, carries the switch out between its SYNCs: first 0x6060
written and read back, then 0x6061 polled until the drive shows the mode, each step one or two
SDO transfers in one cycle's slack, so the cycle never waits a whole switch.
"""

from __future__ import annotations

import time

MODE_POLL_S = 0.005  # 0x6061 asked at most this often


class ModeSwitch:
    def __init__(self, startup, mode, timeout_s: float):
        self.startup, self.mode, self.timeout_s = startup, mode, timeout_s
        self.deadline: float | None = None
        self.next_poll = 0.0

    def step(self, now: float) -> bool:
        """One step; True once the drive shows the mode. Raises StartupError when the drive
        refuses the write or does not show the mode within timeout_s."""
        if self.deadline is None:
            self.startup.request_mode(self.mode)
            self.deadline = time.monotonic() + self.timeout_s
            return False
        if now < self.next_poll:
            return False
        self.next_poll = now + MODE_POLL_S
        return self.startup.shows_mode(self.mode, now >= self.deadline, self.timeout_s)
