"""The simulated CiA 402 drives, driven over a virtual CAN bus like a master would.

Every test has its own python-can `virtual` channel. The tests produce SYNC themselves and wait
for the drives' TPDOs (or EMCY, heartbeat, SDO replies) with timeouts; nothing sleeps.
"""

from __future__ import annotations

import itertools
import struct
import threading
import uuid

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402

from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.protocol import cia402
from services.motor_bridge.protocol.pdo_layout import PDO_INVALID, TPDO1, layout_for, mapping_entry
from services.motor_bridge.sim import AxisPhysics, Drive, SimDrives
from services.motor_bridge.sim.dictionary import drive_object_dictionary
from services.motor_bridge.sim.drives import axis_params
from services.motor_bridge.sim.variant import PRODUCT_CODE, REVISION, VENDOR_ID

CONFIG = load_bridge_config()
NODE = {name: axis.node_id for name, axis in CONFIG.axes.items()}
CPU = {name: axis.counts_per_unit for name, axis in CONFIG.axes.items()}
WAIT_S = 2.0

SOD, RTSO, SO, OE = (
    0x0250,
    0x0231,
    0x0233,
    0x0237,
)  # + bit 9 remote, bit 4 DC link; OE adds mode bits


class Master:
    """The master end of one virtual bus: SDO clients, EMCY/heartbeat capture, lockstep cycles."""

    def __init__(self, channel: str, node_ids: list[int]):
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.05  # a quick disconnect
        self.network.connect(interface="virtual", channel=channel)
        self.nodes = {}
        self.heartbeats: dict[int, list[tuple[float, int]]] = {n: [] for n in node_ids}
        self._cond = threading.Condition()
        self._tpdo: dict[int, bytes] = {}
        for nid in node_ids:
            node = canopen.RemoteNode(nid, drive_object_dictionary(nid))
            node.sdo.RESPONSE_TIMEOUT = 0.3
            self.nodes[nid] = self.network.add_node(node)
            self.network.subscribe(0x180 + nid, self._on_tpdo)
            self.network.subscribe(0x700 + nid, self._on_heartbeat)

    def _on_tpdo(self, can_id, data, timestamp):
        with self._cond:
            self._tpdo[can_id - 0x180] = bytes(data)
            self._cond.notify_all()

    def _on_heartbeat(self, can_id, data, timestamp):
        with self._cond:
            self.heartbeats[can_id - 0x700].append((timestamp, data[0]))
            self._cond.notify_all()

    def wait_for(self, predicate, timeout: float = WAIT_S) -> bool:
        with self._cond:
            return self._cond.wait_for(predicate, timeout)

    def nmt(self, command: int, nid: int) -> None:
        self.network.send_message(0, bytes([command, nid]))

    def cycle(
        self, commands: dict[int, tuple[int, int]], expect_tpdo: bool = True
    ) -> dict[int, tuple[int, int, int]]:
        """RPDO1 (controlword, target) per node, SYNC, then wait for every node's TPDO1."""
        with self._cond:
            self._tpdo.clear()
        for nid, (cw, target) in commands.items():
            self.network.send_message(0x200 + nid, struct.pack("<Hi", cw, target))
        self.network.sync.transmit()
        got = self.wait_for(
            lambda: all(n in self._tpdo for n in commands), WAIT_S if expect_tpdo else 0.1
        )
        assert got == expect_tpdo, f"TPDO1 from {sorted(self._tpdo)} of {sorted(commands)}"
        return {n: struct.unpack("<Hih", self._tpdo[n]) for n in commands} if got else {}

    def map_pdo(
        self, nid: int, comm: int, mapping: int, cob_id: int, entries: tuple[int, ...]
    ) -> None:
        """The CiA 301 order, raw SDO: invalidate, clear, entries, count, validate."""
        sdo = self.nodes[nid].sdo
        sdo.download(comm, 1, struct.pack("<I", cob_id | PDO_INVALID))
        sdo.download(mapping, 0, b"\x00")
        for sub, entry in enumerate(entries, start=1):
            sdo.download(mapping, sub, struct.pack("<I", entry))
        sdo.download(mapping, 0, bytes([len(entries)]))
        sdo.download(comm, 2, b"\x01")
        sdo.download(comm, 1, struct.pack("<I", cob_id))

    def close(self) -> None:
        self.network.disconnect()


