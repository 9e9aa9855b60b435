"""Cycle statistics over a sliding window. Pure: the caller passes each cycle's start time
(monotonic seconds) and counts the frames it sent and received.

The window holds the cycles that started within `window_s` of the newest one (config
`cycle.stats_period_s`), kept in a numpy ring buffer sized for twice the nominal rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.motor_bridge.protocol.busload import frame_bits


@dataclass(frozen=True)
class StatsReport:
    """Field names follow `arm/bridge/stats`."""

    cycles: int  # cycles in the window
    rate_hz: float
    period_p50_us: float
    period_p99_us: float
    period_max_us: float
    jitter_p99_us: float  # p99 of |period - nominal|
    overruns: int  # in the window
    overruns_total: int  # since start
    bits_per_s: float
    bus_load: float  # share of the bitrate
    setpoint_lead_min_ms: float | None = (
        None  # smallest (stamp - arrival) of the setpoints; < 0: late
    )
    setpoint_intake_cpu_max_us: float | None = None  # most CPU time a cycle spent on its inbox
    setpoints_per_cycle_max: int | None = None  # most setpoints one cycle took from its inbox


class CycleStats:
    """`worst_case_stuffing` counts frames as busload does (an upper bound, comparable to
    bus.load_budget); False counts the unstuffed bits (a lower bound)."""

    def __init__(
        self, rate_hz: float, window_s: float, bitrate: int, worst_case_stuffing: bool = True
    ):
        if not (rate_hz > 0 and window_s > 0 and bitrate > 0):
            raise ValueError("rate_hz, window_s, bitrate: must be > 0")
        self.nominal_period_s = 1.0 / rate_hz
        self.window_s = float(window_s)
        self.bitrate = bitrate
        self._frame_bits = [frame_bits(n, worst_case_stuffing) for n in range(9)]
        capacity = int(math.ceil(2 * window_s * rate_hz)) + 2
        self._starts = np.zeros(capacity)
        self._overrun = np.zeros(capacity, dtype=bool)
        self._bits = np.zeros(capacity)
        self._count = 0  # cycles recorded since start (the ring's write position)
        self._overruns_total = 0

    @classmethod
    def from_config(cls, config, worst_case_stuffing: bool = True) -> CycleStats:
        return cls(
            config.cycle.rate_hz,
            config.cycle.stats_period_s,
            config.bus.bitrate,
            worst_case_stuffing,
        )

    def record(self, start_s: float, overrun: bool = False) -> None:
        """A new cycle started at `start_s`; frames counted from now on belong to it."""
        if self._count and start_s <= self._starts[(self._count - 1) % len(self._starts)]:
            raise ValueError(f"start_s: cycle starts must increase, got {start_s}")
        i = self._count % len(self._starts)
        self._starts[i], self._overrun[i], self._bits[i] = start_s, overrun, 0.0
        self._count += 1
        self._overruns_total += bool(overrun)

    def mark_overrun(self) -> None:
        """The current cycle missed its deadline after all (known only at its end)."""
        if not self._count:
            raise ValueError("mark_overrun: no cycle recorded yet")
        i = (self._count - 1) % len(self._starts)
        if not self._overrun[i]:
            self._overrun[i] = True
            self._overruns_total += 1

    def count_frame(self, data_bytes: int, frames: int = 1) -> None:
        """`frames` classic CAN frames of `data_bytes` each, on the bus in the current cycle."""
        if not self._count:
            raise ValueError("count_frame: no cycle recorded yet")
        if not 0 <= data_bytes <= 8:
            raise ValueError(
                f"data_bytes: a classic CAN frame carries 0..8 bytes, not {data_bytes}"
            )
        self._bits[(self._count - 1) % len(self._starts)] += frames * self._frame_bits[data_bytes]

    def _window(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, cap = min(self._count, len(self._starts)), len(self._starts)
        order = (np.arange(self._count - n, self._count)) % cap  # oldest first
        starts = self._starts[order]
        keep = starts > starts[-1] - self.window_s if n else np.zeros(0, dtype=bool)
        return starts[keep], self._overrun[order][keep], self._bits[order][keep]

    def report(self) -> StatsReport:
        starts, overrun, bits = self._window()
        overruns = int(overrun.sum())
        if len(starts) < 2:
            return StatsReport(
                len(starts), 0.0, 0.0, 0.0, 0.0, 0.0, overruns, self._overruns_total, 0.0, 0.0
            )
        periods = np.diff(starts)
        span = float(starts[-1] - starts[0])
        p50, p99 = np.percentile(periods, [50, 99]) * 1e6
        jitter = float(np.percentile(np.abs(periods - self.nominal_period_s), 99)) * 1e6
        # The bits of every cycle whose whole period lies in the span (the last may still be
        # counting).
        bits_per_s = float(bits[:-1].sum()) / span
        return StatsReport(
            cycles=len(starts),
            rate_hz=len(periods) / span,
            period_p50_us=float(p50),
            period_p99_us=float(p99),
            period_max_us=float(periods.max()) * 1e6,
            jitter_p99_us=jitter,
            overruns=overruns,
            overruns_total=self._overruns_total,
            bits_per_s=bits_per_s,
            bus_load=bits_per_s / self.bitrate,
        )
