"""Bringing one drive up over SDO, in this order (docs/motor_bridge.md, "bringing up real drives"):
NMT pre-operational and the device type (a CiA 402 profile), identity and name, the axis'
commissioning writes (factor group), its units, the PDO mapping (PDO3/PDO4 disabled), mode of
operation (until 0x6061 shows it), 0x605A, 0x6007, 0x60C2, homing, producer heartbeat, the
consumer heartbeat that watches the master (0x1016), then the actual position that seeds the
first target (so enabling never jumps) and NMT start.

Raw SDO transfers (index, subindex, bytes) through canopen's SdoClient, so the master needs no
EDS (an axis' EDS only names the objects); every value written is read back and a mismatch
refuses to run, naming the object and the value.
"""

from __future__ import annotations

import logging
import struct
import time

import canopen

from common.errors import ArmError
from services.motor_bridge.commissioning import interpolation_period, unit_mismatch
from services.motor_bridge.config import AxisConfig, CycleConfig
from services.motor_bridge.protocol import cia402, codecs
from services.motor_bridge.protocol.drive_objects import NAMES, layout_for
from services.motor_bridge.protocol.pdo_layout import PDO_INVALID, NmtCommand, PdoSpec

log = logging.getLogger("motor_bridge.startup")

ABSENT = (0x06020000, 0x06090011)  # SDO aborts: object / subindex does not exist
MODE_SWITCH_TIMEOUT_S = 1.0  # 0x6061 must show a new 0x6060 within this
MODE_POLL_S = 0.005


class StartupError(ArmError):
    """A drive did not come up as configured; the message names the node and the object."""


def _scale(value: float, per_unit: float) -> int:
    return round(value * per_unit)


