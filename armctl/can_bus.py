"""The bus side of `armctl can`: opening the bus named on the command line (defaults from
bridge.toml's [bus]), short SDO transfers, and the broadcast probe that makes a scan quick.

Nothing here changes a drive's state: the only frames sent are SDO requests (uploads, and the
downloads `sdo write` asks for). No NMT command, no PDO, no SYNC.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from dataclasses import dataclass

import can
import canopen

from common.config import load_overlaid_toml
from common.errors import ArmError

log = logging.getLogger("armctl.can")

SDO_TX, SDO_RX, HEARTBEAT = 0x600, 0x580, 0x700
UPLOAD_REQUEST = 0x40
ABORT = 0x80
SEND_RETRIES = 50  # a full socketcan tx queue (txqueuelen 10 on can0) refuses a frame...
SEND_RETRY_S = 0.002  # ... until the controller has sent one; 127 probes need a few waits


class BusError(ArmError):
    """The bus could not be opened or a frame could not be sent."""


@dataclass(frozen=True)
class BusArgs:
    interface: str
    channel: str
    bitrate: int | None


def bus_args(args) -> BusArgs:
    """--interface/--channel/--bitrate, each defaulting to bridge.toml's [bus] (overlaid with
    --bridge-config). Only that table is read, so a bus tool works beside a half-written config."""
    bus = load_overlaid_toml(
        "services.motor_bridge", "bridge.toml", getattr(args, "bridge_config", None)
    ).get("bus", {})
    return BusArgs(
        interface=args.interface or bus.get("interface", "socketcan"),
        channel=args.channel or bus.get("channel", "can0"),
        bitrate=args.bitrate or bus.get("bitrate"),
    )


def open_bus(where: BusArgs) -> can.BusABC:
    kwargs = {"interface": where.interface, "channel": where.channel}
    if where.bitrate:
        kwargs["bitrate"] = where.bitrate
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        hint = " (is it up? see `ip link show`)" if where.interface == "socketcan" else ""
        raise BusError(
            f"cannot open the CAN bus {where.interface}/{where.channel}{hint}: {exc}"
        ) from None


def send(bus: can.BusABC, can_id: int, data: bytes) -> None:
    msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
    for _ in range(SEND_RETRIES):
        try:
            bus.send(msg)
            return
        except can.CanOperationError:
            time.sleep(SEND_RETRY_S)  # the tx queue drains at the bus's own pace
    raise BusError(
        f"cannot send 0x{can_id:03X}: the bus refuses frames (no other node acknowledging?)"
    )


class Master:
    """A canopen Network on an open bus, for SDO transfers to any node, plus raw listeners."""

    def __init__(self, bus: can.BusABC, sdo_timeout_s: float):
        self.bus = bus
        self.network = canopen.Network(bus)
        self.network.connect()  # with a bus given, connect only starts the notifier
        self.sdo_timeout_s = sdo_timeout_s
        self._nodes: dict[int, canopen.RemoteNode] = {}

    def node(self, node_id: int) -> canopen.RemoteNode:
        if node_id not in self._nodes:
            node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
            self.network.add_node(node)
            node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout_s
            node.sdo.MAX_RETRIES = 1  # one attempt (canopen counts attempts; 0 would retry forever)
            self._nodes[node_id] = node
        return self._nodes[node_id]

    def upload(self, node_id: int, index: int, sub: int) -> bytes:
        """Raises canopen.SdoAbortedError (code in .code) or canopen.SdoCommunicationError."""
        return self.node(node_id).sdo.upload(index, sub)

    def download(self, node_id: int, index: int, sub: int, data: bytes) -> None:
        self.node(node_id).sdo.download(index, sub, data)

    def add_listener(self, listener: can.Listener) -> None:
        self.network.notifier.add_listener(listener)

    def close(self) -> None:
        self.network.disconnect()  # stops the notifier and shuts the bus down

    def __enter__(self) -> Master:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Probe(can.Listener):
    """Collects the first answer of each node to the broadcast upload of 0x1000."""

    def __init__(self, nodes: set[int]):
        self.nodes = nodes
        self.answers: dict[int, bytes] = {}
        self.heartbeats: dict[int, int] = {}
        self.lock = threading.Lock()
        self.all_answered = threading.Event()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            return
        base, nid = msg.arbitration_id & 0x780, msg.arbitration_id & 0x7F
        if nid not in self.nodes:
            return
        with self.lock:
            if (
                base == SDO_RX
                and nid not in self.answers
                and bytes(msg.data[1:4]) == b"\x00\x10\x00"
            ):
                self.answers[nid] = bytes(msg.data)
                if len(self.answers) == len(self.nodes):
                    self.all_answered.set()
            elif base == HEARTBEAT and len(msg.data) >= 1:
                self.heartbeats[nid] = msg.data[0]


def probe(
    master: Master, nodes: list[int], window_s: float
) -> tuple[dict[int, int | None], dict[int, int]]:
    """Ask every node for 0x1000 at once and wait `window_s` after the last request: the
    device type of each node that answered (None when it answered with an abort), and the NMT
    state byte of any heartbeat heard meanwhile."""
    listener = _Probe(set(nodes))
    master.add_listener(listener)
    request = bytes([UPLOAD_REQUEST, 0x00, 0x10, 0x00, 0, 0, 0, 0])
    for nid in nodes:
        send(master.bus, SDO_TX + nid, request)
    listener.all_answered.wait(window_s)  # answers arrive on the notifier's thread
    master.network.notifier.remove_listener(listener)
    with listener.lock:
        found = {nid: _device_type(data) for nid, data in sorted(listener.answers.items())}
        return found, dict(listener.heartbeats)


def _device_type(data: bytes) -> int | None:
    if len(data) < 8 or data[0] & 0xE0 == ABORT:
        return None
    if data[0] & 0xE3 == 0x43 or data[0] & 0xE3 == 0x42:  # expedited (size given or not)
        return struct.unpack_from("<I", data, 4)[0]
    return None