@pytest.fixture
def bench(request):
    """make(names, **SimDrives kwargs) -> (drives, master) on a fresh virtual channel (lockstep:
    own_clock=False unless given)."""
    made = []

    def make(names=("joint1",), **kwargs):
        # Lockstep unless a test asks for the drives' own clock: these tests count SYNCs as time,
        # and on a loaded machine a pause between two of them would pass time of its own.
        kwargs.setdefault("own_clock", False)
        channel = f"sim-drive-{request.node.name}-{uuid.uuid4().hex[:8]}"
        master = Master(channel, [NODE[n] for n in names])
        drives = SimDrives(
            CONFIG, interface="virtual", channel=channel, names=tuple(names), **kwargs
        )
        made.append((drives, master))
        drives.start()
        return drives, master

    yield make
    for drives, master in made:
        drives.stop()
        master.close()


def enable(master: Master, nid: int, target: int = 0) -> tuple[int, int, int]:
    master.nmt(0x01, nid)
    for cw in (0x06, 0x07, 0x0F):
        tpdo = master.cycle({nid: (cw, target)})[nid]
    assert cia402.state_from_statusword(tpdo[0]) == cia402.OPERATION_ENABLED
    return tpdo


def use_csv(master: Master, nid: int) -> None:
    """RPDO1 = controlword + target velocity, mode 9, as the bridge maps a carriage."""
    rpdo = layout_for(nid, "csv").rpdo1
    master.map_pdo(nid, rpdo.comm_index, rpdo.map_index, rpdo.cob_id, rpdo.entries)
    master.nodes[nid].sdo[cia402.MODES_OF_OPERATION].raw = int(cia402.Mode.CSV)


# ---------------------------------------------------------------- object dictionary codecs
def test_identity_and_device_type_upload_as_bytes(bench):
    drives, master = bench(["joint2"])
    sdo = master.nodes[NODE["joint2"]].sdo
    assert sdo.upload(0x1000, 0) == bytes([0x92, 0x01, 0x02, 0x00])  # CiA 402 servo drive
    assert sdo.upload(0x1018, 1) == struct.pack("<I", VENDOR_ID)
    assert sdo.upload(0x1018, 2) == struct.pack("<I", PRODUCT_CODE)
    assert sdo.upload(0x1018, 3) == struct.pack("<I", REVISION)
    assert sdo.upload(0x1018, 4) == bytes([NODE["joint2"], 0, 0, 0])  # serial = node id
    assert (
        sdo[0x1400][1].raw == 0x200 + NODE["joint2"]
        and sdo[0x1801][1].raw == PDO_INVALID | 0x280 + NODE["joint2"]
    )
    with pytest.raises(canopen.SdoAbortedError):
        sdo.download(0x1018, 1, b"\0\0\0\0")  # read-only


@pytest.mark.parametrize(
    "entry, table",
    [
        (mapping_entry(0x6040, 0, 16), bytes([0x10, 0x00, 0x40, 0x60])),
        (mapping_entry(0x607A, 0, 32), bytes([0x20, 0x00, 0x7A, 0x60])),
        (mapping_entry(0x60FF, 0, 32), bytes([0x20, 0x00, 0xFF, 0x60])),
        (mapping_entry(0x6041, 0, 16), bytes([0x10, 0x00, 0x41, 0x60])),
        (mapping_entry(0x6064, 0, 32), bytes([0x20, 0x00, 0x64, 0x60])),
        (mapping_entry(0x6077, 0, 16), bytes([0x10, 0x00, 0x77, 0x60])),
        (mapping_entry(0x6099, 2, 32), bytes([0x20, 0x02, 0x99, 0x60])),
    ],
)
def test_mapping_entry_bytes(entry, table):
    assert struct.pack("<I", entry) == table


