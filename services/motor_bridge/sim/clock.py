"""The drive's own clock: one thread per drive for everything that happens without a frame.

A real drive does not need the master to pass time. This thread produces the heartbeat,
steps the physics when no SYNC comes, sends event-driven TPDOs whose inhibit time ran out or
whose event timer expired, and watches the master (consumer heartbeat 0x1016, RPDO deadlines,
the optional SYNC watchdog). It sleeps until the earliest of those deadlines; while SYNC runs
it wakes about once per heartbeat period, so the cost per SYNC cycle does not change.

`DriveClock` is the thread; `ClockedNode` (a base of `CanopenSlave`) what it does at each
deadline; `EventTpdos` and `HeartbeatConsumer` the bookkeeping, with no thread and no I/O.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from services.motor_bridge.protocol.pdo_layout import HEARTBEAT_BASE
from services.motor_bridge.sim.pdo import PdoChannel

log = logging.getLogger("motor_bridge.sim.slave")

#: No SYNC this long: the drive's own clock steps the physics (a master that stalls for less
#: is caught up by the next SYNC, which integrates the time that passed).
OWN_CLOCK_AFTER_S = 0.05
OWN_TICK_S = 0.005  # own-clock step while the drive is powered or the axis moves
IDLE_TICK_S = 0.05  # ... and while it stands unpowered (nothing changes)
EMCY_HEARTBEAT = 0x8130  # CiA 301: life guard error or heartbeat error
EMCY_RPDO_TIMEOUT = 0x8250  # CiA 301: RPDO timeout
#: A SYNC later than this many periods integrates only this many (a paused process). A real
#: load keeps moving through a stall of the master's process; with a short cap, the sim lost
#: the stall's time and trailed its command by velocity x stall (a following-error fault on a
#: loaded machine that real drives would not see). 250 ms of physics costs a few ms to catch up.
MAX_CATCH_UP_CYCLES = 125


class DriveClock:
    """Calls `tick(now) -> next deadline (monotonic s) or None` whenever a deadline is due."""

    def __init__(self, name: str, tick: Callable[[float], float | None]):
        self.name, self.tick = name, tick
        self._wake = threading.Event()
        self._closed = False
        self._thread: threading.Thread | None = None
        self._scheduled: float | None = None  # the deadline the thread sleeps towards

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._run, name=f"{self.name}-clock", daemon=True
            )
            self._thread.start()
        self._wake.set()

    def poke(self) -> None:
        """Something changed a deadline: recompute it now (from the clock's own thread, the
        tick under way returns the new deadline anyway)."""
        if threading.current_thread() is not self._thread:
            self._wake.set()

    def wake_by(self, due: float) -> None:
        """Wake no later than `due` (a poke only when that is earlier than planned)."""
        scheduled = self._scheduled
        if scheduled is None or due < scheduled:
            self.poke()

    def close(self) -> None:
        self._closed = True
        self._wake.set()

    def _run(self) -> None:
        while not self._closed:
            self._scheduled = None  # a wake_by meanwhile pokes
            due = self._scheduled = self.tick(time.monotonic())
            if self._closed:
                return
            self._wake.wait(None if due is None else max(0.0, due - time.monotonic()))
            self._wake.clear()


class EventTpdos:
    """Event-driven TPDOs (transmission type 254/255): on change, not closer than the inhibit
    time, and at least every event timer (CiA 301). `send(cob_id, payload)` puts a frame out."""

    def __init__(self, send: Callable[[int, bytes], None]):
        self.send = send
        self.channels: list[PdoChannel] = []
        self._last: dict[int, tuple[float, bytes]] = {}  # COB-ID -> (sent at, payload)
        self._pending: dict[int, bytes] = {}

    def configure(self, channels: list[PdoChannel]) -> None:
        self.channels = [c for c in channels if c.event_driven]
        cobs = {c.cob_id for c in self.channels}
        self._last = {k: v for k, v in self._last.items() if k in cobs}
        self._pending = {k: v for k, v in self._pending.items() if k in cobs}

    def clear(self) -> None:
        self._last.clear()
        self._pending.clear()

    def update(self, values: dict, now: float) -> float | None:
        """Send what is due; returns the next deadline."""
        due, now = None, max(now, time.monotonic())  # `now` may be stale after waiting for the lock
        for ch in self.channels:
            payload = ch.codec.pack(*[values[k] for k in ch.keys])
            last = self._last.get(ch.cob_id)
            if last is None or payload != last[1] or (ch.event_s and now - last[0] >= ch.event_s):
                if last is not None and now - last[0] < ch.inhibit_s:
                    self._pending[ch.cob_id] = payload
                    next_at = last[0] + ch.inhibit_s
                else:
                    self._pending.pop(ch.cob_id, None)
                    self.send(ch.cob_id, payload)
                    now = (
                        time.monotonic()
                    )  # after the frame left: the inhibit time counts from here
                    self._last[ch.cob_id] = (now, payload)
                    next_at = now + ch.event_s if ch.event_s else None
            else:
                next_at = last[0] + ch.event_s if ch.event_s else None
            if next_at is not None and (due is None or next_at < due):
                due = next_at
        return due


class HeartbeatConsumer:
    """0x1016: entries (node id, time); monitoring of an entry starts with the first heartbeat
    received from that node and a heartbeat event is raised once per loss (CiA 301)."""

    def __init__(self):
        self.entries: dict[int, float] = {}  # producer node id -> timeout s
        self.last_seen: dict[int, float] = {}
        self.lost: set[int] = set()

    def configure(self, words: list[int]) -> None:
        entries = {}
        for word in words:
            node, ms = (word >> 16) & 0xFF, word & 0xFFFF
            if node and ms:
                entries[node] = ms / 1000.0
        self.last_seen = {
            n: t
            for n, t in self.last_seen.items()
            if n in entries and entries[n] == self.entries.get(n)
        }
        self.lost &= set(self.last_seen)
        self.entries = entries

    @staticmethod
    def check_entries(words: list[int]) -> bool:
        """False when two active entries name the same producer (SDO abort 0x06040043)."""
        nodes = [(w >> 16) & 0xFF for w in words if (w >> 16) & 0xFF and w & 0xFFFF]
        return len(nodes) == len(set(nodes))

    def seen(self, node: int, now: float) -> None:
        if node in self.entries:
            self.last_seen[node] = now
            self.lost.discard(node)

    def expired(self, now: float) -> tuple[list[int], float | None]:
        """Producers newly lost, and the next deadline."""
        lost, due = [], None
        for node, seen in self.last_seen.items():
            deadline = seen + self.entries[node]
            if node in self.lost:
                continue
            if now >= deadline:
                self.lost.add(node)
                lost.append(node)
            elif due is None or deadline < due:
                due = deadline
        return lost, due


class ClockedNode:
    """What `CanopenSlave` does on its own clock thread: `_tick(now)` does what is due and
    returns the next deadline (heartbeat, watchdogs, own-clock step, device timers, TPDO events)."""

    def _tick(self, now: float) -> float | None:
        """The clock thread: do what is due, return the next deadline."""
        with self._lock:
            dues = [
                self._heartbeat_tick(now),
                self._watchdogs(now),
                self._own_clock(now),
                self._device_timers(now),
                self._events(now),
            ]
        dues = [d for d in dues if d is not None]
        return min(dues) if dues else None

    def _own_clock(self, now: float) -> float | None:
        if not self.own_clock:
            return None
        if self._stepped_to is None:
            self._stepped_to = now
        if self._last_sync is not None and now - self._last_sync < OWN_CLOCK_AFTER_S:
            return self._last_sync + OWN_CLOCK_AFTER_S
        self._catch_up(now)
        return self._stepped_to + (OWN_TICK_S if self._moving else IDLE_TICK_S)

    def _catch_up(self, now: float) -> None:
        """Step the physics to `now` (whole periods) in the drive's present state."""
        if not self.own_clock or self._stepped_to is None:
            return
        cycles = int((now - self._stepped_to) / self.cycle_s)
        if cycles >= 1:
            self.sync_cycles = min(MAX_CATCH_UP_CYCLES, cycles)
            self._stepped_to = (
                now if cycles > MAX_CATCH_UP_CYCLES else self._stepped_to + cycles * self.cycle_s
            )
            self._cycle(None)

    def _watchdogs(self, now: float) -> float | None:
        dues = []
        lost, due = self.consumer.expired(now)
        if lost:
            self._catch_up(now)  # the axis moved on until now; the reaction starts from here
        for node in lost:
            log.info("%s: heartbeat of node %d lost", self.name, node)
            self._communication_lost(EMCY_HEARTBEAT, f"the heartbeat of node {node}")
        dues.append(due)
        if self.node.nmt.state == "OPERATIONAL":
            for cob, seen in list(self._rpdo_seen.items()):
                channel = self.objects.rpdos.get(cob)
                if channel is None or not channel.event_s or cob in self._rpdo_late:
                    continue
                if now - seen >= channel.event_s:
                    self._catch_up(now)
                    self._rpdo_late.add(cob)
                    self._communication_lost(EMCY_RPDO_TIMEOUT, f"RPDO 0x{cob:03X}")
                else:
                    dues.append(seen + channel.event_s)
            dues.append(self._sync_watchdog(now))
        dues = [d for d in dues if d is not None]
        return min(dues) if dues else None

    def _sync_watchdog(self, now: float) -> float | None:
        if self.sync_watchdog_s is None or self._last_sync is None:
            return None
        deadline = self._last_sync + self.sync_watchdog_s
        if now < deadline:
            return deadline
        if self._sync_lost_at != self._last_sync:
            self._sync_lost_at = self._last_sync
            self._sync_lost()
        return None

    def _sync_lost(self) -> None:
        """The master's SYNC stopped for sync_watchdog_s."""

    # ------------------------------------------------------------ heartbeat producer
    def _start_heartbeat(self, period_ms: int) -> None:
        resumed = not self._heartbeat_period
        self._heartbeat_period = period_ms / 1000.0
        if resumed:  # the first one at once
            self._heartbeat_next = time.monotonic()
        self.clock.poke()

    def _stop_heartbeat(self) -> None:
        self._heartbeat_period = 0.0

    def _heartbeat_tick(self, now: float) -> float | None:
        period = self._heartbeat_period
        if not period:
            return None
        if now >= self._heartbeat_next:
            if not self._silent and self.network is not None:
                self.network.send_message(
                    HEARTBEAT_BASE + self.node_id, bytes([self.node.nmt._state])
                )
            self._heartbeat_next += period
            if self._heartbeat_next <= now:  # late (a starved thread): no burst to catch up
                self._heartbeat_next = now + period
        return self._heartbeat_next
