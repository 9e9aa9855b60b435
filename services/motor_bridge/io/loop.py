"""The single-writer control loop: one thread owns the bus and the controller.

Each cycle (read -> step -> write, as ros2_control_node's loop): the TPDOs that answered the
previous SYNC -> the operator's requests -> this cycle's setpoints -> the controller -> RPDOs +
SYNC -> publish `arm/state/joints`; then any SDO work asked for (a homing mode switch: one
transfer a cycle, as ros2_control's ControllerManager::manage_switch does it inside its loop);
`arm/bridge/stats` once per stats period. The drives' answers to this SYNC are read at the
start of the next cycle (a pipeline): a drive that has not answered within one period counts
as a missed TPDO. The clock is `time.monotonic()`; the wait between cycles sleeps until the
next deadline (the only sleep, and it is the clock itself).

Setpoints on arrival (docs/motor_bridge_inputs.md): at most MAX_SETPOINTS_PER_CYCLE, and
SETPOINT_BUDGET_S of the cycle, are taken from the inbox per cycle (the rest wait in its
bounded ring); a payload over MAX_SETPOINT_BYTES is refused before it is decoded; a setpoint
is dropped, counted per reason and reported through a rate-limited `dropped_inputs` warning
when it does not decode, is stamped outside [now - SETPOINT_MAX_AGE_S, now +
SETPOINT_MAX_LEAD_S] on the bridge's clock (core/follower.py), lies outside the joint limits
or carriage constraints, steps faster than the step bound from the setpoint before it, or is
not later than the newest one buffered.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from itertools import islice

from common.errors import MessageError
from common.inputs import DropCounter
from common.messages import JointCommand
from common.realtime import request_fifo
from services.motor_bridge.core.controller import BridgeController
from services.motor_bridge.core.stats import CycleStats, StatsReport
from services.motor_bridge.core.types import CycleOutput, FaultEvent
from services.motor_bridge.io.hardware import CanHardware
from services.motor_bridge.io.mode_switch import ModeSwitch
from services.motor_bridge.protocol import pdo_layout

log = logging.getLogger("motor_bridge.loop")
CLOSE_TIMEOUT_S = 10.0  # the last cycle, then the safe stop (hardware.STOP_TIMEOUT_S at most)
SPIN_S = 0.0003  # the last stretch before a deadline is spun, not slept, to cut wake-up jitter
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
MAX_SETPOINT_BYTES = 4096  # a setpoint is ~150 bytes; anything far larger is refused undecoded
SETPOINTS_KEY = "cmd/joints"  # how drops are named when no key is given
#: First bytes of a msgpack map (fixmap, map 16, map 32): anything else is refused undecoded.
MAP_HEADERS = frozenset(range(0x80, 0x90)) | {0xDE, 0xDF}
DROP_REASONS = ("too_large", "malformed", "stamp", "limits", "step", "order")
NO_LEAD = 2**62


@dataclass(frozen=True)
class LoopStatus:
    """What the cycle thread left after its last cycle, for other threads to read."""

    cycle: int
    states: tuple[str, ...]
    fault: FaultEvent | None
    fault_cleared: bool
    all_enabled: bool
    enabled: bool  # any drive enabled, or asked to be: the arm may move
    measured: tuple[float, ...]
    homing_axis: int | None
    homed: bool | None  # the homing axis' outcome (None: running, or no homing)


class ControlLoop:
    def __init__(
        self,
        hardware: CanHardware,
        controller: BridgeController,
        on_state: Callable[[int, int, CycleOutput], None],
        on_fault: Callable[[FaultEvent], None],
        on_stats: Callable[[StatsReport], None],
        setpoint_inbox: Callable[[], Iterable] | None = None,
        drops: DropCounter | None = None,
        setpoints_key: str = SETPOINTS_KEY,
    ):
        self.hw, self.ctl = hardware, controller
        self.axes = controller.axes
        # Drained by the cycle thread itself: raw `arm/cmd/joints` payloads (bytes, or anything
        # bytes() takes, e.g. zenoh.ZBytes) queued by the network without the GIL. A callback
        # per setpoint had to win the GIL from this thread, which a late cycle holds for a whole
        # switch interval: setpoints fell behind.
        self.setpoint_inbox = setpoint_inbox
        self.drops = drops or DropCounter("motor_bridge")
        self.setpoints_key = setpoints_key
        self.dropped = dict.fromkeys(DROP_REASONS, 0)  # setpoints dropped since start, per reason
        self.on_state, self.on_fault, self.on_stats = on_state, on_fault, on_stats
        cfg = controller.config
        self.period = cfg.cycle.period_s
        self.realtime_priority = cfg.cycle.realtime_priority
        self.stats = CycleStats.from_config(cfg)
        self.setpoints = controller.follower.setpoints
        self.min_lead_ns = NO_LEAD  # the smallest (stamp - arrival) since the last stats
        self.intake_max_s, self.intake_max_n = (
            0.0,
            0,
        )  # the costliest inbox intake since the last stats
        self._requests: list[tuple[str, threading.Event, list]] = []
        self._request_lock = threading.Lock()
        self._jobs: list[tuple[ModeSwitch, threading.Event, list]] = []
        # Services whose liveliness token went away, appended by Zenoh's thread: a deque's append
        # and popleft need no lock, so the cycle only checks whether it is empty.
        self._lost: collections.deque[str] = collections.deque()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bridge-cycle", daemon=True)
        self.cycle = 0
        self.status = self._status()
        self.changed = threading.Condition()  # notified after every cycle (for waiters)
        self._n_axes = len(controller.axes)

    # ---------------------------------------------------------------- from other threads
    def push_setpoint(self, stamp_ns: int, seq: int, position, velocity) -> bool:
        """Keep the newest setpoints; False when this one was dropped (and counted)."""
        now_ns = time.time_ns()
        refused = self.ctl.follower.push(stamp_ns, seq, position, velocity, now_ns)
        if refused is None or refused[0] in ("step", "order"):
            self.min_lead_ns = min(
                self.min_lead_ns, stamp_ns - now_ns
            )  # how close to late they come
        if refused is not None:
            return self.drop_setpoint(*refused)
        return True

    def drop_setpoint(self, reason: str, detail: str) -> bool:
        """Count a dropped setpoint; the warning (rate-limited) names the key and the reason."""
        self.dropped[reason] = self.dropped.get(reason, 0) + 1
        self.drops.drop(self.setpoints_key, f"{reason}: {detail}")
        return False

    def take_setpoint(self, payload) -> bool:
        """One raw arm/cmd/joints payload: size first, then decode, then push_setpoint."""
        size = len(payload)
        if size > MAX_SETPOINT_BYTES:
            return self.drop_setpoint(
                "too_large", f"payload: {size} bytes (at most {MAX_SETPOINT_BYTES})"
            )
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
        self._handover(self._requests, what, timeout_s, f"the control loop did not take {what!r}")

    def service_lost(self, service: str) -> None:
        """A watched service's token went away: the next cycle decides (core/watch.py). Never
        blocks (Zenoh's callback thread)."""
        self._lost.append(service)

    def switch_mode(self, axis_index: int, mode, timeout_s: float) -> None:
        """Axis `axis_index`'s mode of operation over SDO, done by the cycle thread (one SDO
        transfer a cycle, between its SYNCs); raises StartupError when the drive does not follow."""
        job = ModeSwitch(self.hw.startups[axis_index], mode, timeout_s)
        self._handover(
            self._jobs, job, timeout_s + 1.0, f"the mode switch of axis {axis_index} did not end"
        )

    def _handover(self, queue: list, item, timeout_s: float, late: str) -> None:
        done, result = threading.Event(), []
        with self._request_lock:
            queue.append((item, done, result))
        if not done.wait(timeout_s):
            raise TimeoutError(f"{late} within {timeout_s:g} s")
        if result and isinstance(result[0], Exception):
            raise result[0]

    def wait_for(self, predicate: Callable[[LoopStatus], bool], timeout_s: float) -> bool:
        """Wait for the status after a cycle to satisfy `predicate` (other threads)."""
        return self._wait(lambda: predicate(self.status), timeout_s)

    def wait_until(self, predicate: Callable[[BridgeController], bool], timeout_s: float) -> bool:
        """Wait for the controller after a cycle to satisfy `predicate` (in-process tests and
        benchmarks, which look at more than the status)."""
        return self._wait(lambda: predicate(self.ctl), timeout_s)

    def _wait(self, done: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while not done():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.changed.wait(left)
        return True

    def enable_blocker(self) -> str:
        return self.ctl.enable_blocker()

    def homing_report(self, i: int) -> str:
        return self.ctl.homing_report(i)

    def start(self) -> None:
        self._thread.start()

    on_ready = start  # the service runner's hook: the cycle starts once the service is declared

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(CLOSE_TIMEOUT_S)

    # ---------------------------------------------------------------- the cycle thread
    def _take_requests(self) -> list[threading.Event]:
        """The requests posted since the last cycle, handed to the controller; their callers are
        released once this cycle's status shows them (LoopStatus)."""
        with self._request_lock:
            pending, self._requests = self._requests, []
        for what, _done, result in pending:
            try:
                self.ctl.request(what)
            except Exception as exc:  # handed back to the caller's thread
                result.append(exc)
        return [done for _, done, _ in pending]

    def _run_jobs(self) -> None:
        """SDO work asked for by other threads: one step of each a cycle, after the SYNC."""
        with self._request_lock:
            jobs = list(self._jobs)
        for entry in jobs:
            job, done, result = entry
            try:
                finished = job.step(time.monotonic())
            except Exception as exc:  # handed back to the caller's thread
                result.append(exc)
                finished = True
            if finished:
                with self._request_lock:
                    self._jobs.remove(entry)
                done.set()

    def _intake(self) -> None:
        """This cycle's setpoints from the inbox, within MAX_SETPOINTS_PER_CYCLE and
        SETPOINT_BUDGET_S."""
        t0, cpu0 = time.monotonic(), time.thread_time()
        n = 0
        for payload in islice(self.setpoint_inbox(), MAX_SETPOINTS_PER_CYCLE):
            n += 1
            self.take_setpoint(payload)
            if n >= MIN_SETPOINTS_PER_CYCLE and time.monotonic() - t0 > SETPOINT_BUDGET_S:
                break  # the rest wait in the inbox's ring
        # The cost in CPU time: on a loaded machine the thread may be preempted in the middle.
        self.intake_max_s = max(self.intake_max_s, time.thread_time() - cpu0)
        self.intake_max_n = max(self.intake_max_n, n)

    def _take_lost(self) -> list[str]:
        lost = []
        while self._lost:
            lost.append(self._lost.popleft())
        for service in lost:  # whether it stopped the drives, the fault says (arm/fault)
            log.info("the %s's liveliness token went away", service)
        return lost

    def _status(self) -> LoopStatus:
        life = self.ctl.lifecycle
        homing = life.homing_axis
        return LoopStatus(
            self.cycle,
            tuple(life.states),
            life.fault,
            life.fault_cleared,
            life.all_enabled,
            life.enabled,
            tuple(life.measured.tolist()),
            homing,
            None if homing is None else life.homed(homing),
        )

    def _run(self) -> None:
        request_fifo(self.realtime_priority, "the cycle thread")
        next_start = time.monotonic()
        last_stats = next_start
        previous_sample_ns = None
        while not self._stop.is_set():
            start = time.monotonic()
            previous_sample_ns = self._cycle(
                start, start - next_start > self.period, previous_sample_ns
            )
            if self._jobs:
                self._run_jobs()
            if start - last_stats >= self.ctl.config.cycle.stats_period_s:
                last_stats = start
                self._report_stats()
            next_start += self.period
            if next_start < time.monotonic():  # late: skip ahead rather than burst
                next_start = time.monotonic()
            self._sleep_until(next_start)
        # The last act of the bus's owner: the drives stopped, disabled and pre-operational at
        # once, not after the service has closed its Zenoh handles (hardware.close skips it then).
        safe_stop = getattr(self.hw, "safe_stop", None)
        if safe_stop is not None:
            try:
                safe_stop()
            except Exception as exc:  # the drives' own watch of the bridge remains
                log.error("safe stop incomplete: %s", exc)

    def _cycle(self, start: float, overrun: bool, previous_sample_ns: int | None) -> int:
        """One cycle; returns this cycle's sample time."""
        self.stats.record(start, overrun)
        # The answers to the previous SYNC: they had a whole period to arrive (a real bus
        # needs ~1.3-1.6 ms for this cycle's frames), and waiting for them mid-cycle would
        # not make the measurement any fresher.
        feedback = self.hw.read(start)
        self.stats.count_frame(pdo_layout.TPDO1_BYTES, sum(feedback.received))
        taken = self._take_requests()
        if self.setpoint_inbox is not None:
            self._intake()
        now_ns = time.time_ns()
        sample = self.ctl.follower.sample(now_ns)
        # The step bound widens with the time between the setpoint samples, not between cycle
        # starts: a stall inside a cycle (before this point) moves the sample on as far.
        elapsed = None if previous_sample_ns is None else max(now_ns - previous_sample_ns, 0) / 1e9
        ages = [start - seen for seen in self.hw.heartbeat_seen]
        lost = self._take_lost() if self._lost else ()
        out = self.ctl.step(feedback, sample, self.hw.drain_events(), ages, elapsed, lost)
        self.hw.write(out.controlwords, out.targets, out.velocity_offsets)
        self.stats.count_frame(pdo_layout.RPDO1_BYTES, self._n_axes)
        self.stats.count_frame(
            pdo_layout.RPDO2_BYTES, sum(v is not None for v in out.velocity_offsets)
        )
        self.stats.count_frame(pdo_layout.SYNC_BYTES)
        self.cycle += 1
        for fault in out.faults:
            self.on_fault(fault)
        self.on_state(now_ns, self.cycle, out)
        self.status = self._status()
        for done in taken:
            done.set()
        with self.changed:
            self.changed.notify_all()
        return now_ns

    def _report_stats(self) -> None:
        self.drops.flush()
        lead_ns, self.min_lead_ns = self.min_lead_ns, NO_LEAD
        report = dataclasses.replace(
            self.stats.report(),
            setpoints_per_cycle_max=self.intake_max_n,
            setpoint_intake_cpu_max_us=self.intake_max_s * 1e6,
            setpoint_lead_min_ms=lead_ns / 1e6 if lead_ns < NO_LEAD else None,
        )
        self.intake_max_s, self.intake_max_n = 0.0, 0
        self.on_stats(report)

    def _sleep_until(self, t: float) -> None:
        left = t - time.monotonic()
        if left > SPIN_S:
            self._stop.wait(left - SPIN_S)
        while time.monotonic() < t:
            time.sleep(0)  # spin, but hand the GIL to the drives' and the network's threads
