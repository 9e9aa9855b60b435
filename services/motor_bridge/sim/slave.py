"""The CANopen side of a simulated drive: NMT, SDO, heartbeat, PDOs, EMCY, and going silent.

canopen's LocalNode provides the SDO server and the NMT slave state; this class routes SYNC
and RPDOs to the device behind it (`SimDrive`), sends its TPDOs as the master mapped them
(synchronous at SYNC, event-driven on change), and gates everything so a fault injection can
silence the node. NMT per CiA 301: PDOs only in OPERATIONAL, SDO in PRE-OPERATIONAL and
OPERATIONAL; leaving OPERATIONAL for PRE-OPERATIONAL changes nothing in the drive, STOPPED and
the resets are a communication loss (0x6007 decides). The drive's own clock (`clock.py`)
passes time with or without SYNC.
"""

from __future__ import annotations

import logging
import threading
import time

import canopen
from canopen.sdo import SdoAbortedError

from services.motor_bridge.protocol import cia402
from services.motor_bridge.protocol.pdo_layout import HEARTBEAT_BASE, PDO_INVALID, NmtCommand
from services.motor_bridge.sim.clock import (
    MAX_CATCH_UP_CYCLES,
    ClockedNode,
    DriveClock,
    EventTpdos,
    HeartbeatConsumer,
)
from services.motor_bridge.sim.comm_objects import (
    CONSUMER_HEARTBEAT,
    CONSUMER_HEARTBEAT_ENTRIES,
    EMCY_COB_ID_OBJECT,
    SYNC_COB_ID_OBJECT,
)
from services.motor_bridge.sim.objects import DriveObjects, Key
from services.motor_bridge.sim.pdo import ABORT_INCOMPATIBLE, ABORT_VALUE_RANGE

log = logging.getLogger("motor_bridge.sim.slave")


