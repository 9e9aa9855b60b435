"""The emulated drive's object values behind canopen's SDO server, and its PDO channels.

canopen's LocalNode stores raw bytes; the drive needs numbers every cycle, so the values live
here decoded (`values[(index, subindex)]`) and the LocalNode's read/write callbacks serve and
update them. Writes to the PDO parameters are checked and rebuild the PDO channels.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import canopen
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError

from services.motor_bridge.protocol.pdo_layout import MAX_MAPPED, PDO_INVALID
from services.motor_bridge.sim.pdo import (
    ABORT_DEVICE_STATE,
    ABORT_VALUE_RANGE,
    PdoChannel,
    build_channel,
    check_entry,
    check_mapping_count,
)

log = logging.getLogger("motor_bridge.sim.objects")

Key = tuple[int, int]


def _is_comm(index: int) -> bool:
    return 0x1400 <= index <= 0x15FF or 0x1800 <= index <= 0x19FF


def _is_mapping(index: int) -> bool:
    return 0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF


class DriveObjects:
    """Decoded OD values, SDO hooks and the PDO channels the master configured."""

    def __init__(
        self,
        node: canopen.LocalNode,
        allowed: dict[Key, frozenset[int]],
        on_written: Callable[[int, int, int], None],
        on_pdos_changed: Callable[[], None],
        on_check: Callable[[int, int, int], None] | None = None,
    ):
        self.od = node.object_dictionary
        self.allowed = allowed
        self.on_written, self.on_pdos_changed = on_written, on_pdos_changed
        self.on_check = on_check  # raises SdoAbortedError to refuse a value
        self.values: dict[Key, int] = {}
        self.defaults: dict[Key, int] = {}
        for index in self.od:
            obj = self.od[index]
            members = [obj] if isinstance(obj, ODVariable) else [obj[s] for s in obj]
            for var in members:
                self.defaults[(index, var.subindex)] = var.default or 0
        self.values.update(self.defaults)
        self.rpdos: dict[int, PdoChannel] = {}  # by COB-ID
        self.tpdos: list[PdoChannel] = []
        self.rebuild_pdos()
        node.add_read_callback(self._on_read)
        node.add_write_callback(self._on_write)

    def reset(self, communication_only: bool) -> None:
        """NMT reset: communication objects (0x1000-0x1FFF) or everything back to defaults."""
        for key, value in self.defaults.items():
            if not communication_only or key[0] < 0x2000:
                self.values[key] = value
        self.rebuild_pdos()

    # ------------------------------------------------------------ SDO hooks (canopen's server)
    def _on_read(self, index: int, subindex: int, od: ODVariable):
        return self.values.get((index, subindex))

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        value = od.decode_raw(data)
        allowed = self.allowed.get((index, subindex))
        if allowed is not None and value not in allowed:
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        if self.on_check is not None:
            self.on_check(index, subindex, value)
        pdo_object = _is_comm(index) or _is_mapping(index)
        if pdo_object:
            self._check_pdo_write(index, subindex, value)
        self.values[(index, subindex)] = value
        if pdo_object:
            self.rebuild_pdos()
        self.on_written(index, subindex, value)

    def _check_pdo_write(self, index: int, sub: int, value: int) -> None:
        """The CiA 301 order: invalidate, mapping count 0, entries, count, validate."""
        receive = index < 0x1800
        if _is_comm(index):
            if sub == 1:
                old = self.values[(index, 1)]
                if not old & PDO_INVALID and not value & PDO_INVALID and (old ^ value) & 0x7FF:
                    raise SdoAbortedError(ABORT_VALUE_RANGE)  # COB-ID changed while valid
                mapping = index + 0x200
                count = self.values[(mapping, 0)]
                build_channel(
                    self.od,
                    value,
                    self.values[(index, 2)],
                    [self.values[(mapping, s)] for s in range(1, count + 1)],
                    receive,
                )
            elif sub == 2 and 241 <= value <= 253:
                raise SdoAbortedError(ABORT_VALUE_RANGE)  # reserved, and RTR-only (not supported)
            elif sub == 3 and not self.values[(index, 1)] & PDO_INVALID:
                raise SdoAbortedError(ABORT_DEVICE_STATE)  # inhibit time only while invalid
            return
        comm = index - 0x200
        if not self.values[(comm, 1)] & PDO_INVALID:
            raise SdoAbortedError(ABORT_DEVICE_STATE)  # mapping of a valid PDO
        if sub == 0:
            if value > MAX_MAPPED:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            check_mapping_count(
                self.od, [self.values[(index, s)] for s in range(1, value + 1)], receive
            )
        else:
            if self.values[(index, 0)] != 0:
                raise SdoAbortedError(ABORT_DEVICE_STATE)  # entries change only while count is 0
            check_entry(self.od, value, receive)

    # ------------------------------------------------------------ PDO channels
    def _channel(self, comm: int) -> PdoChannel | None:
        mapping = comm + 0x200
        count = self.values[(mapping, 0)]
        try:
            return build_channel(
                self.od,
                self.values[(comm, 1)],
                self.values[(comm, 2)],
                [self.values[(mapping, s)] for s in range(1, count + 1)],
                comm < 0x1800,
                self.values.get((comm, 3), 0),
                self.values.get((comm, 5), 0),
            )
        except SdoAbortedError as exc:  # only reachable through defaults or resets
            log.warning("PDO 0x%04X not usable: %s", comm, exc)
            return None

    def rebuild_pdos(self) -> None:
        rpdos, tpdos = {}, []
        for comm in sorted({k[0] for k in self.values if _is_comm(k[0])}):
            channel = self._channel(comm)
            if channel is None:
                continue
            if comm < 0x1800:
                rpdos[channel.cob_id] = channel
            else:
                tpdos.append(channel)
        self.rpdos, self.tpdos = rpdos, tpdos
        self.on_pdos_changed()
