"""The hardware interface: six CiA 402 drives on one CAN bus, through canopen over python-can.

`open()` runs the start-up of every drive; then each cycle the control loop calls
`write(controlwords, targets)` (RPDOs, then SYNC, and the master's heartbeat when due) and
`read(deadline)` (the TPDOs that answered that SYNC). Heartbeats, EMCY, bus errors and drive
reboots are collected as events for the loop to act on. The loop never touches the bus
directly; the decisions are the controller's, except two that must not wait for a cycle:
  - a drive that reboots (boot-up message) is re-configured by the same start-up in a thread of
    its own while `write()` leaves that node out (its RPDOs paused; the SDOs never run in a
    Zenoh query thread nor hold up the cycle), then rejoins at the next fault reset;
  - `close()` (and a failed `open()`) stops safely: quick stop of whatever moves, disable
    voltage for every drive (transition 12 out of QUICK STOP ACTIVE), NMT pre-operational.
Between the two, should the process die, each drive watches the master's heartbeat (0x1016)
and stops by itself per 0x6007.
"""

from __future__ import annotations

import logging
import os
import threading
import time

import can
import canopen

from common.errors import ArmError
from services.motor_bridge.config import BridgeConfig
from services.motor_bridge.core.types import BusEvent, Feedback
from services.motor_bridge.io.startup import DriveStartup, StartupError
from services.motor_bridge.protocol import cia402, codecs
from services.motor_bridge.protocol import pdo_layout as pdo

log = logging.getLogger("motor_bridge.hardware")
#: Buses whose drives live in this process (python-can's virtual bus, the sim-inline bus): they
#: stop with it, and share its GIL, so their 0x1016 watch is sim.drive_watchdog_ms, not the cycle's.
IN_PROCESS_INTERFACES = ("virtual", "sim-inline")
STOP_TIMEOUT_S = 2.0  # close(): quick stop, then disable, within this


class _ErrorFrames(can.Listener):
    def __init__(self, sink):
        self.sink = sink

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.sink(
                BusEvent(
                    "bus_error",
                    None,
                    msg.arbitration_id,
                    f"CAN error frame 0x{msg.arbitration_id:X} {msg.data.hex()}",
                )
            )


