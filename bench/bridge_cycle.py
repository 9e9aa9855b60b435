"""Benchmark 5 (issue 3): the motor bridge's 500 Hz cycle, six axes, against the simulated drives.

In process, no Zenoh, on the bus `--sim` uses (`sim-inline`: the drives run in the cycle thread
when it sends SYNC, so `write` includes their cycle; `BRIDGE_BENCH_BUS=virtual` for python-can's
queued bus, as measured before 2026-12-16): enable, stream a slow sinusoid on every joint into
`loop.push_setpoint` at 100 Hz (stamped 20 ms ahead), record `--seconds` (default 60) of cycles
as the loop itself times them. Baseline, first: a bare thread sleeping to each 2 ms deadline as
`ControlLoop._sleep_until` does (the machine's own scheduling jitter)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
import threading
import time

import numpy as np

from bench._util import cli, fmt, met, progress
from common.config import load_arm_model
from common.realtime import request_fifo
from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.core.controller import BridgeController
from services.motor_bridge.io.hardware import CanHardware
from services.motor_bridge.io.loop import SPIN_S, ControlLoop
from services.motor_bridge.protocol import busload, pdo_layout
from services.motor_bridge.sim import inline_bus
from services.motor_bridge.sim.drives import SimDrives
from services.motor_bridge.sim.variant import PRODUCT_CODE, VENDOR_ID

log = logging.getLogger(__name__)

BASELINE_S = 10.0
WARMUP_S = 1.0  # streaming before the measurement starts
STREAM_HZ, LEAD_NS, SINE_PERIOD_S = 100.0, 20_000_000, 4.0
AMPLITUDE = np.array([0.03, 0.03, 0.2, 0.2, 0.25, 0.3])  # m, m, rad x4: well inside every limit
TARGET_RATE_TOL, TARGET_OVERRUN_SHARE, TARGET_JITTER_US = 0.005, 0.001, 500.0
# A _Probe row: start, overrun, t_step0, t_step1, t_written, t_read, all TPDOs in, following,
# t_published.
# The loop is a pipeline: it first takes the TPDOs that answered the previous SYNC (no wait).
PHASES = {
    "read": (0, 5, "take the TPDO1 that answered the previous SYNC (no wait)"),
    "pre": (5, 2, "requests, heartbeat ages, setpoint sample"),
    "step": (2, 3, "BridgeController.step"),
    "write": (3, 4, "6 RPDOs + SYNC sent"),
    "publish": (4, 8, "counters, on_state"),
}


def _timing(starts: np.ndarray, overrun: np.ndarray, period: float) -> dict:
    d = np.diff(starts)
    jitter = np.abs(d - period) * 1e6
    return {
        "cycles": float(len(starts)),
        "rate_hz": len(d) / float(starts[-1] - starts[0]),
        "period_us_p50": float(np.median(d)) * 1e6,
        "period_us_p99": float(np.percentile(d, 99)) * 1e6,
        "period_us_max": float(d.max()) * 1e6,
        "jitter_us_p50": float(np.median(jitter)),
        "jitter_us_p99": float(np.percentile(jitter, 99)),
        "jitter_us_max": float(jitter.max()),
        "overruns": float(overrun.sum()),
        "overrun_share": float(overrun.mean()),
    }


def bare_loop(seconds: float, period: float, priority: int = 0) -> dict:
    """Only the loop's clock: sleep to each deadline (Event.wait, then spin the last SPIN_S);
    at the cycle thread's SCHED_FIFO `priority` when given (and permitted)."""
    starts, late, stop = [], [], threading.Event()

    def run():
        request_fifo(priority, "the bare timing loop")
        end = (next_start := time.monotonic()) + seconds
        while next_start < end:
            start = time.monotonic()
            starts.append(start)
            late.append(start - next_start > period)
            next_start = max(
                next_start + period, time.monotonic()
            )  # late: skip ahead, as the loop does
            left = next_start - time.monotonic()
            if left > SPIN_S:
                stop.wait(left - SPIN_S)
            while time.monotonic() < next_start:
                pass

    thread = threading.Thread(target=run, name="bare-timing", daemon=True)
    thread.start()
    thread.join()
    return _timing(np.array(starts), np.array(late), period)


