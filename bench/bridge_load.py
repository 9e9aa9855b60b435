"""python -m bench.bridge_load [--seconds S]: the bridge's 500 Hz cycle under outside CPU load.

Benchmark 5's set-up (bench/bridge_cycle.py: in process, the `sim-inline` bus, six simulated
drives, a slow sinusoid streamed on every joint) while HOGS processes each spin a busy loop for
a bounded time (one per core; `stress-ng --cpu` does the same where it is installed; a Python
loop needs nothing). Measured: rate, overruns, jitter p99, and the cycle's work split into the
simulated drives' share (their RPDO and SYNC handlers, which run in the cycle thread on this
bus) and the bridge's own (the rest of start -> state published): on the robot PC the drives
are real, so the bridge's own is what the PC must fit in a cycle. The baseline in the same run,
under the same hogs: a bare thread sleeping to each 2 ms deadline as the loop does.
Targets (issue 18 item 5): 500 Hz, overruns <= 0.1 %, jitter p99 <= 0.5 ms.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import multiprocessing
import os
import sys
import time

import numpy as np

from armctl.up import SERVICE_NICE
from bench._util import cli, fmt, met
from bench.bridge_cycle import (
    BASELINE_S,
    TARGET_JITTER_US,
    TARGET_OVERRUN_SHARE,
    TARGET_RATE_TOL,
    _Probe,
    _timing,
    bare_loop,
    measure,
)
from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.sim import inline_bus
from services.motor_bridge.sim.slave import CanopenSlave

log = logging.getLogger("bench.bridge_load")
HOGS = 2
HOG_MARGIN_S = 20.0  # the hogs outlive the measurement by this, then end by themselves


def _hog(seconds: float) -> None:
    """A busy loop for `seconds`, then exit (bounded even if the benchmark dies)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pass


def _renice(niceness: int) -> int:
    """This thread (and the threads it starts) at `niceness` where permitted: the niceness
    it then has."""
    with contextlib.suppress(PermissionError, OSError):
        os.setpriority(os.PRIO_PROCESS, 0, niceness)
    return os.getpriority(os.PRIO_PROCESS, 0)


def _fifo_permitted(priority: int) -> bool:
    """Whether this process may run a thread SCHED_FIFO (tried in a child: nothing here changes)."""
    if not priority:
        return False
    probe = multiprocessing.Process(
        target=os.sched_setscheduler, args=(0, os.SCHED_FIFO, os.sched_param(priority))
    )
    probe.start()
    probe.join()
    return probe.exitcode == 0


class DrivesShare:
    """Wall time the simulated drives spend in their RPDO and SYNC handlers (the cycle thread
    runs them on the sim-inline bus), summed since the last `take()`."""

    def __init__(self):
        self.spent = 0.0
        self._originals = (CanopenSlave._on_rpdo, CanopenSlave._on_sync)

    def install(self) -> None:
        def timed(handler):
            def wrapper(node, *args):
                t0 = time.monotonic()
                try:
                    return handler(node, *args)
                finally:
                    self.spent += time.monotonic() - t0

            return wrapper

        CanopenSlave._on_rpdo, CanopenSlave._on_sync = map(timed, self._originals)

    def uninstall(self) -> None:
        CanopenSlave._on_rpdo, CanopenSlave._on_sync = self._originals

    def take(self) -> float:
        spent, self.spent = self.spent, 0.0
        return spent


