"""The hardware interface: six CiA 402 drives on one CAN bus, through canopen over python-can.

`open()` runs the start-up of every drive; then each cycle the control loop calls
`write(controlwords, targets)` (RPDOs, then SYNC) and `read(deadline)` (the TPDOs that answered
that SYNC). Heartbeats, EMCY and bus errors are collected as events for the loop to act on.
The loop never touches the bus directly and this class makes no decisions.
"""
from __future__ import annotations

import logging
import struct
import threading
import time
from dataclasses import dataclass, field

import can
import canopen

from services.motor_bridge import codecs
from services.motor_bridge.config import BridgeConfig
from services.motor_bridge.startup import DriveStartup

log = logging.getLogger("motor_bridge.hardware")
_RPDO2 = struct.Struct("<i")      # velocity offset, counts/s


@dataclass
class Feedback:
    """What one SYNC brought back, per axis in joint order."""

    statusword: list[int]
    position: list[int]          # counts
    torque: list[int]            # per mille
    velocity: list[int | None]   # counts/s, when TPDO2 is mapped
    received: list[bool]


@dataclass(frozen=True)
class BusEvent:
    kind: str                    # "emcy", "bus_error"
    axis: str | None
    code: int
    message: str
    stamp: float = field(default_factory=time.monotonic)


class _ErrorFrames(can.Listener):
    def __init__(self, sink):
        self.sink = sink

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.sink(BusEvent("bus_error", None, msg.arbitration_id, f"CAN error frame 0x{msg.arbitration_id:X} {msg.data.hex()}"))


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
        self.heartbeat_seen = [0.0] * n        # monotonic time of each drive's last heartbeat
        self._can_log = can_log
        self._logger = None

    # ---------------------------------------------------------------- lifecycle
    def open(self, vendor_id: int, product_code: int) -> list[int]:
        """Connect, bring every drive up; returns the actual positions (counts)."""
        bus = self.config.bus
        self.network.connect(interface=bus.interface, channel=bus.channel, bitrate=bus.bitrate)
        self.network.notifier.add_listener(_ErrorFrames(self._event))
        if self._can_log:
            self._logger = can.Logger(self._can_log)
            self.network.notifier.add_listener(self._logger)
        if getattr(self.network.bus, "deliver", False) is None:
            # The simulated drives' in-process bus: take frames in the sender's thread (the
            # cycle thread, for the TPDOs that answer its SYNC) rather than wake the notifier.
            listeners = self.network.notifier.listeners
            self.network.bus.deliver = lambda msg: [listener(msg) for listener in listeners]
        positions = []
        self.startups = []
        for i, axis in enumerate(self.axes):
            startup = DriveStartup(self.network, axis, self.config.cycle, vendor_id, product_code)
            positions.append(startup.run())
            self.startups.append(startup)
            self.network.subscribe(0x180 + axis.node_id, self._on_tpdo1(i))
            if self.config.cycle.map_velocity_actual:
                self.network.subscribe(0x280 + axis.node_id, self._on_tpdo2(i))
            self.network.subscribe(0x700 + axis.node_id, self._on_heartbeat(i))
            self.network.subscribe(0x080 + axis.node_id, self._on_emcy(axis.name))
            self.heartbeat_seen[i] = time.monotonic()
        return positions

    def close(self) -> None:
        try:
            self.network.disconnect()
        finally:
            if self._logger is not None:
                self._logger.stop()

    # ---------------------------------------------------------------- the cycle
    def write(self, controlwords: list[int], targets: list[int], velocity_offsets=None) -> None:
        """RPDO1 (and RPDO2 where a velocity offset is given) of every drive, then SYNC: the
        drives apply the RPDOs at this SYNC."""
        with self._lock:
            self._pending = len(self.axes)
            self._fb.received = [False] * len(self.axes)
        try:
            for axis, cw, target in zip(self.axes, controlwords, targets):
                frame = codecs.encode_rpdo1(axis.node_id, cw, target)
                self._send(frame.can_id, frame.data)
            for axis, offset in zip(self.axes, velocity_offsets or ()):
                if offset is not None:
                    self._send(0x300 + axis.node_id, _RPDO2.pack(offset))
            self._send(0x080, b"")
        except can.CanError as exc:
            self._event(BusEvent("bus_error", None, 0, f"sending failed: {exc}"))

    def _send(self, can_id: int, data: bytes) -> None:
        self.network.send_message(can_id, data)
        if self._logger is not None:
            self._logger(can.Message(arbitration_id=can_id, data=data, is_extended_id=False, timestamp=time.time()))

    def read(self, deadline: float) -> Feedback:
        """Wait until every TPDO1 of this SYNC arrived or the monotonic deadline passed."""
        with self._lock:
            while self._pending > 0:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._lock.wait(left)
            fb = self._fb
            return Feedback(list(fb.statusword), list(fb.position), list(fb.torque), list(fb.velocity), list(fb.received))

    def drain_events(self) -> list[BusEvent]:
        with self._lock:
            events, self._events = self._events, []
        return events

    # ---- callbacks: the notifier thread, or with the sim-inline bus the sending thread (cycle, heartbeats, SDO)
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
                fb.statusword[i], fb.position[i], fb.torque[i] = pdo.statusword, pdo.position_actual, pdo.torque_actual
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
        return on_frame

    def _on_emcy(self, name: str):
        def on_frame(can_id, data, timestamp):
            try:
                emcy = codecs.decode_emcy(bytes(data).ljust(8, b"\0"))
            except ValueError:
                return
            self._event(BusEvent("emcy", name, emcy.error_code, emcy.description))
        return on_frame