class CanHardware:
    def __init__(self, config: BridgeConfig, can_log: str | None = None):
        self.config = config
        self.axes = list(config.axes.values())
        self.network = canopen.Network()
        self._lock = threading.Condition()
        self._events: list[BusEvent] = []
        n = len(self.axes)
        self._fb = Feedback([0] * n, [0] * n, [0] * n, [None] * n, [False] * n)
        self._pending = 0
        self.heartbeat_seen = [0.0] * n  # monotonic time of each drive's last heartbeat
        self._can_log = can_log
        self._logger = None
        self.startups: list[DriveStartup] = []
        self.paused = [False] * n  # re-configuring after a reboot: no RPDOs to it
        self._reconfig: list[threading.Thread | None] = [None] * n
        self._last_heartbeat_sent = 0.0
        self._last_targets: list[int] = [0] * n
        self._opened = self._closed = self._stopped = False

    # ---------------------------------------------------------------- lifecycle
    def open(self, vendor_id: int | None = None, product_code: int | None = None) -> list[int]:
        """Connect, bring every drive up; returns the actual positions (drive units). The
        identity is the configuration's per axis; `vendor_id`/`product_code` override it for
        every axis. A failed start stops and disables whatever was brought up, then raises."""
        bus = self.config.bus
        try:
            self.network.connect(interface=bus.interface, channel=bus.channel, bitrate=bus.bitrate)
        except (OSError, can.CanError) as exc:  # no SocketCAN, no adapter, the interface down
            raise ArmError(
                f"cannot open CAN {bus.interface} channel {bus.channel}: {exc}; is the interface "
                "up? "
                f"(docs/deployment.md)"
            ) from exc
        self.network.notifier.add_listener(_ErrorFrames(self._event))
        self._receiver_priority(self.config.cycle.realtime_priority)
        if self._can_log:
            self._logger = can.Logger(self._can_log)
            self.network.notifier.add_listener(self._logger)
        if getattr(self.network.bus, "deliver", False) is None:
            # The simulated drives' in-process bus: take frames in the sender's thread (the
            # cycle thread, for the TPDOs that answer its SYNC) rather than wake the notifier.
            listeners = self.network.notifier.listeners
            self.network.bus.deliver = lambda msg: [listener(msg) for listener in listeners]
        watchdog = (
            self.config.sim.drive_watchdog_ms if bus.interface in IN_PROCESS_INTERFACES else None
        )
        positions = []
        self._opened = True
        try:
            for i, axis in enumerate(self.axes):
                startup = DriveStartup(
                    self.network,
                    axis,
                    self.config.cycle,
                    vendor_id,
                    product_code,
                    drive_watchdog_ms=watchdog,
                )
                self.startups.append(startup)
                positions.append(startup.run())
                self._last_targets[i] = positions[-1] if axis.mode == "csp" else 0
                layout = startup.layout
                self.network.subscribe(layout.tpdo1.cob_id, self._on_tpdo1(i))
                if layout.tpdo2 is not None:
                    self.network.subscribe(layout.tpdo2.cob_id, self._on_tpdo2(i))
                self.network.subscribe(pdo.HEARTBEAT_BASE + axis.node_id, self._on_heartbeat(i))
                self.network.subscribe(pdo.EMCY_BASE + axis.node_id, self._on_emcy(axis.name))
                self.heartbeat_seen[i] = time.monotonic()
        except BaseException:
            log.error("start-up failed: stopping the drives brought up so far")
            self.close()
            raise
        return positions

    def _receiver_priority(self, priority: int) -> None:
        """The thread that receives the TPDOs the cycle waits for runs at the cycle's SCHED_FIFO
        priority: starved behind the machine's other work it made drives look silent."""
        if not priority:
            return
        for reader in getattr(self.network.notifier, "_readers", ()):
            if isinstance(reader, threading.Thread) and reader.native_id:
                try:
                    os.sched_setscheduler(reader.native_id, os.SCHED_FIFO, os.sched_param(priority))
                except (PermissionError, OSError) as exc:
                    log.info(
                        "the CAN receive thread keeps normal scheduling (SCHED_FIFO refused: %s)",
                        exc,
                    )
                    return
                log.info("the CAN receive thread runs SCHED_FIFO priority %d", priority)

    def close(self) -> None:
        """Stop safely (quick stop, disable, NMT pre-operational), then leave the bus. Called
        after the control loop's last cycle: the bus is this thread's alone now."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._opened and not self._stopped and self.network.bus is not None:
                self.safe_stop()
        except (
            Exception
        ) as exc:  # never keep the process from closing; the drives' own watch remains
            log.error("safe stop incomplete: %s", exc)
        finally:
            try:
                self.network.disconnect()
            finally:
                if self._logger is not None:
                    self._logger.stop()

    def safe_stop(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """Quick stop what is enabled, disable voltage once stopped (every 0x605A option), then
        NMT pre-operational; cycles of RPDOs + SYNC at the configured period meanwhile. For the
        thread that owns the bus: close() after the loop's last cycle, or the loop itself."""
        self._stopped = True
        n, period = len(self.axes), self.config.cycle.period_s
        fb = self.read(time.monotonic() + period)  # the last cycle's answers
        deadline = time.monotonic() + timeout_s
        pending, silent = set(range(n)), [0] * n
        while pending and time.monotonic() < deadline:
            cws = []
            for i in range(n):
                # The last statusword heard, fresh or not: a late TPDO must not read as "stopped".
                cw, done = stop_controlword(fb.statusword[i])
                cws.append(cw)
                silent[i] = 0 if fb.received[i] else silent[i] + 1
                if (
                    (done and fb.received[i])
                    or silent[i] > self.config.cycle.tpdo_missed_limit
                    or self.paused[i]
                ):
                    pending.discard(i)
            self.write(cws, list(self._last_targets))
            fb = self.read(time.monotonic() + period)
        if pending:
            log.error(
                "safe stop: %s not disabled within %.1f s",
                ", ".join(self.axes[i].name for i in pending),
                timeout_s,
            )
        for axis in self.axes:
            self._send_frame(codecs.encode_nmt(codecs.NmtCommand.PRE_OPERATIONAL, axis.node_id))
        log.info("drives stopped, disabled and pre-operational")

    # ---------------------------------------------------------------- the cycle
    def write(self, controlwords: list[int], targets: list[int], velocity_offsets=None) -> None:
        """RPDO1 (and RPDO2 where a velocity offset is given) of every drive, then SYNC: the
        drives apply the RPDOs at this SYNC."""
        with self._lock:
            self._pending = len(self.axes) - sum(self.paused)
            self._fb.received = [False] * len(self.axes)
        try:
            self._heartbeat()
            for i, (axis, cw, target) in enumerate(zip(self.axes, controlwords, targets)):
                if self.paused[i]:
                    continue
                self._last_targets[i] = target if axis.mode == "csp" else 0
                self._send_frame(codecs.encode_rpdo1(axis.node_id, cw, target))
            for i, (axis, offset) in enumerate(zip(self.axes, velocity_offsets or ())):
                if offset is not None and not self.paused[i]:
                    self._send_frame(codecs.encode_rpdo2(axis.node_id, offset))
            self._send_frame(codecs.encode_sync())
        except can.CanError as exc:
            self._event(BusEvent("bus_error", None, 0, f"sending failed: {exc}"))

    def _heartbeat(self) -> None:
        """The master's heartbeat (state OPERATIONAL) from the cycle itself: while the cycle runs
        the drives hear the master; when it stops, for whatever reason, they stop too."""
        now = time.monotonic()
        if now - self._last_heartbeat_sent >= self.config.cycle.master_heartbeat_ms / 1000.0:
            self._last_heartbeat_sent = now
            self._send_frame(
                codecs.encode_heartbeat(
                    self.config.cycle.master_node_id, codecs.NmtState.OPERATIONAL
                )
            )

    def _send_frame(self, frame: codecs.Frame) -> None:
        self._send(frame.can_id, frame.data)

    def _send(self, can_id: int, data: bytes) -> None:
        self.network.send_message(can_id, data)
        if self._logger is not None:
            self._logger(
                can.Message(
                    arbitration_id=can_id, data=data, is_extended_id=False, timestamp=time.time()
                )
            )

    def read(self, deadline: float) -> Feedback:
        """Wait until every TPDO1 of this SYNC arrived or the monotonic deadline passed."""
        with self._lock:
            while self._pending > 0:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._lock.wait(left)
            fb = self._fb
            return Feedback(
                list(fb.statusword),
                list(fb.position),
                list(fb.torque),
                list(fb.velocity),
                list(fb.received),
            )

    def drain_events(self) -> list[BusEvent]:
        with self._lock:
            events, self._events = self._events, []
        return events

    # ---- callbacks: the notifier thread, or with the sim-inline bus the sending thread (cycle,
    # heartbeats, SDO)
    def _event(self, event: BusEvent) -> None:
        with self._lock:
            self._events.append(event)

    def _on_tpdo1(self, i: int):
        def on_frame(can_id, data, timestamp):
            try:
                pdo = codecs.decode_tpdo1(bytes(data))
            except ValueError as exc:
                self._event(BusEvent("bus_error", self.axes[i].name, can_id, f"bad TPDO1: {exc}"))
                return
            with self._lock:
                fb = self._fb
                fb.statusword[i], fb.position[i], fb.torque[i] = (
                    pdo.statusword,
                    pdo.position_actual,
                    pdo.torque_actual,
                )
                if not fb.received[i]:
                    fb.received[i] = True
                    self._pending -= 1
                    if self._pending <= 0:
                        self._lock.notify_all()

        return on_frame

    def _on_tpdo2(self, i: int):
        def on_frame(can_id, data, timestamp):
            with self._lock:
                self._fb.velocity[i] = codecs.decode_tpdo2(bytes(data))

        return on_frame

    def _on_heartbeat(self, i: int):
        def on_frame(can_id, data, timestamp):
            self.heartbeat_seen[i] = time.monotonic()
            if codecs.is_boot_up(data):
                self._rebooted(i)

        return on_frame

    # ---------------------------------------------------------------- a drive that rebooted
    def _rebooted(self, i: int) -> None:
        """Boot-up from a configured drive: it came back with its defaults, PRE-OPERATIONAL."""
        axis = self.axes[i]
        worker = self._reconfig[i]
        if (
            self._closed
            or self._stopped
            or i >= len(self.startups)
            or (worker is not None and worker.is_alive())
        ):
            return
        self.paused[i] = True
        self._event(
            BusEvent(
                "rebooted",
                axis.name,
                0,
                f"{axis.name} (node {axis.node_id}) rebooted (boot-up "
                f"message): re-configuring; fault_reset once it is back",
            )
        )
        worker = threading.Thread(
            target=self._reconfigure, args=(i,), name=f"reconfigure-{axis.name}", daemon=True
        )
        self._reconfig[i] = worker
        worker.start()

    def _reconfigure(self, i: int) -> None:
        axis = self.axes[i]
        try:
            position = self.startups[i].run()
        except StartupError as exc:
            self._event(
                BusEvent(
                    "reconfigure_failed",
                    axis.name,
                    0,
                    f"re-configuring after a reboot failed: {exc}",
                )
            )
            return  # stays paused: its TPDOs stay missing, the fault latched
        self._last_targets[i] = position if axis.mode == "csp" else 0
        self.heartbeat_seen[i] = time.monotonic()
        self.paused[i] = False
        self._event(
            BusEvent(
                "reconfigured",
                axis.name,
                0,
                f"{axis.name} (node {axis.node_id}) re-configured after its reboot",
            )
        )

    def _on_emcy(self, name: str):
        def on_frame(can_id, data, timestamp):
            try:
                emcy = codecs.decode_emcy(bytes(data).ljust(8, b"\0"))
            except ValueError:
                return
            self._event(BusEvent("emcy", name, emcy.error_code, emcy.description))

        return on_frame


def stop_controlword(statusword: int) -> tuple[int, bool]:
    """The controlword that brings a drive to a safe stop, and whether it is there. Moving
    (OPERATION ENABLED): quick stop. QUICK STOP ACTIVE: quick stop until the drive reports the
    stop complete (bit 10), then disable voltage (transition 12), whatever its 0x605A. FAULT
    (REACTION ACTIVE): the drive's own reaction; done. Everything else: disable voltage."""
    state = cia402.state_from_statusword(statusword)
    if state == cia402.OPERATION_ENABLED:
        return int(cia402.Command.QUICK_STOP), False
    if state == cia402.QUICK_STOP_ACTIVE:
        stopped = bool(statusword & cia402.SW_TARGET_REACHED)
        return int(cia402.Command.DISABLE_VOLTAGE if stopped else cia402.Command.QUICK_STOP), False
    if state in (cia402.FAULT, cia402.FAULT_REACTION_ACTIVE):
        return 0, state == cia402.FAULT
    return int(cia402.Command.DISABLE_VOLTAGE), state in (
        cia402.SWITCH_ON_DISABLED,
        cia402.NOT_READY,
    )
