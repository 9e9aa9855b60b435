"""The single-writer control loop: one thread owns the bus writes and the controller.

Each cycle: the TPDOs that answered the previous SYNC -> sample the setpoints -> controller ->
RPDOs + SYNC -> publish `arm/state/joints`; `arm/bridge/stats` once per stats period. The
drives' answers to this SYNC are read at the start of the next cycle (a pipeline): a drive
that has not answered within one period counts as a missed TPDO. The clock is `time.monotonic()`; the wait between cycles sleeps until the
next deadline (the only sleep, and it is the clock itself).

Setpoints on arrival (docs/motor_bridge_inputs.md): at most MAX_SETPOINTS_PER_CYCLE, and
SETPOINT_BUDGET_S of the cycle, are taken from the inbox per cycle (the rest wait in its
bounded ring); a payload over MAX_SETPOINT_BYTES is refused before it is decoded; a setpoint
is dropped, counted per reason and reported through a rate-limited `dropped_inputs` warning
when it does not decode, is stamped outside [now - SETPOINT_MAX_AGE_S, now +
SETPOINT_MAX_LEAD_S] on the bridge's clock, lies outside the joint limits or carriage
constraints, steps faster than the step bound from the setpoint before it, or is not later
than the newest one buffered.
"""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
from itertools import islice
from typing import Callable, Iterable

import numpy as np

from common.errors import MessageError
from common.inputs import DropCounter, stamp_problem
from common.messages import JointCommand
from common.realtime import request_fifo
from services.motor_bridge import busload
from services.motor_bridge.controller import BridgeController, CycleOutput, FaultEvent
from services.motor_bridge.hardware import CanHardware
from services.motor_bridge.setpoints import SetpointBuffer
from services.motor_bridge.stats import CycleStats, StatsReport

log = logging.getLogger("motor_bridge.loop")
NEW_STREAM_GAP_NS = 200_000_000     # 0.2 s without setpoints ends a stream
SETPOINT_CAPACITY = 512             # a plan published up to ~1 s ahead at the bridge's rate
CLOSE_TIMEOUT_S = 10.0    # the last cycle, then the safe stop (hardware.STOP_TIMEOUT_S at most)
SPIN_S = 0.0003     # the last stretch before a deadline is spun, not slept, to cut wake-up jitter
#: Setpoints decoded per cycle: ~10 us each, so a flood adds at most ~0.3 ms to a 2 ms cycle;
#: a stream sends one or two per cycle, and a backlog after a stall drains in a few cycles.
MAX_SETPOINTS_PER_CYCLE = 32
#: ... and no more than this much of the cycle: a payload that decodes but is refused later
#: (a stamp, a limit) costs a few times a plain decode.
SETPOINT_BUDGET_S = 0.0003
#: ... but at least this many are always taken, budget or not (8: a flood then costs ~0.5 ms at
#: worst, bench/bridge_flood.py): a stream at 500 Hz into a bridge
#: at 100 Hz sends 5 a cycle, and a budget spent on a preemption (a loaded machine) must not let
#: the backlog grow until every setpoint is stale when it is read.
MIN_SETPOINTS_PER_CYCLE = 8
MAX_SETPOINT_BYTES = 4096           # a setpoint is ~150 bytes; anything far larger is refused undecoded
#: The time window around the bridge's clock: the buffer holds ~1 s at 500 Hz, so a stamp
#: further ahead is never reached by the stream it belongs to; one older than the stale stop
#: (0.5 s at 500 Hz) could only be a stream that has already been stopped for.
SETPOINT_MAX_LEAD_S = 1.0
SETPOINT_MAX_AGE_S = 0.5
SETPOINTS_KEY = "cmd/joints"        # how drops are named when no key is given
#: First bytes of a msgpack map (fixmap, map 16, map 32): anything else is refused undecoded.
MAP_HEADERS = frozenset(range(0x80, 0x90)) | {0xDE, 0xDF}
DROP_REASONS = ("too_large", "malformed", "stamp", "limits", "step", "order")


