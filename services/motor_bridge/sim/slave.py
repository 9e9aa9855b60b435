"""The CANopen side of a simulated drive: NMT, SDO, heartbeat, PDOs, EMCY, and going silent.

canopen's LocalNode provides the SDO server and the NMT slave (boot-up, heartbeat producer);
this class routes SYNC and RPDOs to the device behind it (`SimDrive`), sends its TPDOs as the
master mapped them, and gates everything so a fault injection can silence the node.
"""
from __future__ import annotations

import logging
import threading
import time

import canopen

from services.motor_bridge import cia402
from services.motor_bridge.od import drive_object_dictionary
from services.motor_bridge.sim.objects import DriveObjects, Key

log = logging.getLogger("motor_bridge.sim.slave")

SYNC_COB_ID = 0x080
NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x81, 0x82

#: A SYNC later than this many periods integrates only this many (a paused process). A real
#: load keeps moving through a stall of the master's process; with a short cap, the sim lost
#: the stall's time and trailed its command by velocity x stall (a following-error fault on a
#: loaded machine that real drives would not see). 250 ms of physics costs a few ms to catch up.
MAX_CATCH_UP_CYCLES = 125


class HeartbeatProducer:
    """Heartbeats from a thread of our own. canopen's NmtSlave uses bus.send_periodic, which
    some python-can interfaces do not implement well (python-can-remote's breaks on 4.6)."""

    def __init__(self, slave: "CanopenSlave"):
        self.slave = slave
        self.period_s = 0.0
        self._wake = threading.Event()
        self._closed = False
        self._thread: threading.Thread | None = None

    def start(self, period_ms: int) -> None:
        resumed = not self.period_s
        self.period_s = period_ms / 1000.0
        slave = self.slave
        if resumed and not slave._silent and slave.network is not None:    # the first one at once
            slave.network.send_message(0x700 + slave.node_id, bytes([slave.node.nmt._state]))
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"{self.slave.name}-heartbeat", daemon=True)
            self._thread.start()
        self._wake.set()

    def stop(self) -> None:
        self.period_s = 0.0

    def close(self) -> None:
        self._closed = True
        self._wake.set()

    def _run(self) -> None:
        while not self._closed:
            period = self.period_s
            self._wake.wait(period if period else None)    # the producer's own clock
            self._wake.clear()
            slave = self.slave
            if period and self.period_s and not self._closed and not slave._silent and slave.network is not None:
                slave.network.send_message(0x700 + slave.node_id, bytes([slave.node.nmt._state]))
            if not self._closed:
                slave.watch_sync()          # the drive's own clock: see CanopenSlave.sync_watchdog_s