def test_bridge_pdo_data():
    csp, csv = layout_for(3, "csp", map_velocity_actual=True).mapped, layout_for(1, "csv").mapped
    assert [(p.comm_index, p.cob_id, p.transmission_type, p.size_bytes) for p in csp] == [
        (0x1400, 0x203, 1, 6),
        (0x1800, 0x183, 1, 8),
        (0x1801, 0x283, 1, 4),
    ]
    assert csp[0].entries == (0x60400010, 0x607A0020) and csv[0].entries == (0x60400010, 0x60FF0020)
    assert TPDO1 == (0x60410010, 0x60640020, 0x60770010) and len(csv) == 2


@pytest.mark.parametrize("node_id", [1, 6, 127])
def test_the_simulated_drive_serves_the_bridge_layout_by_default(node_id):
    """The emulator's defaults are the one layout (protocol/pdo_layout.py) the bridge writes:
    RPDO1 and TPDO1 valid at their COB-IDs, synchronous, with the bridge's entries."""
    od = drive_object_dictionary(node_id)
    lay = layout_for(node_id, "csp")
    for pdo in (lay.rpdo1, lay.tpdo1):
        assert od[pdo.comm_index][1].default == pdo.cob_id  # valid: bit 31 clear
        assert od[pdo.comm_index][2].default == pdo.transmission_type == 1
        assert od[pdo.map_index][0].default == len(pdo.entries)
        assert (
            tuple(od[pdo.map_index][k + 1].default for k in range(len(pdo.entries))) == pdo.entries
        )
    assert od[0x1801][1].default == PDO_INVALID | 0x280 + node_id  # TPDO2: until the bridge maps it


def test_mapping_written_over_sdo_is_checked_and_used(bench):
    drives, master = bench(["joint1"])
    nid, sdo = NODE["joint1"], master.nodes[NODE["joint1"]].sdo
    aborts = {}
    for label, (index, sub, data) in {
        "entry while valid": (0x1A00, 1, struct.pack("<I", 0x60410010)),
        "COB-ID change while valid": (0x1800, 1, struct.pack("<I", 0x190 + nid)),
    }.items():
        with pytest.raises(canopen.SdoAbortedError) as err:
            sdo.download(index, sub, data)
        aborts[label] = err.value.code
    sdo.download(0x1800, 1, struct.pack("<I", PDO_INVALID | 0x180 + nid))
    sdo.download(0x1A00, 0, b"\x00")
    for label, entry in {
        "not mappable": 0x60650020,
        "wrong length": 0x60410020,
        "no object": 0x20000010,
    }.items():
        with pytest.raises(canopen.SdoAbortedError) as err:
            sdo.download(0x1A00, 1, struct.pack("<I", entry))
        aborts[label] = err.value.code
    assert aborts == {
        "entry while valid": 0x08000022,
        "COB-ID change while valid": 0x06090030,
        "not mappable": 0x06040041,
        "wrong length": 0x06040043,
        "no object": 0x06020000,
    }
    # A new layout (torque, statusword) on another COB-ID: the TPDO follows it.
    master.map_pdo(nid, 0x1800, 0x1A00, 0x190 + nid, (0x60770010, 0x60410010))
    assert sdo.upload(0x1A00, 2) == bytes([0x10, 0x00, 0x41, 0x60])
    seen = threading.Event()
    frames = []
    master.network.subscribe(
        0x190 + nid, lambda cob, data, ts: (frames.append(bytes(data)), seen.set())
    )
    master.nmt(0x01, nid)
    master.network.send_message(0x200 + nid, struct.pack("<Hi", 0x06, 0))
    master.network.sync.transmit()
    assert seen.wait(WAIT_S)
    assert len(frames[0]) == 4 and struct.unpack("<hH", frames[0])[1] == RTSO