class _Probe:
    """Times in the cycle thread, by wrapping the loop's stats.record, step, write, read
    (see PHASES)."""

    def __init__(self, sample=None):
        self.recording, self.faults, self.reports, self.rows, self.cpu, self._cur = (
            False,
            [],
            [],
            [],
            [],
            [],
        )
        self._read = None
        self.sample, self.samples = sample, []  # sample(): one more number per recorded cycle

    def attach(self, loop: ControlLoop) -> None:
        record, step, write, read = loop.stats.record, loop.ctl.step, loop.hw.write, loop.hw.read

        def _record(start, overrun=False):
            self._cur, self._read = [start, overrun], None
            record(start, overrun)

        def _step(*args):
            self._cur.append(time.monotonic())
            return self._stamp(step(*args))

        def _read(deadline):
            fb = read(deadline)
            self._read = (time.monotonic(), all(fb.received), loop.ctl.following)
            return fb

        loop.stats.record, loop.ctl.step, loop.hw.read = _record, _step, _read
        loop.hw.write = lambda *args: self._stamp(write(*args))

    def _stamp(self, value):
        self._cur.append(time.monotonic())
        return value

    def on_state(self, stamp_ns, cycle, out) -> None:
        if self.recording and len(self._cur) == 5 and self._read is not None:
            self.rows.append((*self._cur, *self._read, time.monotonic()))
            self.cpu.append(time.thread_time())
            if self.sample is not None:
                self.samples.append(self.sample())

    def on_stats(self, report) -> None:
        if self.recording:
            self.reports.append(report)


def _stream(loop: ControlLoop, q0: np.ndarray, stop: threading.Event) -> None:
    """A slow sinusoid from rest at q0 (1 - cos, so it starts without a velocity step)."""
    w, t0, seq, next_t = 2 * np.pi / SINE_PERIOD_S, time.time_ns(), 0, time.monotonic()
    while not stop.is_set():
        stamp = time.time_ns() + LEAD_NS
        t, seq = (stamp - t0) / 1e9, seq + 1
        loop.push_setpoint(
            stamp,
            seq,
            (q0 + AMPLITUDE * (1 - np.cos(w * t)) / 2).tolist(),
            (AMPLITUDE * w * np.sin(w * t) / 2).tolist(),
        )
        next_t += 1 / STREAM_HZ
        stop.wait(max(0.0, next_t - time.monotonic()))


def measure(
    config, seconds: float, probe: _Probe | None = None, physics: str = "axes"
) -> tuple[_Probe, float, float]:
    """Enable, stream, record `seconds` of cycles: (probe, process CPU seconds, wall seconds).
    `physics` "twin": the drives on the MuJoCo twin (as the bridge's `--physics twin`)."""
    sims, hw, stop = SimDrives(config), CanHardware(config), threading.Event()
    if physics == "twin":
        from services.motor_bridge.sim.twin import attach_twin

        attach_twin(sims)
    probe = probe or _Probe()
    sims.start()
    try:
        ctl = BridgeController(config, load_arm_model(), hw.open(VENDOR_ID, PRODUCT_CODE))
        loop = ControlLoop(hw, ctl, probe.on_state, probe.faults.append, probe.on_stats)
        probe.attach(loop)
        loop.start()
        loop.request("enable")
        if not loop.wait_until(lambda c: c.all_enabled, 5.0):
            raise RuntimeError(f"drives not enabled within 5 s: {ctl.states}")
        threading.Thread(
            target=_stream, args=(loop, ctl.measured.copy(), stop), name="setpoints", daemon=True
        ).start()
        time.sleep(WARMUP_S)
        cpu0, wall0 = time.process_time(), time.monotonic()
        probe.recording = True
        with progress() as bar:
            task = bar.add_task(
                f"bridge cycle, {seconds:g} s at {config.cycle.rate_hz:g} Hz", total=int(seconds)
            )
            while (left := wall0 + seconds - time.monotonic()) > 0:
                time.sleep(min(0.5, left))
                bar.update(task, completed=int(time.monotonic() - wall0))
        probe.recording = False
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        loop.close()
    finally:
        stop.set()
        hw.close()
        sims.stop()
    return probe, cpu, wall


