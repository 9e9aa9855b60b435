"""A python-can bus for simulated devices in the master's own process (interface "sim-inline").

Like python-can's `virtual` interface, every bus on a channel receives what the others send.
The difference is delivery to a device: a bus with a `deliver` callback (the simulated drives'
side) gets each frame in the sender's thread, at once, instead of through a queue and a
receive thread. Six drives answering 500 SYNCs a second otherwise cost about 13,000 thread
wake-ups a second, each waiting for the GIL; in one Python process that is most of a core.
Buses without a callback (the bridge's, read by canopen's Notifier) queue as usual.

Frames are real `can.Message`s with CANopen payloads; nothing is skipped or summarized.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable

import can

log = logging.getLogger("motor_bridge.sim.bus")
INTERFACE = "sim-inline"
_channels: dict[str, list[InlineBus]] = {}
_channels_lock = threading.Lock()


def register() -> None:
    """Make `can.Bus(interface="sim-inline", channel=...)` work in this process."""
    import can.util

    can.interfaces.BACKENDS.setdefault(INTERFACE, (__name__, "InlineBus"))
    for module in (can.interfaces, can.util):  # can.util keeps its own copy of the set
        if INTERFACE not in module.VALID_INTERFACES:
            module.VALID_INTERFACES = frozenset(module.VALID_INTERFACES | {INTERFACE})


class InlineBus(can.BusABC):
    def __init__(
        self, channel: str = "sim", deliver: Callable[[can.Message], None] | None = None, **kwargs
    ):
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"sim-inline {channel}"
        self.deliver = deliver
        self._queue: queue.Queue[can.Message] = queue.Queue()
        self._channel = str(channel)
        self._open = True
        with _channels_lock:
            _channels.setdefault(self._channel, []).append(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("the bus is shut down")
        msg = can.Message(
            timestamp=time.time(),
            arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
            dlc=msg.dlc,
            data=bytes(msg.data),
            channel=self._channel,
        )
        with _channels_lock:
            peers = [b for b in _channels.get(self._channel, ()) if b is not self]
        for peer in peers:
            if peer.deliver is not None:
                try:
                    peer.deliver(msg)  # the device handles it now, in this thread
                except Exception:  # a device's bug must not break the sender's cycle
                    log.exception("simulated device failed on frame 0x%03X", msg.arbitration_id)
            else:
                peer._queue.put(msg)  # immutable fields are never changed: one copy suffices

    def _recv_internal(self, timeout: float | None):
        try:
            return self._queue.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def shutdown(self) -> None:
        if not self._open:
            return
        self._open = False
        with _channels_lock:
            peers = _channels.get(self._channel, [])
            if self in peers:
                peers.remove(self)
        super().shutdown()