def test_canopen_pdo_read_and_save_on_remote_and_local_nodes(bench):
    drives, master = bench(["joint3"])
    nid, remote, local = NODE["joint3"], master.nodes[NODE["joint3"]], drives["joint3"].node
    local.tpdo.read()
    assert [v.index for v in local.tpdo[1]] == [0x6041, 0x6064, 0x6077] and local.tpdo[
        1
    ].cob_id == 0x180 + nid
    remote.tpdo.read()
    remote.tpdo[2].clear()
    remote.tpdo[2].add_variable(0x606C)
    remote.tpdo[2].add_variable(0x6061)
    remote.tpdo[2].trans_type, remote.tpdo[2].enabled = 1, True
    remote.tpdo.save()
    local.tpdo.read()
    assert [(v.index, v.length) for v in local.tpdo[2]] == [(0x606C, 32), (0x6061, 8)]
    assert local.tpdo[2].enabled and local.tpdo[2].trans_type == 1
    assert [c.keys for c in drives["joint3"].objects.tpdos][1] == ((0x606C, 0), (0x6061, 0))


# ---------------------------------------------------------------- NMT and the 402 state machine
def test_boot_up_nmt_states_and_reset(bench):
    drives, master = bench(["joint1"])
    nid, sdo = NODE["joint1"], master.nodes[NODE["joint1"]].sdo
    assert master.wait_for(lambda: master.heartbeats[nid][:1] and master.heartbeats[nid][0][1] == 0)
    master.cycle({nid: (0x06, 0)}, expect_tpdo=False)  # PRE-OPERATIONAL: no PDOs
    master.nmt(0x01, nid)
    assert master.cycle({nid: (0x06, 0)})[nid][0] == RTSO
    master.nmt(0x02, nid)  # STOPPED: no SDO either
    with pytest.raises(canopen.SdoCommunicationError):
        sdo.upload(0x1000, 0)
    master.nmt(0x82, nid)  # reset communication
    assert master.wait_for(lambda: sum(1 for _, s in master.heartbeats[nid] if s == 0) == 2)
    assert drives["joint1"].nmt_state == "PRE-OPERATIONAL" and sdo[0x1017].raw == 0


STATE_TABLE = [  # controlword -> statusword & 0x0277 (no mode bits), from SWITCH ON DISABLED
    (0x0F, SOD),  # enable operation is not a transition out of SWITCH ON DISABLED
    (0x06, RTSO),
    (0x07, SO),
    (0x0F, OE),
    (0x07, SO),
    (0x0F, OE),
    (0x06, RTSO),  # 8: shutdown from OPERATION ENABLED
    (0x0F, OE),  # 3+4 in one step
    (0x00, SOD),  # 9: disable voltage
    (0x06, RTSO),
    (0x02, SOD),  # 7: quick stop from READY TO SWITCH ON
    (0x80, SOD),
    (0x06, RTSO),
    (0x0B, SOD),  # bit 2 low is quick stop, whatever bit 3 says
]


def test_state_machine_statuswords(bench):
    drives, master = bench(["joint1"])
    nid = NODE["joint1"]
    master.nmt(0x01, nid)
    for cw, expected in STATE_TABLE:
        sw = master.cycle({nid: (cw, 0)})[nid][0]
        assert sw & 0x0277 == expected, f"cw 0x{cw:04X}: statusword 0x{sw:04X}"
        if expected == OE:  # CSP: the drive follows (12); bit 10 is reserved in CSP/CSV
            assert sw == OE | cia402.SW_MODE_12