def _bus(config, head_us: float) -> dict:
    """Load and limits (ours; the issue's 12 x 8 B + SYNC); when the last TPDO1 would arrive on
    a real bus (the virtual one has no bit time): head_us, then the frames back to back,
    unstuffed or not."""
    load, bitrate, n, fb = (
        busload.bus_load(config),
        config.bus.bitrate,
        len(config.axes),
        busload.frame_bits,
    )
    out = {
        "bus_load_worst_case": load.load,
        "bits_per_cycle": load.bits_per_cycle,
        "limit_hz": load.max_rate_hz,
        "ref_bits_per_cycle": float(12 * fb(8) + fb(0)),
        "ref_limit_hz": bitrate / (12 * fb(8) + fb(0)),
        "tpdo_deadline_us": config.cycle.period_s * 1e6,
    }  # read at the next cycle's start
    for key, st in (("min", False), ("max", True)):
        arrivals = [
            head_us
            + (
                n * fb(pdo_layout.RPDO1_BYTES, st)
                + fb(pdo_layout.SYNC_BYTES, st)
                + k * fb(pdo_layout.TPDO1_BYTES, st)
            )
            / bitrate
            * 1e6
            for k in range(1, n + 1)
        ]
        out[f"wire_last_tpdo_us_{key}"] = arrivals[-1]
        out[f"wire_tpdos_late_{key}"] = float(sum(t > out["tpdo_deadline_us"] for t in arrivals))
    return out


def run(seconds: float = 60.0) -> dict:
    logging.getLogger("canopen").setLevel(logging.WARNING)  # its SDO and NMT chatter
    config = load_bridge_config()
    interface = os.environ.get("BRIDGE_BENCH_BUS", inline_bus.INTERFACE)
    inline_bus.register()
    bus = dataclasses.replace(
        config.bus, interface=interface, channel=f"bench-bridge-{os.getpid()}"
    )
    config, period = dataclasses.replace(config, bus=bus), config.cycle.period_s
    out = {
        "loadavg_before": os.getloadavg()[0],
        "bare_seconds": min(BASELINE_S, seconds),
        "bus": interface,
    }
    out.update({f"bare_{k}": v for k, v in bare_loop(out["bare_seconds"], period).items()})
    probe, cpu, wall = measure(config, seconds)
    a = np.array(probe.rows, dtype=float)
    out.update(_timing(a[:, 0], a[:, 1].astype(bool), period))
    out.update(
        seconds=wall,
        faults=float(len(probe.faults)),
        tpdo_misses=float((a[:, 6] == 0).sum()),
        following_share=float(a[:, 7].mean()),
        cpu_share=cpu / wall,
        cpu_loop_thread_share=(probe.cpu[-1] - probe.cpu[0]) / float(a[-1, 8] - a[0, 8]),
    )
    for name, (i, j) in {
        **{k: v[:2] for k, v in PHASES.items()},
        "work": (0, 8),
        "head": (0, 3),
    }.items():
        us = (a[:, j] - a[:, i]) * 1e6
        out.update(
            {
                f"{name}_us_p50": float(np.median(us)),
                f"{name}_us_p99": float(np.percentile(us, 99)),
                f"{name}_us_max": float(us.max()),
            }
        )
    slack = (a[1:, 0] - a[:-1, 8]) * 1e6
    out.update(
        _bus(config, out["head_us_p50"]),
        slack_us_p50=float(np.median(slack)),
        slack_us_min=float(slack.min()),
    )
    loads = [r.bus_load for r in probe.reports] or [float("nan")]
    out.update(
        bus_load_measured_p50=float(np.median(loads)),
        bus_load_measured_max=float(max(loads)),
        stats_reports=float(len(probe.reports)),
        rate_nominal_hz=config.cycle.rate_hz,
    )
    log.info(
        "bridge cycle: %.2f Hz over %.0f s; period p99 %.0f µs, max %.0f µs; jitter p99 %.0f µs; "
        "overruns %d, "
        "TPDO misses %d; faults %s",
        out["rate_hz"],
        wall,
        out["period_us_p99"],
        out["period_us_max"],
        out["jitter_us_p99"],
        out["overruns"],
        out["tpdo_misses"],
        [f.message for f in probe.faults],
    )
    return out


def _ms(us: float) -> str:
    return fmt(us / 1e3) + " ms"


def _info(metric: str, median: str, notes: str, p99: str = "") -> tuple[str, ...]:
    return metric, median, p99, notes, "(info)", ""