class DriveStartup:
    """Runs the start-up sequence of one drive through an SdoClient."""

    def __init__(
        self,
        network: canopen.Network,
        axis: AxisConfig,
        cycle: CycleConfig,
        vendor_id: int | None = None,
        product_code: int | None = None,
        sdo_timeout_s: float = 0.5,
        drive_watchdog_ms: int | None = None,
    ):
        self.network, self.axis, self.cycle = network, axis, cycle
        self.expected = dict(axis.drive.expected_identity)
        if vendor_id is not None:  # a caller's override of the configured identity
            self.expected[1] = vendor_id
        if product_code is not None:
            self.expected[2] = product_code
        self.drive_watchdog_ms = drive_watchdog_ms or cycle.drive_watchdog_ms
        self.node = canopen.RemoteNode(axis.node_id, canopen.ObjectDictionary())
        network.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
        self.layout = layout_for(axis, cycle)
        self.identity: dict[int, int] = {}
        self.name = ""

    @property
    def who(self) -> str:
        return f"{self.axis.name} (node {self.axis.node_id})"

    def _obj(self, index: int, sub: int) -> str:
        name = self.axis.drive.object_names.get((index, sub)) or NAMES.get(index)
        return f"0x{index:04X}:{sub}" + (f" ({name})" if name else "")

    # -- raw SDO with the node and object in every error
    def _upload(self, index: int, sub: int) -> bytes:
        try:
            return self.node.sdo.upload(index, sub)
        except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as exc:
            raise StartupError(
                f"{self.who}: reading {self._obj(index, sub)} failed: {exc}"
            ) from exc

    def _read(self, index: int, sub: int, fmt: str) -> int:
        data = self._upload(index, sub)
        try:
            return struct.unpack(fmt, data[: struct.calcsize(fmt)])[0]
        except struct.error:
            raise StartupError(
                f"{self.who}: {self._obj(index, sub)} answered {data.hex()}, "
                f"expected {struct.calcsize(fmt)} bytes"
            ) from None

    def _read_optional(self, index: int, sub: int, fmt: str) -> int | None:
        """None when the drive does not have the object."""
        try:
            return self._read(index, sub, fmt)
        except StartupError as exc:
            if isinstance(exc.__cause__, canopen.SdoAbortedError) and exc.__cause__.code in ABSENT:
                return None
            raise

    def _write(self, index: int, sub: int, fmt: str, value: int) -> None:
        try:
            self.node.sdo.download(index, sub, struct.pack(fmt, value))
        except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as exc:
            raise StartupError(
                f"{self.who}: writing {self._obj(index, sub)} = 0x{value & 0xFFFFFFFF:X} ({value}) "
                f"failed: {exc}"
            ) from exc

    def _write_checked(self, index: int, sub: int, fmt: str, value: int) -> None:
        self._write(index, sub, fmt, value)
        back = self._read(index, sub, fmt)
        if back != value:
            raise StartupError(
                f"{self.who}: {self._obj(index, sub)} reads back 0x{back & 0xFFFFFFFF:X} ({back}), "
                f"wrote 0x{value & 0xFFFFFFFF:X} ({value}); refusing to run on a mismatch"
            )

    def _map_pdo(self, pdo: PdoSpec) -> None:
        """Disable, rewrite the mapping, re-enable: the order CiA 301 requires."""
        comm, mapping = pdo.comm_index, pdo.map_index
        self._write(comm, 1, "<I", PDO_INVALID | pdo.cob_id)
        self._write(mapping, 0, "<B", 0)
        for i, entry in enumerate(pdo.entries, start=1):
            self._write_checked(mapping, i, "<I", entry)
        self._write_checked(mapping, 0, "<B", len(pdo.entries))
        self._write_checked(comm, 2, "<B", pdo.transmission_type)
        self._write_checked(comm, 1, "<I", pdo.cob_id)

    def _disable_pdo(self, comm: int) -> None:
        """An unused PDO made invalid; one the drive does not have is fine."""
        current = self._read_optional(comm, 1, "<I")
        if current is None or current & PDO_INVALID:
            return
        self._write_checked(comm, 1, "<I", current | PDO_INVALID)
        log.info("%s: %s was valid (0x%08X): disabled", self.who, self._obj(comm, 1), current)

    def set_mode(self, mode: cia402.Mode, timeout_s: float = MODE_SWITCH_TIMEOUT_S) -> None:
        """Modes of operation over SDO (homing in and out), checked by reading back, then until
        the drive shows it in 0x6061: a drive may switch modes some cycles later."""
        self.request_mode(mode)
        deadline = time.monotonic() + timeout_s
        while not self.shows_mode(mode, time.monotonic() >= deadline, timeout_s):
            time.sleep(MODE_POLL_S)  # polling the drive's object: it has no event for this

    def request_mode(self, mode: cia402.Mode) -> None:
        """0x6060 written and read back (two SDO transfers)."""
        self._write_checked(cia402.MODES_OF_OPERATION, 0, "<b", int(mode))

    def shows_mode(self, mode: cia402.Mode, late: bool, timeout_s: float) -> bool:
        """Whether 0x6061 shows `mode` (one SDO transfer); StartupError if not and `late`."""
        shown = self._read(cia402.MODES_DISPLAY, 0, "<b")
        if shown != int(mode) and late:
            raise StartupError(
                f"{self.who}: 0x6061 (modes of operation display) still {shown} "
                f"{timeout_s:g} s after 0x6060 = {int(mode)}"
            )
        return shown == int(mode)

    @property
    def run_mode(self) -> cia402.Mode:
        return cia402.Mode.CSV if self.axis.mode == "csv" else cia402.Mode.CSP

    def _first_contact(self, boot_timeout_s: float) -> int:
        """The device type, asked again until the drive answers: drives may boot after the PC."""
        deadline = time.monotonic() + boot_timeout_s
        while True:
            self._nmt(NmtCommand.PRE_OPERATIONAL)
            try:
                return self._read(cia402.DEVICE_TYPE, 0, "<I")
            except StartupError:
                if time.monotonic() >= deadline:
                    raise StartupError(
                        f"{self.who}: no SDO answer within {boot_timeout_s:g} s; "
                        f"is the drive powered and on the bus?"
                    ) from None

    def _identify(self) -> None:
        """0x1018 (and 0x1008) logged; the configured identity, where given, enforced."""
        self.identity = {
            sub: v
            for sub in (1, 2, 3, 4)
            if (
                v := self._read(cia402.IDENTITY, 1, "<I")
                if sub == 1
                else self._read_optional(cia402.IDENTITY, sub, "<I")
            )
            is not None
        }
        try:
            self.name = self.node.sdo.upload(cia402.DEVICE_NAME, 0).decode("latin-1").rstrip("\0 ")
        except (canopen.SdoCommunicationError, canopen.SdoAbortedError):
            self.name = ""
        fields = {1: "vendor", 2: "product", 3: "revision", 4: "serial"}
        seen = ", ".join(f"{fields[k]} 0x{v:X}" for k, v in self.identity.items())
        log.info("%s: %s, %s", self.who, self.name or "(no 0x1008 name)", seen)
        wrong = {k: v for k, v in self.expected.items() if self.identity.get(k) != v}
        if wrong:
            expected = ", ".join(f"{fields[k]} 0x{v:X}" for k, v in self.expected.items())
            raise StartupError(
                f"{self.who}: identity 0x1018 reads {seen}, expected {expected} "
                f"(axes.{self.axis.name}.identity)"
            )

    def _check_units(self) -> None:
        for index, velocity in ((cia402.SI_UNIT_POSITION, False), (cia402.SI_UNIT_VELOCITY, True)):
            code = self._read_optional(index, 0, "<I")
            if code is None:
                continue
            problem = unit_mismatch(
                self.axis.drive, f"axes.{self.axis.name}", index, code, velocity
            )
            if problem:
                raise StartupError(f"{self.who}: {problem}")

    def _options(self) -> None:
        d, a = self.axis.drive, self.axis
        self._write_checked(cia402.QUICK_STOP_OPTION, 0, "<h", d.quick_stop_option)
        if a.quick_stop_deceleration is not None:  # the carriages' braking margin counts on it
            vel = a.velocity_per_unit or a.counts_per_unit
            self._write_checked(
                cia402.QUICK_STOP_DECELERATION, 0, "<I", _scale(a.quick_stop_deceleration, vel)
            )
        self._write_checked(cia402.ABORT_CONNECTION, 0, "<h", d.abort_connection_option)
        if (
            d.interpolation_period
            and self._read_optional(cia402.INTERPOLATION_PERIOD, 1, "<B") is None
        ):
            log.warning(
                "%s: no 0x60C2 (interpolation period): the drive must take the period from SYNC",
                self.who,
            )
        elif d.interpolation_period:
            value, exponent = interpolation_period(self.cycle.period_s)
            self._write_checked(cia402.INTERPOLATION_PERIOD, 1, "<B", value)
            self._write_checked(cia402.INTERPOLATION_PERIOD, 2, "<b", exponent)

    def _homing(self) -> None:
        a = self.axis
        pos, vel = (
            a.position_per_unit or a.counts_per_unit,
            a.velocity_per_unit or a.counts_per_unit,
        )
        self._write_checked(cia402.HOMING_METHOD, 0, "<b", a.homing_method)
        self._write_checked(cia402.HOME_OFFSET, 0, "<i", _scale(a.home_position, pos))
        self._write_checked(cia402.HOMING_SPEEDS, 1, "<I", _scale(a.homing_speed, vel))
        self._write_checked(cia402.HOMING_SPEEDS, 2, "<I", _scale(a.homing_speed / 10, vel))

    def _heartbeats(self) -> None:
        """Ours to watch theirs (0x1017), theirs to watch ours (0x1016 sub 1)."""
        self._write_checked(cia402.HEARTBEAT_TIME, 0, "<H", self.cycle.heartbeat_producer_ms)
        watch = self.cycle.master_node_id << 16 | self.drive_watchdog_ms
        self._write(cia402.CONSUMER_HEARTBEAT, 1, "<I", 0)  # CiA 301: change an entry through 0
        self._write_checked(cia402.CONSUMER_HEARTBEAT, 1, "<I", watch)

    def _nmt(self, command: NmtCommand) -> None:
        frame = codecs.encode_nmt(command, self.axis.node_id)
        self.network.send_message(frame.can_id, frame.data)

    def run(self, boot_timeout_s: float = 10.0) -> int:
        """The whole sequence; returns the actual position in drive units."""
        device_type = self._first_contact(boot_timeout_s)
        if device_type & 0xFFFF != cia402.PROFILE_402:
            raise StartupError(
                f"{self.who}: 0x1000 (device type) reads 0x{device_type:08X}: profile "
                f"{device_type & 0xFFFF}, not a CiA 402 drive"
            )
        self._identify()
        for w in self.axis.drive.commissioning:
            self._write_checked(w.index, w.subindex, w.fmt, w.value)
        self._check_units()
        for pdo in self.layout.mapped:
            self._map_pdo(pdo)
        for comm in self.layout.disabled_comms:  # PDO3/PDO4, and the second PDOs when unused
            self._disable_pdo(comm)
        self.set_mode(self.run_mode)
        self._options()
        self._homing()
        self._heartbeats()
        position = self._read(cia402.POSITION_ACTUAL, 0, "<i")
        self._nmt(NmtCommand.START)
        log.info("%s configured: %s, position %d", self.who, self.axis.mode.upper(), position)
        return position