def test_canopen_base_node_402_as_master(bench):
    """canopen's own CiA 402 client maps the PDOs, enables the drive and moves it in CSP."""
    drives, master = bench(["joint1"])
    nid = NODE["joint1"]
    node = BaseNode402(nid, drive_object_dictionary(nid))
    master.network.add_node(node)  # replaces the plain RemoteNode
    node.nmt.state = "PRE-OPERATIONAL"
    node.rpdo.read()
    node.tpdo.read()
    node.tpdo[2].clear()
    node.tpdo[2].add_variable(0x6061)
    node.tpdo[2].add_variable(0x606C)
    node.tpdo[2].trans_type, node.tpdo[2].enabled = 1, True
    node.tpdo.save()
    node.setup_402_state_machine()  # reads every map back through SDO
    assert [v.index for v in node.rpdo[1]] == [0x6040, 0x607A]
    assert [v.index for v in node.tpdo[2]] == [0x6061, 0x606C]
    node.nmt.state = "OPERATIONAL"

    ramp = itertools.chain((round(k * 30) for k in range(400)), itertools.repeat(12000))
    stop, tpdo = threading.Event(), threading.Condition()
    master.network.subscribe(0x180 + nid, lambda *a: _notify(tpdo))

    def pump():  # the bridge's cycle, in lockstep with the drive
        while not stop.is_set():
            if node.state == "OPERATION ENABLED":
                node.rpdo[1]["Target position"].raw = next(ramp)
            node.rpdo[1].transmit()
            with tpdo:
                master.network.sync.transmit()
                if not tpdo.wait(WAIT_S):
                    return

    thread = threading.Thread(target=pump, daemon=True)
    thread.start()
    try:
        node.op_mode = "CYCLIC SYNCHRONOUS POSITION"
        node.state = "OPERATION ENABLED"
        assert node.op_mode == "CYCLIC SYNCHRONOUS POSITION"
        with tpdo:
            assert tpdo.wait_for(lambda: abs(node.tpdo_values[0x6064] - 12000) < 50, 10.0)
        assert (
            node.statusword & cia402.SW_MODE_12
            and abs(drives["joint1"].physics.load * CPU["joint1"] - 12000) < 50
        )
        node.state = "SWITCH ON DISABLED"
    finally:
        stop.set()
        thread.join(WAIT_S)
    assert cia402.state_from_statusword(drives["joint1"].statusword) == cia402.SWITCH_ON_DISABLED


def _notify(cond: threading.Condition) -> None:
    with cond:
        cond.notify_all()


# ---------------------------------------------------------------- motion
def test_csv_enable_move_disable_coasts(bench):
    drives, master = bench(["slider1"])
    nid, cpu = NODE["slider1"], CPU["slider1"]
    use_csv(master, nid)
    start = enable(master, nid)[1]
    v_counts = round(0.2 * cpu)  # 0.2 m/s
    for _ in range(250):
        sw, pos, torque = master.cycle({nid: (0x0F, v_counts)})[nid]
    assert (
        sw & cia402.SW_MODE_12
        and not sw & cia402.SW_TARGET_REACHED
        and abs((pos - start) / cpu - 0.2 * 0.5) < 0.01
    )
    assert torque > 0 and abs(master.nodes[nid].sdo[0x606C].raw - v_counts) < 0.02 * v_counts
    trace = [master.cycle({nid: (0x07, v_counts)})[nid] for _ in range(200)]  # disable operation
    assert trace[0][0] & 0x0277 == SO and all(t[2] == 0 for t in trace[2:])  # unpowered
    assert trace[-1][1] == trace[-2][1] and trace[-1][1] > pos  # coasted to a stop


def test_quick_stop_decelerates_then_switch_on_disabled(bench):
    drives, master = bench(["slider2"])
    nid, cpu = NODE["slider2"], CPU["slider2"]
    use_csv(master, nid)
    enable(master, nid)
    for _ in range(150):
        master.cycle({nid: (0x0F, round(-0.5 * cpu))})
    sdo_velocity = [master.nodes[nid].sdo[0x606C].raw]
    states = []
    for _ in range(100):
        sw = master.cycle({nid: (0x02, round(-0.5 * cpu))})[nid][0]
        states.append(cia402.state_from_statusword(sw))
        sdo_velocity.append(master.nodes[nid].sdo[0x606C].raw)
        if states[-1] == cia402.SWITCH_ON_DISABLED:
            break
    assert states[0] == cia402.QUICK_STOP_ACTIVE and states[-1] == cia402.SWITCH_ON_DISABLED
    assert all(b >= a - 500 for a, b in zip(sdo_velocity, sdo_velocity[1:]))  # monotonic towards 0
    assert abs(sdo_velocity[-1]) < 0.01 * cpu and len(states) > 5