def rows(r: dict) -> list[tuple[str, ...]]:
    nominal, ms = r["rate_nominal_hz"], _ms
    rate_ok = abs(r["rate_hz"] - nominal) <= TARGET_RATE_TOL * nominal
    return [
        (
            f"bare 2 ms timing loop, {r['bare_seconds']:.0f} s: period [baseline]",
            ms(r["bare_period_us_p50"]),
            ms(r["bare_period_us_p99"]),
            f"jitter p99 {ms(r['bare_jitter_us_p99'])}, max period "
            f"{ms(r['bare_period_us_max'])}, {r['bare_overruns']:.0f} overruns, "
            f"{r['bare_rate_hz']:.2f} Hz",
            "",
            "",
        ),
        (
            "achieved rate",
            f"{r['rate_hz']:.2f} Hz",
            "",
            f"bus {r.get('bus', 'virtual')}; {r['cycles']:,.0f} cycles in {r['seconds']:.0f} s; "
            f"{r['following_share']:.1%} of them following the stream",
            f"{nominal:g} Hz ± 0.5%",
            met(rate_ok),
        ),
        (
            "cycle period",
            ms(r["period_us_p50"]),
            ms(r["period_us_p99"]),
            f"max {ms(r['period_us_max'])}",
            "",
            "",
        ),
        (
            "jitter \\|period - 2 ms\\|",
            ms(r["jitter_us_p50"]),
            ms(r["jitter_us_p99"]),
            f"max {ms(r['jitter_us_max'])}; baseline p99 {ms(r['bare_jitter_us_p99'])}",
            f"p99 <= {TARGET_JITTER_US / 1e3:g} ms",
            met(r["jitter_us_p99"] <= TARGET_JITTER_US),
        ),
        (
            "overruns (start > 1 period late)",
            f"{r['overruns']:.0f}",
            "",
            f"{r['overrun_share']:.3%} of cycles; TPDO deadline misses {r['tpdo_misses']:.0f}",
            f"<= {TARGET_OVERRUN_SHARE:.1%} of cycles",
            met(r["overrun_share"] <= TARGET_OVERRUN_SHARE),
        ),
        ("faults during the run", f"{r['faults']:.0f}", "", "", "0", met(r["faults"] == 0)),
        _info(
            "work per cycle: start -> state published",
            ms(r["work_us_p50"]),
            f"max {ms(r['work_us_max'])}; "
            f"slack to next start p50 {ms(r['slack_us_p50'])}, min {ms(r['slack_us_min'])}",
            ms(r["work_us_p99"]),
        ),
        *[
            (
                f"  {p}",
                ms(r[f"{p}_us_p50"]),
                ms(r[f"{p}_us_p99"]),
                f"{note}; max {ms(r[f'{p}_us_max'])}",
                "",
                "",
            )
            for p, (_, _, note) in PHASES.items()
        ],
        _info(
            "bus load, measured (1 s stats reports)",
            f"{r['bus_load_measured_p50']:.1%}",
            f"{r['stats_reports']:.0f} reports; worst-case stuffing, heartbeats not counted",
            f"max {r['bus_load_measured_max']:.1%}",
        ),
        _info(
            "bus, our layout (6 RPDO 6 B + 6 TPDO 8 B + SYNC + heartbeats): worst-case load; limit",
            f"{r['bus_load_worst_case']:.1%}",
            f"{r['bits_per_cycle']:.0f} bit/cycle (worst-case stuffing); "
            f"limit {r['limit_hz']:.0f} Hz; achieved / limit = "
            f"**{r['rate_hz'] / r['limit_hz']:.2f}**",
        ),
        _info(
            "bus limit, issue's layout (12 PDO 8 B + SYNC)",
            f"{r['ref_limit_hz']:.0f} Hz",
            f"{r['ref_bits_per_cycle']:.0f} bit/cycle; achieved / limit = "
            f"**{r['rate_hz'] / r['ref_limit_hz']:.2f}**",
        ),
        _info(
            "real 1 Mbit/s bus: last TPDO1 after cycle start",
            ms(r["wire_last_tpdo_us_min"]),
            f"{ms(r['wire_last_tpdo_us_max'])} with worst-case stuffing (start -> first RPDO "
            f"{ms(r['head_us_p50'])} "
            "measured, then the frames back to back); they are read at the next cycle start, "
            f"{ms(r['tpdo_deadline_us'])} after this one: "
            f"{r['wire_tpdos_late_min']:.0f} to {r['wire_tpdos_late_max']:.0f} TPDO1 would be late",
        ),
        _info(
            "CPU share of the process (all threads)",
            f"{r['cpu_share']:.0%}",
            f"of one core; cycle thread alone "
            f"{r['cpu_loop_thread_share']:.0%} (incl. the {SPIN_S * 1e3:g} ms spin per cycle); "
            "load average "
            f"before {r['loadavg_before']:.2f}",
        ),
    ]


if __name__ == "__main__":
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument(
        "--seconds", type=float, default=60.0, help="length of the measured run (default 60)"
    )
    known, sys.argv[1:] = pre.parse_known_args()
    cli(lambda: run(known.seconds), __spec__.name)