class CanopenSlave(ClockedNode):
    """A LocalNode with gated reception; subclasses implement `_cycle` and the hooks below."""

    def __init__(
        self,
        node_id: int,
        od: canopen.ObjectDictionary,
        allowed: dict[Key, frozenset[int]],
        name: str = "",
        cycle_s: float = 0.002,
    ):
        self.name = name or f"node{node_id}"
        self.cycle_s = cycle_s
        self.node = canopen.LocalNode(node_id, od)
        self.network: canopen.Network | None = None
        self._lock = threading.RLock()
        self._rpdo_cobs: set[int] = set()
        self.sync_count = 0
        self.realtime = False  # True: a late SYNC integrates the time that really passed
        self.own_clock = True  # False: time passes only at SYNC (bit-exact lockstep tests)
        # Seconds without SYNC while OPERATIONAL after which the simulator takes the master as
        # gone and quick-stops (not a CiA object: the sim's option --sync-watchdog-ms). None: never.
        self.sync_watchdog_s: float | None = None
        self.sync_cycles = 1  # periods the current step stands for
        self._last_sync: float | None = None
        self._stepped_to: float | None = None  # monotonic time the physics has reached
        self._sync_lost_at: float | None = None
        self.error_register = 0
        self._bus_off = self._heartbeat_lost = False
        self._emcy_backlog: list[int] = []
        self._pending: dict[Key, int] = {}
        self._sync_sent: dict[int, bytes] = {}
        self._rpdo_seen: dict[int, float] = {}
        self._rpdo_late: set[int] = set()
        self._sync_cob = self._emcy_cob = None
        self.event_tpdos = EventTpdos(self._send)
        self.consumer = HeartbeatConsumer()
        self._consumer_cobs: set[int] = set()
        self._heartbeat_period = 0.0
        self._heartbeat_next = 0.0
        self.clock = DriveClock(self.name, self._tick)
        self.objects = DriveObjects(
            self.node, allowed, self._written, self._on_pdos_changed, self._check_write
        )
        self.values = self.objects.values
        self._on_pdos_changed()
        self.node.nmt.start_heartbeat = self._start_heartbeat  # canopen calls these itself, too
        self.node.nmt.stop_heartbeat = self._stop_heartbeat

    # ------------------------------------------------------------ hooks for the device
    def _cycle(self, latched: dict[Key, int] | None) -> None:
        """One step of `sync_cycles` periods; `latched` holds the synchronous RPDO values (None
        unless OPERATIONAL at a SYNC)."""
        raise NotImplementedError

    def _apply_rpdo(self, decoded: dict[Key, int]) -> None:
        """An event-driven RPDO (transmission type 254/255), applied on reception."""

    def _object_written(self, index: int, subindex: int, value: int) -> None:
        """After an SDO download."""

    def _check_object(self, index: int, subindex: int, value: int) -> None:
        """Before an SDO download is stored: raise SdoAbortedError to refuse it."""

    def _communication_lost(self, code: int, what: str) -> None:
        """The master is gone (heartbeat, RPDO deadline, NMT stopped/reset): 0x6007's reaction."""

    def _reset_application(self) -> None:
        """NMT reset node or power-up: the device's own state back to power-up."""

    def _device_timers(self, now: float) -> float | None:
        """The device's own deadlines (mode switch lag, ...): act on what is due, return the
        next."""
        return None

    @property
    def _moving(self) -> bool:
        """Powered or in motion: the own clock steps often."""
        return True

    # ------------------------------------------------------------ network
    @property
    def node_id(self) -> int:
        return self.node.id

    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    def attach(self, network: canopen.Network) -> None:
        """Join `network`; SDO and NMT reception go through gates so faults can silence them."""
        network.add_node(self.node)
        self.network, nid = network, self.node_id
        network.unsubscribe(0x600 + nid, self.node.sdo.on_request)
        network.unsubscribe(0, self.node.nmt.on_command)
        network.subscribe(0x600 + nid, self._on_sdo)
        network.subscribe(0, self._on_nmt)
        self._comm_objects_changed()
        self._on_pdos_changed()

    def start(self) -> None:
        """Power-up: boot-up message, then PRE-OPERATIONAL (heartbeat as 0x1017 says)."""
        with self._lock:
            self.node.nmt.state = "INITIALISING"
            self.node.nmt.state = "PRE-OPERATIONAL"
            self.clock.start()

    def stop(self) -> None:
        with self._lock:
            self.clock.close()
            if self.network is None:
                return
            net, nid = self.network, self.node_id
            subscribed = (
                (0x600 + nid, self._on_sdo),
                (0, self._on_nmt),
                *(((self._sync_cob, self._on_sync),) if self._sync_cob is not None else ()),
                *((c, self._on_rpdo) for c in self._rpdo_cobs),
                *((c, self._on_consumer_heartbeat) for c in self._consumer_cobs),
            )
            for cob, callback in subscribed:
                net.unsubscribe(cob, callback)
            self._rpdo_cobs.clear()
            self._consumer_cobs.clear()
            self.network = None
            net.subscribe(0x600 + nid, self.node.sdo.on_request)  # what remove_network takes off
            net.subscribe(0, self.node.nmt.on_command)
            del net[nid]

    def _send(self, cob_id: int, payload: bytes) -> None:
        if self.network is not None and not self._bus_off:
            self.network.send_message(cob_id, payload)

    def _resubscribe(self, have: set[int], want: set[int], callback) -> set[int]:
        for cob in have - want:
            self.network.unsubscribe(cob, callback)
        for cob in want - have:
            self.network.subscribe(cob, callback)
        return want

    def _on_pdos_changed(self) -> None:
        if not hasattr(self, "objects"):
            return  # DriveObjects' first build; attach() follows
        self.event_tpdos.configure(self.objects.tpdos)
        if self.network is None:
            return
        self._rpdo_cobs = self._resubscribe(self._rpdo_cobs, set(self.objects.rpdos), self._on_rpdo)
        self._rpdo_seen = {c: t for c, t in self._rpdo_seen.items() if c in self._rpdo_cobs}
        self.clock.poke()

    def _comm_objects_changed(self) -> None:
        """0x1005 (SYNC), 0x1014 (EMCY) or 0x1016 (consumer heartbeat) changed, or a reset."""
        sync = self.values[(SYNC_COB_ID_OBJECT, 0)] & 0x7FF
        if self.network is not None and sync != self._sync_cob:
            if self._sync_cob is not None:
                self.network.unsubscribe(self._sync_cob, self._on_sync)
            self.network.subscribe(sync, self._on_sync)
            self._sync_cob = sync
        emcy = self.values[(EMCY_COB_ID_OBJECT, 0)]
        self._emcy_cob = None if emcy & PDO_INVALID else emcy & 0x7FF
        self.consumer.configure(self._consumer_words())
        if self.network is not None:
            want = {HEARTBEAT_BASE + n for n in self.consumer.entries}
            self._consumer_cobs = self._resubscribe(
                self._consumer_cobs, want, self._on_consumer_heartbeat
            )
        self.clock.poke()

    def _consumer_words(self) -> list[int]:
        return [
            self.values[(CONSUMER_HEARTBEAT, k)] for k in range(1, CONSUMER_HEARTBEAT_ENTRIES + 1)
        ]

    @property
    def _silent(self) -> bool:
        return self._bus_off or self._heartbeat_lost

    # ------------------------------------------------------------ SDO and NMT
    def _on_sdo(self, can_id, data, timestamp) -> None:
        if self._silent or self.node.nmt.state in ("STOPPED", "INITIALISING"):
            return
        with self._lock:
            self.node.sdo.on_request(can_id, data, timestamp)

    def _check_write(self, index: int, subindex: int, value: int) -> None:
        if index == SYNC_COB_ID_OBJECT and value & ~0x7FF:
            raise SdoAbortedError(ABORT_VALUE_RANGE)  # a SYNC consumer only, 11-bit ids
        if index == EMCY_COB_ID_OBJECT and value & ~(PDO_INVALID | 0x7FF):
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        if index == CONSUMER_HEARTBEAT and subindex > 0:
            words = self._consumer_words()
            words[subindex - 1] = value
            if not HeartbeatConsumer.check_entries(words):
                raise SdoAbortedError(ABORT_INCOMPATIBLE)  # one producer in two entries
        self._check_object(index, subindex, value)

    def _written(self, index: int, subindex: int, value: int) -> None:
        with self._lock:
            if index in (SYNC_COB_ID_OBJECT, EMCY_COB_ID_OBJECT, CONSUMER_HEARTBEAT):
                self._comm_objects_changed()
            elif index == cia402.HEARTBEAT_TIME:
                self._heartbeat_changed()
            self._object_written(index, subindex, value)
            self._events(time.monotonic())

    def _on_nmt(self, can_id, data, timestamp) -> None:
        if self._silent or len(data) < 2 or data[1] not in (0, self.node_id):
            return
        with self._lock:
            command = data[0]
            if command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
                self._communication_lost(0, "an NMT reset")
                self._reset(communication_only=command == NmtCommand.RESET_COMMUNICATION)
                return
            was = self.node.nmt.state
            self.node.nmt.on_command(can_id, data, timestamp)
            now = self.node.nmt.state
            if now == "STOPPED" and was != "STOPPED":
                self._communication_lost(0, "NMT stopped")
            if now == "OPERATIONAL" and was != now:
                self._rpdo_seen.clear()  # RPDO deadlines start with the first RPDO
                self._rpdo_late.clear()
            self.clock.poke()

    def _reset(self, communication_only: bool) -> None:
        self._stop_heartbeat()
        self._pending.clear()
        self._sync_sent.clear()
        self.event_tpdos.clear()
        self.objects.reset(communication_only)
        if not communication_only:
            self._reset_application()
        self._comm_objects_changed()
        self.consumer.last_seen.clear()
        self.consumer.lost.clear()
        self.start()

    def power_cycle(self) -> None:
        """The drive reboots by itself (power loss, watchdog): boot-up message, every object
        back to its default, PRE-OPERATIONAL, SWITCH ON DISABLED. The axis keeps its position."""
        with self._lock:
            log.info("%s: rebooting", self.name)
            self._reset(communication_only=False)

    def send_emcy(self, code: int, register: int | None = None) -> None:
        """EMCY with the current error register (or `register`); held back while bus-off."""
        if self._bus_off:
            self._emcy_backlog.append(code)
        elif (
            self.network is not None
            and self._emcy_cob is not None
            and self.node.nmt.state != "STOPPED"
        ):
            self.node.emcy.cob_id = self._emcy_cob
            self.node.emcy.send(code, self.error_register if register is None else register)

    # ------------------------------------------------------------ PDOs and SYNC
    def _on_rpdo(self, can_id, data, timestamp) -> None:
        channel = self.objects.rpdos.get(can_id)
        if self._bus_off or channel is None or self.node.nmt.state != "OPERATIONAL":
            return
        if len(data) < channel.codec.size:
            log.debug("%s: RPDO 0x%03X too short (%d bytes)", self.name, can_id, len(data))
            return
        decoded = dict(zip(channel.keys, channel.codec.unpack_from(data)))
        with self._lock:
            if channel.event_s:
                self._rpdo_seen[can_id] = time.monotonic()
                self._rpdo_late.discard(can_id)  # back in time: the deadline watches again
            if channel.synchronous:
                self._pending.update(decoded)  # applied at the next SYNC
            else:
                self._apply_rpdo(decoded)
                self._events(time.monotonic())

    def _on_sync(self, can_id, data, timestamp) -> None:
        with self._lock:
            if self.network is None:
                return  # stopped while this frame was on its way
            self.sync_count += 1
            now = time.monotonic()
            if self.realtime and self._stepped_to is not None:
                # A physical load moves on in real time, however late the master's SYNC is.
                late = round((now - self._stepped_to) / self.cycle_s)
                self.sync_cycles = max(1, min(MAX_CATCH_UP_CYCLES, late))
            else:
                self.sync_cycles = 1
            self._last_sync = self._stepped_to = now
            if self._bus_off or self.node.nmt.state != "OPERATIONAL":
                self._cycle(None)  # time passes; nothing is sent or applied
                return
            latched, self._pending = self._pending, {}
            self._cycle(latched)
            self._transmit_tpdos()

    def _transmit_tpdos(self) -> None:
        v, n, send = self.values, self.sync_count, self.network.send_message
        for ch in self.objects.tpdos:
            tt = ch.transmission_type
            if tt > 240 or (tt > 1 and n % tt):
                continue  # event-driven ones go out on change
            payload = ch.codec.pack(*[v[k] for k in ch.keys])
            if tt == 0 and self._sync_sent.get(ch.cob_id) == payload:
                continue  # acyclic synchronous: at SYNC, when changed
            self._sync_sent[ch.cob_id] = payload
            send(ch.cob_id, payload)
        if self.event_tpdos.channels:
            self._events(time.monotonic())

    def _events(self, now: float) -> float | None:
        """Event-driven TPDOs after a change of the values (OPERATIONAL only)."""
        if not self.event_tpdos.channels or self._bus_off or self.node.nmt.state != "OPERATIONAL":
            return None
        due = self.event_tpdos.update(self.values, now)
        if due is not None:
            self.clock.wake_by(due)
        return due

    def _on_consumer_heartbeat(self, can_id, data, timestamp) -> None:
        if not self._bus_off:
            with self._lock:
                self.consumer.seen(can_id - HEARTBEAT_BASE, time.monotonic())
                self.clock.poke()

    # ------------------------------------------------------------ going silent
    def lose_heartbeat(self, lost: bool = True) -> None:
        """Stop heartbeats and stop answering SDO/NMT (PDOs and EMCY continue)."""
        with self._lock:
            self._heartbeat_lost = lost
            self._heartbeat_changed()

    def bus_off(self) -> None:
        """Leave the bus: nothing sent or received until `recover()`; SYNC still passes time."""
        with self._lock:
            self._bus_off = True
            self._heartbeat_changed()

    def recover(self) -> None:
        with self._lock:
            self._bus_off = False
            backlog, self._emcy_backlog = self._emcy_backlog, []
            for code in backlog:
                self.send_emcy(code)
            self._heartbeat_changed()

    def _heartbeat_changed(self) -> None:
        period = self.values[(cia402.HEARTBEAT_TIME, 0)]
        if self._silent or self.node.nmt.state == "INITIALISING" or not period:
            self._stop_heartbeat()
        else:
            self._start_heartbeat(period)