def test_following_error_fault_emcy_and_reset(bench):
    drives, master = bench(["joint2"])
    nid, node = NODE["joint2"], master.nodes[NODE["joint2"]]
    enable(master, nid)
    window = node.sdo[0x6065].raw
    sw = master.cycle({nid: (0x0F, window * 3)})[nid][0]  # a jump the loop cannot follow
    states = [cia402.state_from_statusword(sw)]
    while states[-1] != cia402.FAULT and len(states) < 50:
        sw = master.cycle({nid: (0x0F, window * 3)})[nid][0]
        states.append(cia402.state_from_statusword(sw))
    assert cia402.FAULT_REACTION_ACTIVE in states and states[-1] == cia402.FAULT
    assert sw & cia402.SW_MODE_13
    with node.emcy.emcy_received:
        assert node.emcy.emcy_received.wait_for(
            lambda: [e.code for e in node.emcy.active] == [0x8611], WAIT_S
        )
    assert (
        node.emcy.active[0].register & 0x01
        and node.sdo[0x603F].raw == 0x8611
        and node.sdo[0x1001].raw
    )
    pos = master.cycle({nid: (0x00, 0)})[nid][1]
    assert (
        master.cycle({nid: (0x80, pos)})[nid][0] & 0x0277 == SOD
    )  # fault reset: rising edge of bit 7
    with node.emcy.emcy_received:
        assert node.emcy.emcy_received.wait_for(lambda: node.emcy.log[-1].code == 0, WAIT_S)
    assert node.emcy.active == [] and node.sdo[0x603F].raw == 0
    enable(master, nid, target=pos)
    drives["joint2"].inject_following_error()
    master.cycle({nid: (0x0F, pos)})
    with node.emcy.emcy_received:
        assert node.emcy.emcy_received.wait_for(lambda: len(node.emcy.active) == 1, WAIT_S)


@pytest.mark.parametrize("name, method, start", [("slider1", 17, 0.30), ("slider2", 17, 0.80)])
def test_homing_on_the_limit_switch(bench, name, method, start):
    drives, master = bench([name], positions={name: start})
    nid, cpu, sdo = NODE[name], CPU[name], master.nodes[NODE[name]].sdo
    switch = CONFIG.sim.axes[name].home_switch
    sdo[0x6098].raw = method
    sdo[0x6099][1].raw = round(0.3 * cpu)  # switch search 0.3 m/s
    sdo[0x6099][2].raw = round(0.005 * cpu)  # zero search 5 mm/s
    sdo[0x609A].raw = round(10.0 * cpu)
    sdo[0x607C].raw = round(switch * cpu)  # home offset: the switch edge in rail counts
    sdo[0x6060].raw = int(cia402.Mode.HOMING)
    enable(master, nid)
    sw = master.cycle({nid: (0x1F, 0)})[nid][0]
    assert sw & 0x3400 == 0  # homing in progress
    for _ in range(3000):
        sw, pos, _ = master.cycle({nid: (0x1F, 0)})[nid]
        if sw & 0x3400 != 0:
            break
    assert sw & 0x3400 == 0x1400, f"homing status 0x{sw:04X}"  # attained + target reached
    load = drives[name].physics.load
    assert abs(load - switch) < 0.002 and abs(pos - load * cpu) < 0.0002 * cpu
    assert master.nodes[nid].sdo[0x6061].raw == cia402.Mode.HOMING


def test_homing_on_the_current_position(bench):
    drives, master = bench(["joint1"])
    nid, sdo = NODE["joint1"], master.nodes[NODE["joint1"]].sdo
    sdo[0x6098].raw, sdo[0x607C].raw, sdo[0x6060].raw = 35, -1234, int(cia402.Mode.HOMING)
    with pytest.raises(canopen.SdoAbortedError):
        sdo[0x6098].raw = 3  # a method this drive does not have
    enable(master, nid)
    results = [master.cycle({nid: (0x1F, 0)})[nid] for _ in range(5)]
    assert results[-1][0] & 0x3400 == 0x1400 and results[-1][1] == -1234