class CanopenSlave:
    """A LocalNode with gated reception; subclasses implement `_cycle` and the hooks below."""

    def __init__(self, node_id: int, allowed: dict[Key, frozenset[int]], name: str = ""):
        self.name = name or f"node{node_id}"
        self.node = canopen.LocalNode(node_id, drive_object_dictionary(node_id))
        self.network: canopen.Network | None = None
        self._lock = threading.RLock()
        self._rpdo_cobs: set[int] = set()
        self.sync_count = 0
        self.realtime = False          # True: a late SYNC integrates the time that really passed
        # Seconds without SYNC while OPERATIONAL after which the drive takes the communication
        # as lost (0x6007's reaction: quick stop) and runs on its own clock. None: never (in the
        # master's own process the drives stall with it, so silence there is no loss).
        self.sync_watchdog_s: float | None = None
        self.sync_cycles = 1           # periods the current SYNC stands for
        self._last_sync: float | None = None
        self.error_register = 0
        self._bus_off = self._heartbeat_lost = False
        self._emcy_backlog: list[int] = []
        self._pending: dict[Key, int] = {}
        self._async_sent: dict[int, bytes] = {}
        self.objects = DriveObjects(self.node, allowed, self._written, self._on_pdos_changed)
        self.values = self.objects.values
        self.heartbeat = HeartbeatProducer(self)
        self.node.nmt.start_heartbeat = self.heartbeat.start     # canopen calls these itself, too
        self.node.nmt.stop_heartbeat = self.heartbeat.stop

    # ------------------------------------------------------------ hooks for the device
    def _cycle(self, latched: dict[Key, int] | None) -> None:
        """One SYNC period; `latched` holds the synchronous RPDO values (None unless OPERATIONAL)."""
        raise NotImplementedError

    def _apply_rpdo(self, decoded: dict[Key, int]) -> None:
        """An event-driven RPDO (transmission type 254/255), applied on reception."""

    def _object_written(self, index: int, subindex: int, value: int) -> None:
        """After an SDO download."""

    def _left_operational(self) -> None:
        """NMT left OPERATIONAL (the cyclic master is gone)."""

    def _reset_application(self) -> None:
        """NMT reset node: the device's own state back to power-up."""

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
        network.subscribe(SYNC_COB_ID, self._on_sync)
        self._on_pdos_changed()

    def start(self) -> None:
        """Power-up: boot-up message, then PRE-OPERATIONAL (heartbeat as 0x1017 says)."""
        with self._lock:
            self.node.nmt.state = "INITIALISING"
            self.node.nmt.state = "PRE-OPERATIONAL"

    def stop(self) -> None:
        with self._lock:
            self.heartbeat.close()
            if self.network is None:
                return
            net, nid = self.network, self.node_id
            for cob, callback in ((0x600 + nid, self._on_sdo), (0, self._on_nmt), (SYNC_COB_ID, self._on_sync),
                                  *((c, self._on_rpdo) for c in self._rpdo_cobs)):
                net.unsubscribe(cob, callback)
            self._rpdo_cobs.clear()
            self.network = None
            net.subscribe(0x600 + nid, self.node.sdo.on_request)   # what remove_network takes off
            net.subscribe(0, self.node.nmt.on_command)
            del net[nid]

    def _on_pdos_changed(self) -> None:
        if self.network is None:
            return
        wanted = set(self.objects.rpdos)
        for cob in self._rpdo_cobs - wanted:
            self.network.unsubscribe(cob, self._on_rpdo)
        for cob in wanted - self._rpdo_cobs:
            self.network.subscribe(cob, self._on_rpdo)
        self._rpdo_cobs = wanted

    @property
    def _silent(self) -> bool:
        return self._bus_off or self._heartbeat_lost

    def _on_sdo(self, can_id, data, timestamp) -> None:
        if self._silent or self.node.nmt.state in ("STOPPED", "INITIALISING"):
            return
        with self._lock:
            self.node.sdo.on_request(can_id, data, timestamp)

    def _written(self, index: int, subindex: int, value: int) -> None:
        with self._lock:
            self._object_written(index, subindex, value)

    def _on_nmt(self, can_id, data, timestamp) -> None:
        if self._silent or len(data) < 2 or data[1] not in (0, self.node_id):
            return
        with self._lock:
            if data[0] in (NMT_RESET_NODE, NMT_RESET_COMMUNICATION):
                self._reset(communication_only=data[0] == NMT_RESET_COMMUNICATION)
                return
            was_operational = self.node.nmt.state == "OPERATIONAL"
            self.node.nmt.on_command(can_id, data, timestamp)
            if was_operational and self.node.nmt.state != "OPERATIONAL":
                self._left_operational()

    def _reset(self, communication_only: bool) -> None:
        self.node.nmt.stop_heartbeat()
        self._pending.clear()
        self.objects.reset(communication_only)
        if not communication_only:
            self._reset_application()
        self.start()

    def send_emcy(self, code: int) -> None:
        """EMCY with the current error register; held back while bus-off."""
        if self._bus_off:
            self._emcy_backlog.append(code)
        elif self.network is not None:
            self.node.emcy.send(code, self.error_register)

    # ------------------------------------------------------------ PDOs
    def _on_rpdo(self, can_id, data, timestamp) -> None:
        channel = self.objects.rpdos.get(can_id)
        if self._bus_off or channel is None or self.node.nmt.state != "OPERATIONAL":
            return
        if len(data) < channel.codec.size:
            log.debug("%s: RPDO 0x%03X too short (%d bytes)", self.name, can_id, len(data))
            return
        decoded = dict(zip(channel.keys, channel.codec.unpack_from(data)))
        with self._lock:
            if channel.synchronous:
                self._pending.update(decoded)       # applied at the next SYNC
            else:
                self._apply_rpdo(decoded)

    def _on_sync(self, can_id, data, timestamp) -> None:
        with self._lock:
            self.sync_count += 1
            now = time.monotonic()
            if self.realtime and self._last_sync is not None:
                # A physical load moves on in real time, however late the master's SYNC is.
                late = round((now - self._last_sync) / getattr(self, "cycle_s", 1.0))
                self.sync_cycles = max(1, min(MAX_CATCH_UP_CYCLES, late))
            self._last_sync = now
            if self._bus_off or self.node.nmt.state != "OPERATIONAL":
                self._cycle(None)                   # time passes; nothing is sent or applied
                return
            latched, self._pending = self._pending, {}
            self._cycle(latched)
            self._transmit_tpdos()

    def watch_sync(self) -> None:
        """From the heartbeat thread: without SYNC for sync_watchdog_s, time passes anyway."""
        with self._lock:
            if self.sync_watchdog_s is None or self._last_sync is None or self.node.nmt.state != "OPERATIONAL":
                return
            now = time.monotonic()
            if now - self._last_sync < self.sync_watchdog_s:
                return
            last = getattr(self, "_own_clock", None)
            if last is None or last < self._last_sync:
                last = self._last_sync
                self._sync_lost()
            self._own_clock = now
            cycle = getattr(self, "cycle_s", 0.002)
            self.sync_cycles = max(1, min(MAX_CATCH_UP_CYCLES, round((now - last) / cycle)))
            self._cycle(None)                       # braking goes on without the master

    def _sync_lost(self) -> None:
        """The master's SYNC stopped (CiA 402 communication loss)."""

    def _transmit_tpdos(self) -> None:
        v, n, send = self.values, self.sync_count, self.network.send_message
        for ch in self.objects.tpdos:
            payload = ch.codec.pack(*[v[k] for k in ch.keys])
            tt = ch.transmission_type
            if tt <= 240:
                if tt > 1 and n % tt:
                    continue
            elif self._async_sent.get(ch.cob_id) == payload:
                continue                            # event-driven: on change, checked once per SYNC
            self._async_sent[ch.cob_id] = payload
            send(ch.cob_id, payload)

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
        nmt = self.node.nmt
        period = self.values[(cia402.HEARTBEAT_TIME, 0)]
        if self._silent or nmt.state == "INITIALISING" or not period:
            nmt.stop_heartbeat()
        else:
            nmt.start_heartbeat(period)