def _us(values) -> dict:
    a = np.asarray(values, dtype=float) * 1e6
    return {"p50": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def run(seconds: float = 30.0) -> dict:
    logging.getLogger("canopen").setLevel(logging.WARNING)
    config = load_bridge_config()
    inline_bus.register()
    bus = dataclasses.replace(
        config.bus, interface=inline_bus.INTERFACE, channel=f"bench-load-{os.getpid()}"
    )
    config, period = dataclasses.replace(config, bus=bus), config.cycle.period_s
    bare_s = min(BASELINE_S, seconds)
    out = {
        "loadavg_before": os.getloadavg()[0],
        "hogs": HOGS,
        "cpus": os.cpu_count(),
        "bare_seconds": bare_s,
        "priority": config.cycle.realtime_priority,
        "fifo": float(_fifo_permitted(config.cycle.realtime_priority)),
    }
    hogs = [
        multiprocessing.Process(target=_hog, args=(bare_s + seconds + HOG_MARGIN_S,), daemon=True)
        for _ in range(HOGS)
    ]
    share, nice_before = DrivesShare(), os.getpriority(os.PRIO_PROCESS, 0)
    share.install()
    try:
        for hog in hogs:
            hog.start()
        # The bridge at the priority `armctl up` gives its services (nice -10, inherited by the
        # threads started from here), the hogs at the default: its normal-priority threads
        # (the setpoint stream, Zenoh's callbacks) hold the GIL the SCHED_FIFO cycle waits for.
        out["nice"] = float(_renice(SERVICE_NICE))
        # The baseline at the cycle thread's own priority (SCHED_FIFO where permitted), as fair.
        out.update(
            {
                f"bare_{k}": v
                for k, v in bare_loop(bare_s, period, config.cycle.realtime_priority).items()
            }
        )
        probe, cpu, wall = measure(config, seconds, _Probe(sample=share.take))
    finally:
        _renice(nice_before)
        share.uninstall()
        for hog in hogs:
            hog.terminate()
            hog.join()
    a = np.array(probe.rows, dtype=float)
    out.update(_timing(a[:, 0], a[:, 1].astype(bool), period))
    # start -> state published; the drives' handlers run inside the same cycle's write. The first
    # recorded cycle's share also holds everything before the recording: left out.
    work = (a[:, 8] - a[:, 0])[1:]
    drives = np.asarray(probe.samples, dtype=float)[1:]
    own = work - drives
    out.update(
        seconds=wall,
        faults=float(len(probe.faults)),
        cpu_share=cpu / wall,
        rate_nominal_hz=config.cycle.rate_hz,
        **{f"work_us_{k}": v for k, v in _us(work).items()},
        **{f"drives_us_{k}": v for k, v in _us(drives).items()},
        **{f"own_us_{k}": v for k, v in _us(own).items()},
    )
    log.info(
        "bridge under %d hogs: %.2f Hz, jitter p99 %.0f us, overruns %d (%.3f%%); own work p50 "
        "%.0f us "
        "p99 %.0f us, drives' share p50 %.0f us; bare loop jitter p99 %.0f us",
        HOGS,
        out["rate_hz"],
        out["jitter_us_p99"],
        out["overruns"],
        100 * out["overrun_share"],
        out["own_us_p50"],
        out["own_us_p99"],
        out["drives_us_p50"],
        out["bare_jitter_us_p99"],
    )
    return out


def _ms(us: float) -> str:
    return fmt(us / 1e3) + " ms"


def rows(r: dict) -> list[tuple[str, ...]]:
    nominal = r["rate_nominal_hz"]
    fifo = (
        f"SCHED_FIFO {r['priority']:.0f}" if r["fifo"] else "normal scheduling (SCHED_FIFO refused)"
    )
    nice = f", the process at nice {r['nice']:.0f}" if "nice" in r else ""
    under = f"under {r['hogs']:.0f} CPU hogs on {r['cpus']:.0f} cores, {fifo}{nice}"
    return [
        (
            f"bare 2 ms timing loop {under} [baseline]",
            _ms(r["bare_period_us_p50"]),
            _ms(r["bare_period_us_p99"]),
            f"jitter p99 {_ms(r['bare_jitter_us_p99'])}; {r['bare_overruns']:.0f} overruns "
            f"({r['bare_overrun_share']:.3%}); {r['bare_rate_hz']:.2f} Hz",
            "",
            "",
        ),
        (
            f"bridge rate {under}",
            f"{r['rate_hz']:.2f} Hz",
            "",
            f"{r['cycles']:,.0f} cycles in {r['seconds']:.0f} s",
            f"{nominal:g} Hz ± 0.5%",
            met(abs(r["rate_hz"] - nominal) <= TARGET_RATE_TOL * nominal),
        ),
        (
            "jitter \\|period - 2 ms\\|",
            _ms(r["jitter_us_p50"]),
            _ms(r["jitter_us_p99"]),
            f"max {_ms(r['jitter_us_max'])}; baseline p99 {_ms(r['bare_jitter_us_p99'])}",
            f"p99 <= {TARGET_JITTER_US / 1e3:g} ms",
            met(r["jitter_us_p99"] <= TARGET_JITTER_US),
        ),
        (
            "overruns",
            f"{r['overruns']:.0f}",
            "",
            f"{r['overrun_share']:.3%} of cycles; faults {r['faults']:.0f}",
            f"<= {TARGET_OVERRUN_SHARE:.1%}",
            met(r["overrun_share"] <= TARGET_OVERRUN_SHARE),
        ),
        (
            "work per cycle, start -> state published",
            _ms(r["work_us_p50"]),
            _ms(r["work_us_p99"]),
            f"max {_ms(r['work_us_max'])}",
            "(info)",
            "",
        ),
        (
            "  the simulated drives' share (their RPDO + SYNC handlers)",
            _ms(r["drives_us_p50"]),
            _ms(r["drives_us_p99"]),
            f"max {_ms(r['drives_us_max'])}",
            "(info)",
            "",
        ),
        (
            "  the bridge's own (what the robot PC must fit)",
            _ms(r["own_us_p50"]),
            _ms(r["own_us_p99"]),
            f"max {_ms(r['own_us_max'])}; process CPU {r['cpu_share']:.0%} of a core; load average "
            "before "
            f"{r['loadavg_before']:.1f}",
            "(info)",
            "",
        ),
    ]


if __name__ == "__main__":
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument(
        "--seconds", type=float, default=30.0, help="length of the measured run (default 30)"
    )
    known, sys.argv[1:] = pre.parse_known_args()
    cli(lambda: run(known.seconds), __spec__.name)