# ---------------------------------------------------------------- faults and determinism
def test_heartbeat_period_and_loss(bench):
    drives, master = bench(["joint4"])
    nid, sdo = NODE["joint4"], master.nodes[NODE["joint4"]].sdo
    sdo[0x1017].raw = 20
    assert master.wait_for(lambda: len(master.heartbeats[nid]) >= 8)
    stamps = [t for t, state in master.heartbeats[nid] if state == 127]
    period = (stamps[-1] - stamps[0]) / (len(stamps) - 1)
    assert 0.012 < period < 0.035, period
    drives["joint4"].lose_heartbeat(True)
    count = len(master.heartbeats[nid])
    assert not master.wait_for(lambda: len(master.heartbeats[nid]) > count + 1, 0.15)
    with pytest.raises(canopen.SdoCommunicationError):
        sdo.upload(0x1000, 0)
    drives["joint4"].lose_heartbeat(False)
    count = len(master.heartbeats[nid])
    assert master.wait_for(lambda: len(master.heartbeats[nid]) >= count + 2)


def test_frozen_encoder_and_bus_off(bench):
    drives, master = bench(["slider1"])
    nid, cpu, drive = NODE["slider1"], CPU["slider1"], drives["slider1"]
    use_csv(master, nid)
    enable(master, nid)
    v = round(0.1 * cpu)
    for _ in range(50):
        master.cycle({nid: (0x0F, v)})
    drive.freeze_encoder(True)
    frozen = [master.cycle({nid: (0x0F, v)})[nid][1] for _ in range(50)]
    moved = drive.physics.load * cpu - frozen[0]
    assert len(set(frozen)) == 1 and moved > 0.008 * cpu and master.nodes[nid].sdo[0x606C].raw == 0
    drive.freeze_encoder(False)
    assert abs(master.cycle({nid: (0x0F, v)})[nid][1] - drive.physics.load * cpu) < 1
    drive.bus_off()
    master.cycle({nid: (0x0F, v)}, expect_tpdo=False)
    drive.recover()
    sw = master.cycle({nid: (0x0F, v)})[nid][0]
    node = master.nodes[nid]
    with node.emcy.emcy_received:
        assert node.emcy.emcy_received.wait_for(
            lambda: [e.code for e in node.emcy.active] == [0x8140], WAIT_S
        )
    assert cia402.state_from_statusword(sw) in (cia402.FAULT_REACTION_ACTIVE, cia402.FAULT)


def _trace(bench, seed_positions) -> list[int]:
    drives, master = bench(["joint3", "slider2"], positions=seed_positions)
    use_csv(master, NODE["slider2"])
    master.nmt(0x01, 0)
    for cw in (0x06, 0x07, 0x0F):
        master.cycle({NODE["joint3"]: (cw, 0), NODE["slider2"]: (cw, 0)})
    trace = []
    for k in range(300):
        r = master.cycle(
            {NODE["joint3"]: (0x0F, 40 * k), NODE["slider2"]: (0x0F, 30000 if k < 150 else -20000)}
        )
        trace += [r[NODE["joint3"]][1], r[NODE["joint3"]][2], r[NODE["slider2"]][1]]
    return trace


def test_same_seed_same_trace(bench):
    assert _trace(bench, {}) == _trace(bench, {})


def test_physics_is_seeded_and_pure():
    def run(seed):
        physics = AxisPhysics(
            axis_params(CONFIG, "slider1"), CONFIG.cycle.period_s, seed=seed, position=0.5
        )
        out = []
        for k in range(400):
            physics.step(Drive.VELOCITY if k < 200 else Drive.BRAKE, 0.3)
            out.append((physics.encoder_counts, physics.effort))
        return out

    assert run(7) == run(7) and run(7) != run(8)