class ControlLoop:
    def __init__(self, hardware: CanHardware, controller: BridgeController,
                 on_state: Callable[[int, int, CycleOutput], None],
                 on_fault: Callable[[FaultEvent], None],
                 on_stats: Callable[[StatsReport], None],
                 setpoint_inbox: Callable[[], Iterable] | None = None,
                 drops: DropCounter | None = None, setpoints_key: str = SETPOINTS_KEY):
        self.hw, self.ctl = hardware, controller
        # Drained by the cycle thread itself: raw `arm/cmd/joints` payloads (bytes, or anything
        # bytes() takes, e.g. zenoh.ZBytes) queued by the network without the GIL. A callback
        # per setpoint had to win the GIL from this thread, which a late cycle holds for a whole
        # switch interval: setpoints fell behind.
        self.setpoint_inbox = setpoint_inbox
        self.drops = drops or DropCounter("motor_bridge")
        self.setpoints_key = setpoints_key
        self.dropped = dict.fromkeys(DROP_REASONS, 0)     # setpoints dropped since start, per reason
        self.on_state, self.on_fault, self.on_stats = on_state, on_fault, on_stats
        cfg = controller.config
        self.period = cfg.cycle.period_s
        self.realtime_priority = cfg.cycle.realtime_priority
        self.stats = CycleStats.from_config(cfg)
        self.setpoints = SetpointBuffer(SETPOINT_CAPACITY)
        self.setpoint_lock = threading.Lock()
        self.min_lead_ns = 2**62          # the smallest (stamp - arrival) since the last stats
        self.intake_max_s, self.intake_max_n = 0.0, 0     # the costliest inbox intake since the last stats
        self._requests: list[tuple[str, threading.Event, list]] = []
        self._request_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bridge-cycle", daemon=True)
        self.cycle = 0
        self.changed = threading.Condition()      # notified after every cycle (for waiters)
        self._n_axes = len(controller.axes)

    # ---------------------------------------------------------------- from other threads
    def push_setpoint(self, stamp_ns: int, seq: int, position, velocity) -> bool:
        """Keep the newest setpoints; False when this one was dropped (and counted). A setpoint
        far after the newest one starts a new stream: interpolating across the gap from an old
        plan would be a jump."""
        now_ns = time.time_ns()
        problem = stamp_problem(stamp_ns, now_ns, SETPOINT_MAX_AGE_S, SETPOINT_MAX_LEAD_S)
        if problem is not None:
            return self.drop_setpoint("stamp", f"stamp_ns: {problem}")
        values = list(map(float, position))        # plain floats: the checks run per value
        violation = self.ctl.guard.check_bounds(values, self.ctl.command.tolist())
        if violation is not None:
            return self.drop_setpoint("limits", f"position: {violation.message}")
        with self.setpoint_lock:
            self.min_lead_ns = min(self.min_lead_ns, stamp_ns - now_ns)     # how close to late they come
            newest = self.setpoints.newest_stamp_ns
            if newest is not None and stamp_ns - newest > NEW_STREAM_GAP_NS:
                self.setpoints.clear()
                newest = None
            step = None if newest is None else self._step_problem(stamp_ns, newest, np.array(values))
            pushed = step is None and self.setpoints.push(stamp_ns, seq, values, velocity)
        if step is not None:
            return self.drop_setpoint("step", f"position: {step}")
        if not pushed:
            return self.drop_setpoint("order", f"seq {seq} / stamp_ns {stamp_ns}: not later than the newest setpoint")
        return True

    def _step_problem(self, stamp_ns: int, newest_ns: int, position: np.ndarray) -> str | None:
        """Whether the way from the newest buffered setpoint to this one breaks the step bound."""
        if stamp_ns <= newest_ns:
            return None          # the buffer drops it as out of order
        cycles = (stamp_ns - newest_ns) / 1e9 / self.period
        steps = np.abs(position - self.setpoints.newest_position) / max(cycles, 1.0)
        over = np.flatnonzero(steps > np.asarray(self.ctl.guard.max_step) + self.ctl.guard.tolerance)
        if not len(over):
            return None
        k = int(over[0])
        return (f"{self.ctl.names[k]} moves {steps[k]:.4g} per cycle from the setpoint before it "
                f"(max_step {self.ctl.guard.max_step[k]:g})")

    def drop_setpoint(self, reason: str, detail: str) -> bool:
        """Count a dropped setpoint; the warning (rate-limited) names the key and the reason."""
        self.dropped[reason] = self.dropped.get(reason, 0) + 1
        self.drops.drop(self.setpoints_key, f"{reason}: {detail}")
        return False

    def take_setpoint(self, payload) -> bool:
        """One raw arm/cmd/joints payload: size first, then decode, then push_setpoint."""
        size = len(payload)
        if size > MAX_SETPOINT_BYTES:
            return self.drop_setpoint("too_large", f"payload: {size} bytes (at most {MAX_SETPOINT_BYTES})")
        raw = bytes(payload)
        if not raw or raw[0] not in MAP_HEADERS:
            return self.drop_setpoint("malformed", "payload: expected a msgpack map")
        try:
            cmd = JointCommand.from_bytes(raw)
        except MessageError as exc:
            return self.drop_setpoint("malformed", str(exc))
        return self.push_setpoint(cmd.stamp_ns, cmd.seq, cmd.position, cmd.velocity)

    def request(self, what: str, timeout_s: float = 1.0) -> None:
        """Hand a request to the cycle thread; raises what the controller raised."""
        done, result = threading.Event(), []
        with self._request_lock:
            self._requests.append((what, done, result))
        if not done.wait(timeout_s):
            raise TimeoutError(f"the control loop did not take {what!r} within {timeout_s} s")
        if result and isinstance(result[0], Exception):
            raise result[0]

    def wait_until(self, predicate: Callable[[BridgeController], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while not predicate(self.ctl):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.changed.wait(left)
        return True

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(CLOSE_TIMEOUT_S)

    # ---------------------------------------------------------------- the cycle thread
    def _take_requests(self) -> None:
        with self._request_lock:
            pending, self._requests = self._requests, []
        for what, done, result in pending:
            try:
                self.ctl.request(what)
            except Exception as exc:      # handed back to the caller's thread
                result.append(exc)
            done.set()

    def _intake(self) -> None:
        """This cycle's setpoints from the inbox, within MAX_SETPOINTS_PER_CYCLE and SETPOINT_BUDGET_S."""
        t0, cpu0 = time.monotonic(), time.thread_time()
        n = 0
        for payload in islice(self.setpoint_inbox(), MAX_SETPOINTS_PER_CYCLE):
            n += 1
            self.take_setpoint(payload)
            if n >= MIN_SETPOINTS_PER_CYCLE and time.monotonic() - t0 > SETPOINT_BUDGET_S:
                break            # the rest wait in the inbox's ring
        # The cost in CPU time: on a loaded machine the thread may be preempted in the middle.
        self.intake_max_s = max(self.intake_max_s, time.thread_time() - cpu0)
        self.intake_max_n = max(self.intake_max_n, n)

    def _set_priority(self) -> None:
        request_fifo(self.realtime_priority, "the cycle thread")

    def _run(self) -> None:
        self._set_priority()
        next_start = time.monotonic()
        last_stats = next_start
        previous_sample_ns = None
        while not self._stop.is_set():
            start = time.monotonic()
            overrun = start - next_start > self.period
            self.stats.record(start, overrun)
            # The answers to the previous SYNC: they had a whole period to arrive (a real bus
            # needs ~1.3-1.6 ms for this cycle's frames), and waiting for them mid-cycle would
            # not make the measurement any fresher.
            feedback = self.hw.read(start)
            self.stats.count_frame(busload.TPDO1_BYTES, sum(feedback.received))
            self._take_requests()
            if self.setpoint_inbox is not None:
                self._intake()
            now_ns = time.time_ns()
            with self.setpoint_lock:
                sample = self.setpoints.sample(now_ns)
            # The step bound widens with the time between the setpoint samples, not between cycle
            # starts: a stall inside a cycle (before this point) moves the sample on as far.
            elapsed = None if previous_sample_ns is None else max(now_ns - previous_sample_ns, 0) / 1e9
            previous_sample_ns = now_ns
            ages = [start - seen for seen in self.hw.heartbeat_seen]
            out = self.ctl.step(feedback, sample, self.hw.drain_events(), ages, elapsed)
            if not self.ctl.following:      # a plan from before a stop or a fault is void
                with self.setpoint_lock:
                    self.setpoints.clear()
            self.hw.write(out.controlwords, out.targets, out.velocity_offsets)
            self.stats.count_frame(busload.RPDO_BYTES, self._n_axes)
            self.stats.count_frame(busload.RPDO2_BYTES, sum(v is not None for v in out.velocity_offsets))
            self.stats.count_frame(busload.SYNC_BYTES)
            self.cycle += 1
            for fault in out.faults:
                self.on_fault(fault)
            self.on_state(now_ns, self.cycle, out)
            with self.changed:
                self.changed.notify_all()
            if start - last_stats >= self.ctl.config.cycle.stats_period_s:
                last_stats = start
                self.drops.flush()
                with self.setpoint_lock:
                    lead_ns, self.min_lead_ns = self.min_lead_ns, 2**62
                report = dataclasses.replace(self.stats.report(), setpoints_per_cycle_max=self.intake_max_n,
                                             setpoint_intake_cpu_max_us=self.intake_max_s * 1e6,
                                             setpoint_lead_min_ms=lead_ns / 1e6 if lead_ns < 2**62 else None)
                self.intake_max_s, self.intake_max_n = 0.0, 0
                self.on_stats(report)
            next_start += self.period
            if next_start < time.monotonic():            # late: skip ahead rather than burst
                next_start = time.monotonic()
            self._sleep_until(next_start)
        # The last act of the bus's owner: the drives stopped, disabled and pre-operational at
        # once, not after the service has closed its Zenoh handles (hardware.close skips it then).
        safe_stop = getattr(self.hw, "safe_stop", None)
        if safe_stop is not None:
            try:
                safe_stop()
            except Exception as exc:        # the drives' own watch of the bridge remains
                log.error("safe stop incomplete: %s", exc)

    def _sleep_until(self, t: float) -> None:
        left = t - time.monotonic()
        if left > SPIN_S:
            self._stop.wait(left - SPIN_S)
        while time.monotonic() < t:
            time.sleep(0)        # spin, but hand the GIL to the drives' and the network's threads
