"""The simulated drives as standard CiA 402 drives (issue 12): their own clock, event-driven
TPDOs, NMT per CiA 301, the master watched (0x1016, 0x6007, RPDO deadline), 0x605A, the
communication objects, the generated EDS, and the drive variations.

Masters are canopen's own (BaseNode402, RemoteNode) on a python-can `virtual` channel per test;
frames are waited for with timeouts. Times are the bus's frame timestamps (set when sent).
"""

from __future__ import annotations

import struct
import threading
import time

import canopen
import pytest
from canopen.objectdictionary.eds import import_eds
from canopen.profiles.p402 import BaseNode402

from common.errors import ConfigError
from services.motor_bridge.protocol import cia402
from services.motor_bridge.protocol.pdo_layout import PDO_INVALID
from services.motor_bridge.sim import SimDrives
from services.motor_bridge.sim.dictionary import drive_object_dictionary
from services.motor_bridge.sim.eds import EDS_PATH, _members, eds_text
from services.motor_bridge.sim.variant import load_variants, variant_from_dict
from tests.test_sim_drive import CPU, NODE, RTSO, SOD, WAIT_S, bench, enable, use_csv  # noqa: F401 (fixture)

MASTER_ID = 0x7F
OE_STATE, QSA_STATE = cia402.OPERATION_ENABLED, cia402.QUICK_STOP_ACTIVE


class Frames:
    """(timestamp, data) of every frame on some COB-IDs, seen by the master."""

    def __init__(self, network: canopen.Network, *cobs: int):
        self.cond = threading.Condition()
        self.got: dict[int, list[tuple[float, bytes]]] = {c: [] for c in cobs}
        for cob in cobs:
            network.subscribe(cob, self._on)

    def _on(self, can_id, data, timestamp):
        with self.cond:
            self.got[can_id].append((timestamp, bytes(data)))
            self.cond.notify_all()

    def wait(self, predicate, timeout: float = WAIT_S) -> bool:
        with self.cond:
            return self.cond.wait_for(predicate, timeout)


def map_event_tpdo(
    sdo, comm: int, cob: int, entries: tuple[int, ...], inhibit_100us: int, event_ms: int
) -> None:
    """CiA 301 order, event-driven (255): invalidate, mapping, timers, validate."""
    sdo.download(comm, 1, struct.pack("<I", cob | PDO_INVALID))
    sdo.download(comm + 0x200, 0, b"\x00")
    for sub, entry in enumerate(entries, start=1):
        sdo.download(comm + 0x200, sub, struct.pack("<I", entry))
    sdo.download(comm + 0x200, 0, bytes([len(entries)]))
    sdo.download(comm, 2, bytes([255]))
    sdo.download(comm, 3, struct.pack("<H", inhibit_100us))
    sdo.download(comm, 5, struct.pack("<H", event_ms))
    sdo.download(comm, 1, struct.pack("<I", cob))


SW_ENTRY, POS_ENTRY, VEL_ENTRY, DISPLAY_ENTRY = 0x60410010, 0x60640020, 0x606C0020, 0x60610008


def _sw_vel(data: bytes) -> tuple[str, int]:
    sw, vel = struct.unpack("<Hi", data)
    return cia402.state_from_statusword(sw), vel


# ---------------------------------------------------------------- canopen's BaseNode402, no SYNC
def test_base_node_402_from_the_eds_enables_and_moves_without_sync(bench):
    drives, master = bench(["joint1"], own_clock=True)
    nid = NODE["joint1"]
    node = BaseNode402(nid, str(EDS_PATH))  # the shipped EDS is the master's dictionary
    # canopen's own waits (0.2-0.8 s) are for an unloaded host; the drive answers within ms.
    node.TIMEOUT_CHECK_TPDO, node.TIMEOUT_SWITCH_STATE_SINGLE, node.TIMEOUT_SWITCH_STATE_FINAL = (
        1.0,
        2.0,
        5.0,
    )
    node.TIMEOUT_SWITCH_OP_MODE = 2.0
    master.network.add_node(node)
    node.nmt.state = "PRE-OPERATIONAL"
    node.pdo.read()
    node.rpdo[1].trans_type = 255  # controlword + target position, applied on reception
    node.tpdo[1].trans_type, node.tpdo[1].inhibit_time, node.tpdo[1].event_timer = 255, 10, 20
    node.tpdo[2].clear()
    node.tpdo[2].add_variable(0x6061)
    node.tpdo[2].trans_type, node.tpdo[2].event_timer, node.tpdo[2].enabled = 255, 50, True
    node.rpdo.save()
    node.tpdo.save()
    node.setup_402_state_machine()
    node.nmt.state = "OPERATIONAL"
    node.op_mode = "CYCLIC SYNCHRONOUS POSITION"
    assert node.op_mode == "CYCLIC SYNCHRONOUS POSITION"
    start = node.sdo[0x6064].raw
    node.rpdo[1]["Target position"].raw = start
    node.state = "OPERATION ENABLED"
    for k in range(1, 41):  # 20000 counts in 500-count steps, one per TPDO
        node.rpdo[1]["Target position"].raw = start + 500 * k
        node.rpdo[1].transmit()
        assert node.tpdo[1].wait_for_reception(WAIT_S) is not None
    deadline = time.monotonic() + 5.0
    while abs(node.tpdo_values[0x6064] - (start + 20000)) > 50 and time.monotonic() < deadline:
        node.tpdo[1].wait_for_reception(WAIT_S)
    assert abs(node.tpdo_values[0x6064] - (start + 20000)) <= 50
    assert node.state == "OPERATION ENABLED" and drives["joint1"].sync_count == 0
    node.state = "SWITCH ON DISABLED"
    assert cia402.state_from_statusword(drives["joint1"].statusword) == cia402.SWITCH_ON_DISABLED


def test_event_driven_tpdo_event_timer_at_rest_and_inhibit_time_in_motion(bench):
    drives, master = bench(["slider1"], own_clock=True)
    nid, cpu, sdo = NODE["slider1"], CPU["slider1"], master.nodes[NODE["slider1"]].sdo
    map_event_tpdo(sdo, 0x1801, 0x280 + nid, (SW_ENTRY, POS_ENTRY), inhibit_100us=100, event_ms=40)
    frames = Frames(master.network, 0x280 + nid)
    got = frames.got[0x280 + nid]
    master.nmt(0x01, nid)
    assert frames.wait(lambda: len(got) >= 8)  # nothing changes: the event timer alone
    gaps = [b[0] - a[0] for a, b in zip(got[1:], got[2:])]
    assert min(gaps) >= 0.039 and sum(gaps) / len(gaps) < 0.08, gaps
    sdo[0x6060].raw = int(cia402.Mode.CSV)
    for cw in (0x06, 0x07, 0x0F):
        sdo[0x6040].raw = cw
    sdo[0x60FF].raw = round(0.2 * cpu)  # moving: on change, at most every 10 ms
    n = len(got)
    assert frames.wait(lambda: len(got) >= n + 20)
    moving = got[n + 5 :]
    gaps = [b[0] - a[0] for a, b in zip(moving, moving[1:])]
    assert min(gaps) >= 0.0099 and sum(gaps) / len(gaps) < 0.03, gaps
    assert len({struct.unpack("<Hi", d)[1] for _, d in moving}) == len(
        moving
    )  # a new position each
    assert drives["slider1"].sync_count == 0


# ---------------------------------------------------------------- losing the master
def _heartbeats(
    master, stop: threading.Event, sent: list[float], period_s: float = 0.02
) -> threading.Thread:
    def run():  # the master's heartbeat producer (state 5)
        while not stop.is_set():
            master.network.send_message(0x700 + MASTER_ID, b"\x05")
            sent.append(time.time())
            stop.wait(period_s)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


CONSUMER_MS = 80  # the drive's consumer heartbeat time for the master's (10 ms) heartbeat


def test_csv_axis_runs_on_without_the_master_then_stops_within_its_consumer_heartbeat_time(bench):
    drives, master = bench(["slider1"], own_clock=True)
    nid, cpu, sdo = NODE["slider1"], CPU["slider1"], master.nodes[NODE["slider1"]].sdo
    use_csv(master, nid)
    sdo[0x1016][1].raw = MASTER_ID << 16 | CONSUMER_MS
    sdo[0x6007].raw = 3  # losing it: quick stop
    map_event_tpdo(sdo, 0x1801, 0x280 + nid, (SW_ENTRY, VEL_ENTRY), inhibit_100us=20, event_ms=10)
    frames = Frames(master.network, 0x280 + nid, 0x80 + nid)
    got = frames.got[0x280 + nid]
    stop, sent = threading.Event(), []
    _heartbeats(master, stop, sent, period_s=0.01)
    try:
        enable(master, nid)
        v = round(0.2 * cpu)
        for _ in range(150):
            master.cycle({nid: (0x0F, v)})
        last_sync, pos0 = time.time(), sdo[0x6064].raw
        assert frames.wait(
            lambda: got and got[-1][0] - last_sync > 0.2
        )  # no SYNC, no RPDO for 200 ms
        after = [_sw_vel(d) for t, d in got if t > last_sync]
        assert all(s == OE_STATE and abs(vel - v) < 0.05 * v for s, vel in after), after[-5:]
        assert sdo[0x6064].raw - pos0 > 0.9 * 0.2 * 0.2 * cpu  # ... and kept going at 0.2 m/s
    finally:
        stop.set()
    last_heartbeat = sent[-1]
    assert frames.wait(
        lambda: any(t > last_heartbeat and abs(_sw_vel(d)[1]) < 0.001 * cpu for t, d in got)
    )
    stopped_at = next(t for t, d in got if t > last_heartbeat and abs(_sw_vel(d)[1]) < 0.001 * cpu)
    # Detected after the consumer time, then braking from 0.2 m/s at the quick-stop ramp (8 ms).
    assert CONSUMER_MS / 1000 <= stopped_at - last_heartbeat < CONSUMER_MS / 1000 + 0.03, (
        stopped_at - last_heartbeat
    )
    assert frames.wait(
        lambda: any(d[:2] == b"\x30\x81" for _, d in frames.got[0x80 + nid])
    )  # EMCY 0x8130
    assert frames.wait(lambda: _sw_vel(got[-1][1])[0] == cia402.SWITCH_ON_DISABLED)  # 0x605A = 2


def test_csp_axis_holds_its_last_target_without_the_master(bench):
    drives, master = bench(["joint1"], own_clock=True)
    nid, sdo = NODE["joint1"], master.nodes[NODE["joint1"]].sdo
    map_event_tpdo(sdo, 0x1801, 0x280 + nid, (SW_ENTRY, POS_ENTRY), inhibit_100us=20, event_ms=10)
    frames = Frames(master.network, 0x280 + nid)
    got = frames.got[0x280 + nid]
    enable(master, nid)
    for k in range(1, 101):
        master.cycle({nid: (0x0F, 60 * k)})
    last_sync = time.time()
    assert frames.wait(lambda: got and got[-1][0] - last_sync > 0.2)
    after = [struct.unpack("<Hi", d) for t, d in got if t > last_sync + 0.05]
    assert all(
        cia402.state_from_statusword(sw) == OE_STATE and abs(pos - 6000) <= 20 for sw, pos in after
    ), after


def test_rpdo_deadline_with_0x6007_disable_voltage(bench):
    drives, master = bench(["joint2"])
    nid, sdo = NODE["joint2"], master.nodes[NODE["joint2"]].sdo
    sdo[0x1400][5].raw = 150  # RPDO1 deadline 150 ms
    sdo[0x6007].raw = 2
    emcy = Frames(master.network, 0x80 + nid)
    timeouts = lambda: sum(d[:2] == b"\x50\x82" for _, d in emcy.got[0x80 + nid])  # EMCY 0x8250
    master.nmt(0x01, nid)
    master.cycle({nid: (0x00, 0)})  # one RPDO, then none: not enabled, only reported
    assert emcy.wait(lambda: timeouts() == 1)
    assert cia402.state_from_statusword(_sync_only(master, nid)) == cia402.SWITCH_ON_DISABLED
    enable(master, nid)  # RPDOs again: the deadline watches again
    for _ in range(10):
        last_rpdo = time.monotonic()  # before the last RPDO left
        master.cycle({nid: (0x0F, 0)})
    states = []
    while time.monotonic() < last_rpdo + WAIT_S:  # SYNC goes on, the RPDO stops
        states.append(cia402.state_from_statusword(_sync_only(master, nid)))
        if states[-1] == cia402.SWITCH_ON_DISABLED:
            break
    assert states[0] == OE_STATE and states[-1] == cia402.SWITCH_ON_DISABLED
    assert time.monotonic() - last_rpdo >= 0.15
    assert emcy.wait(lambda: timeouts() == 2)


def _sync_only(master, nid: int) -> int:
    """SYNC without RPDO; the statusword of the TPDO1 that answers it."""
    with master._cond:
        master._tpdo.clear()
    master.network.sync.transmit()
    assert master.wait_for(lambda: nid in master._tpdo)
    return struct.unpack("<Hih", master._tpdo[nid])[0]


def test_nmt_pre_operational_does_not_stop_the_drive_nmt_stopped_is_0x6007s(bench):
    drives, master = bench(["slider2"], own_clock=True)
    nid, cpu, sdo = NODE["slider2"], CPU["slider2"], master.nodes[NODE["slider2"]].sdo
    use_csv(master, nid)
    enable(master, nid)
    for _ in range(100):
        master.cycle({nid: (0x0F, round(-0.1 * cpu))})
    master.nmt(0x80, nid)  # PRE-OPERATIONAL: no PDOs, the drive runs on
    start, deadline = sdo[0x6064].raw, time.monotonic() + 3.0
    while time.monotonic() < deadline:
        state = cia402.state_from_statusword(sdo[0x6041].raw)
        assert state == OE_STATE
        if start - sdo[0x6064].raw > 0.02 * cpu:  # 20 mm on at 0.1 m/s, no master frame
            break
    assert start - sdo[0x6064].raw > 0.02 * cpu
    master.nmt(0x02, nid)  # STOPPED: 0x6007 = 1 (default): fault signal
    master.nmt(0x80, nid)
    assert cia402.state_from_statusword(sdo[0x6041].raw) in (
        cia402.FAULT_REACTION_ACTIVE,
        cia402.FAULT,
    )
    assert sdo[0x6007].raw == 1 and sdo[0x1003][1].raw == 0x8100


# ---------------------------------------------------------------- 0x605A quick stop option codes
@pytest.mark.parametrize("option", [0, 1, 2, 3, 5, 6, 7])
def test_quick_stop_option_codes(bench, option):
    drives, master = bench(["slider1"])
    nid, cpu, sdo = NODE["slider1"], CPU["slider1"], master.nodes[NODE["slider1"]].sdo
    use_csv(master, nid)
    sdo[0x605A].raw = option
    sdo[0x6084].raw, sdo[0x6085].raw = (
        round(3.0 * cpu),
        round(10.0 * cpu),
    )  # slow-down, quick-stop ramps
    enable(master, nid)
    v = round(0.3 * cpu)
    for _ in range(150):
        master.cycle({nid: (0x0F, v)})
    trace = [master.cycle({nid: (0x02, v)})[nid] for _ in range(80)]
    states = [cia402.state_from_statusword(t[0]) for t in trace]
    if option == 0:  # disable at once: unpowered, coasting
        assert states[0] == cia402.SWITCH_ON_DISABLED and trace[1][2] == 0
        return
    braking = next(
        i for i, t in enumerate(trace) if t[0] & cia402.SW_TARGET_REACHED or states[i] != QSA_STATE
    )
    expected_s = {1: 0.3 / 3.0, 2: 0.3 / 10.0}.get(
        (option - 1) % 4 + 1, 0.3 / 75.0
    )  # 75: current limit
    assert (
        states[0] == QSA_STATE and abs(braking * 0.002 - expected_s) < 0.3 * expected_s + 0.006
    ), braking
    if option < 5:
        assert states[-1] == cia402.SWITCH_ON_DISABLED
        return
    assert states[-1] == QSA_STATE  # 5-8: stopped, and stay in QUICK STOP ACTIVE
    assert cia402.state_from_statusword(master.cycle({nid: (0x0F, 0)})[nid][0]) == OE_STATE  # 16
    master.cycle({nid: (0x02, 0)})
    assert (
        cia402.state_from_statusword(master.cycle({nid: (0x00, 0)})[nid][0])
        == cia402.SWITCH_ON_DISABLED
    )  # 12


# ---------------------------------------------------------------- communication objects, statusword
def test_error_history_emcy_and_sync_cob_ids(bench):
    drives, master = bench(["joint3"])
    nid, sdo = NODE["joint3"], master.nodes[NODE["joint3"]].sdo
    assert sdo[0x1005].raw == 0x80 and sdo[0x1014].raw == 0x80 + nid and sdo[0x1003][0].raw == 0
    sdo[0x1014].raw = 0x0F0 + nid
    emcy = Frames(master.network, 0x0F0 + nid)
    drives["joint3"].inject_emcy(0x4310)
    drives["joint3"].inject_emcy(0x5530)
    assert emcy.wait(lambda: len(emcy.got[0x0F0 + nid]) == 2)
    assert [sdo[0x1003][k].raw for k in (0, 1, 2)] == [2, 0x5530, 0x4310]
    with pytest.raises(canopen.SdoAbortedError):
        sdo[0x1003][0].raw = 1  # only 0 may be written: clears the history
    sdo[0x1003][0].raw = 0
    assert sdo[0x1003][0].raw == 0 and sdo[0x1003][1].raw == 0
    with pytest.raises(canopen.SdoAbortedError):
        sdo[0x1005].raw = 0x4000_0080  # we consume SYNC; we do not produce it
    sdo[0x1005].raw = 0x081
    master.nmt(0x01, nid)
    master.network.send_message(0x080, b"")  # no longer our SYNC
    assert not master.wait_for(lambda: nid in master._tpdo, 0.1)
    master.network.send_message(0x081, b"")
    assert master.wait_for(lambda: nid in master._tpdo)
    assert sdo[0x60C2][1].raw == 2 and sdo[0x60C2][2].raw == -3  # 2 ms interpolation period
    assert sdo[0x6502].raw == (1 << 5) | (1 << 7) | (1 << 8)  # homing, CSP, CSV


def test_statusword_bit_4_follows_the_dc_link(bench):
    drives, master = bench(["joint4"])
    nid, drive = NODE["joint4"], drives["joint4"]
    master.nmt(0x01, nid)
    assert master.cycle({nid: (0x00, 0)})[nid][0] & 0x027F == SOD  # voltage enabled in SOD
    drive.set_dc_link(False)
    assert master.cycle({nid: (0x06, 0)})[nid][0] & 0x027F == RTSO & ~0x10
    assert (
        master.cycle({nid: (0x07, 0)})[nid][0] & 0x027F == RTSO & ~0x10
    )  # no switch on without it
    drive.set_dc_link(True)
    assert cia402.state_from_statusword(master.cycle({nid: (0x0F, 0)})[nid][0]) == OE_STATE
    drive.set_dc_link(False)
    sw = master.cycle({nid: (0x0F, 0)})[nid][0]
    assert (
        cia402.state_from_statusword(sw) in (cia402.FAULT_REACTION_ACTIVE, cia402.FAULT)
        and not sw & 0x10
    )


# ---------------------------------------------------------------- the EDS
def test_the_shipped_eds_is_generated_from_the_dictionary_and_canopen_reads_it_back():
    assert EDS_PATH.read_text() == eds_text(), "stale: run python -m services.motor_bridge.sim.eds"
    for nid in (1, 42):
        ours = {(v.index, v.subindex): v for v in _members(drive_object_dictionary(nid))}
        theirs = {(v.index, v.subindex): v for v in _members(import_eds(str(EDS_PATH), nid))}
        assert sorted(theirs) == sorted(ours)
        for key, var in ours.items():
            got = theirs[key]
            assert (got.name, got.data_type, got.access_type, got.default, got.pdo_mappable) == (
                var.name,
                var.data_type,
                var.access_type,
                var.default,
                var.pdo_mappable,
            ), key
    od = import_eds(str(EDS_PATH), 3)
    assert od.device_information.nr_of_RXPDO == 4 and od[0x1803][1].default == PDO_INVALID | 0x483


# ---------------------------------------------------------------- variations of the same drive
ACE = variant_from_dict({"preset": "ace"}, "test")


def test_ace_variant_identity_units_pdo34_and_quick_stop_option(bench):
    drives, master = bench(["slider1", "joint1"], variants={"slider1": ACE, "joint1": ACE})
    frames = Frames(
        master.network, *(c + NODE[n] for c in (0x380, 0x480) for n in ("slider1", "joint1"))
    )
    for name in ("slider1", "joint1"):
        sdo = master.nodes[NODE[name]].sdo
        assert (sdo[0x1018][1].raw, sdo[0x1018][2].raw) == (0xACE, 0x402402)
        assert sdo.upload(0x1008, 0) == b"ACE Servo 402" and sdo[0x605A].raw == 6
    sdo, nid = master.nodes[NODE["slider1"]].sdo, NODE["slider1"]
    assert abs(sdo[0x6064].raw - 400_000) <= 1 and sdo[0x60A8].raw == 0xFA010000  # 0.40 m in um
    assert master.nodes[NODE["joint1"]].sdo[0x60A9].raw == 0xFD410300  # millidegree/s
    master.nmt(0x01, 0)  # PDO3/PDO4 valid at power-up: frames, no SYNC
    assert frames.wait(lambda: all(len(v) >= 2 for v in frames.got.values()))
    use_csv(master, nid)
    deadline = time.monotonic() + WAIT_S
    while sdo[0x6061].raw != cia402.Mode.CSV and time.monotonic() < deadline:
        pass  # 60 ms late: a master waits for 0x6061 (SDO round trips)
    assert sdo[0x6061].raw == cia402.Mode.CSV
    enable(master, nid)
    start = sdo[0x6064].raw
    for _ in range(250):
        master.cycle({nid: (0x0F, 100_000)})  # 0.1 m/s in um/s
    assert abs(sdo[0x606C].raw - 100_000) < 2000 and abs((sdo[0x6064].raw - start) - 45_000) < 6000
    sdo[0x6092][1].raw = sdo[0x6092][1].raw * 1000  # the master's units: nanometres
    assert (
        abs(sdo[0x6064].raw / 1000 - drives["slider1"].physics.load * 1e6) < 2
        and sdo[0x60A8].raw == 0
    )


def test_a_60_ms_mode_switch_lag_and_a_homing_edge_sent_too_early(bench):
    drives, master = bench(["joint1"], variants={"joint1": ACE}, own_clock=True)
    nid, sdo = NODE["joint1"], master.nodes[NODE["joint1"]].sdo
    frames = Frames(master.network, 0x380 + nid)  # TPDO3: statusword + mode display, event-driven
    got = frames.got[0x380 + nid]
    master.nmt(0x01, nid)
    for cw in (0x06, 0x07, 0x0F):
        sdo[0x6040].raw = cw
    sdo[0x607C].raw = 5000
    written = time.time()
    sdo[0x6060].raw = int(cia402.Mode.HOMING)
    sdo[0x6040].raw = 0x1F  # the start edge, before 0x6061 shows homing
    assert sdo[0x6061].raw == cia402.Mode.CSP
    assert frames.wait(lambda: any(d[2] == cia402.Mode.HOMING for _, d in got))
    switched = next(t for t, d in got if d[2] == cia402.Mode.HOMING)
    assert switched - written >= 0.06
    n = len(got)
    assert frames.wait(lambda: len(got) >= n + 2)  # the event timer: the drive keeps reporting
    sw = struct.unpack("<Hb", got[-1][1])[0]
    assert not sw & cia402.SW_MODE_12 and sdo[0x6064].raw != 5000  # that edge started nothing
    sdo[0x6040].raw = 0x0F
    sdo[0x6040].raw = 0x1F  # a new edge in homing mode: method 37
    assert frames.wait(lambda: struct.unpack("<Hb", got[-1][1])[0] & 0x3400 == 0x1400)
    assert sdo[0x6064].raw == 5000


def test_a_drive_that_reboots_on_request(bench):
    drives, master = bench(
        ["joint1"], variants={"joint1": variant_from_dict({"reboot_on_request": True}, "t")}
    )
    std, std_master = bench(["joint2"])
    nid, sdo = NODE["joint1"], master.nodes[NODE["joint1"]].sdo
    with pytest.raises(canopen.SdoAbortedError) as err:
        std_master.nodes[NODE["joint2"]].sdo.download(0x2001, 0, b"boot")
    assert err.value.code == 0x06020000  # the standard drive has no such object
    with pytest.raises(canopen.SdoAbortedError):
        sdo.download(0x2001, 0, b"nope")
    sdo[0x1017].raw = 20
    sdo[0x605A].raw = 6
    master.nmt(0x01, nid)
    for cw in (0x06, 0x07):
        sdo[0x6040].raw = cw
    assert master.wait_for(lambda: any(s == 5 for _, s in master.heartbeats[nid]))  # OPERATIONAL
    n = len(master.heartbeats[nid])
    sdo.download(0x2001, 0, b"boot")
    assert master.wait_for(lambda: any(s == 0 for _, s in master.heartbeats[nid][n:]))  # boot-up
    assert drives["joint1"].nmt_state == "PRE-OPERATIONAL"
    assert sdo[0x1017].raw == 0 and sdo[0x605A].raw == 2
    assert cia402.state_from_statusword(sdo[0x6041].raw) == cia402.SWITCH_ON_DISABLED


def test_a_drive_that_knows_only_homing_37(bench):
    only37 = variant_from_dict({"homing_methods": [17, 18, 37]}, "t")
    drives, master = bench(["joint1", "joint2"], variants={"joint1": only37})
    sdo = master.nodes[NODE["joint1"]].sdo
    assert sdo[0x6098].raw == 37
    with pytest.raises(canopen.SdoAbortedError) as err:
        sdo[0x6098].raw = 35
    assert err.value.code == 0x06090030
    sdo[0x6098].raw = 37
    master.nodes[NODE["joint2"]].sdo[0x6098].raw = 35  # the standard drive has both


def test_variants_from_the_bridge_toml(tmp_path):
    path = tmp_path / "bridge.toml"
    path.write_text(
        '[sim.axes.joint1.drive]\npreset = "ace"\nquick_stop_option = 5\n'
        "[sim.axes.slider2.drive]\nmode_switch_lag_ms = 20\n"
    )
    variants = load_variants(path)
    assert variants["joint1"].vendor_id == 0xACE and variants["joint1"].quick_stop_option == 5
    assert variants["slider2"].mode_switch_lag_ms == 20 and variants["slider2"].vendor_id == 0x5E1
    assert variants["joint2"] == load_variants(None)["joint2"]
    drives = SimDrives(
        interface="virtual",
        channel="unused",
        bridge_config_path=str(path),
        names=("joint1", "joint2"),
    )
    assert (
        drives["joint1"].node.sdo[0x1018][1].raw == 0xACE
        and drives["joint2"].node.sdo[0x1018][1].raw == 0x5E1
    )
    for body, field in [
        ('vendor_id = "0xACE"', "vendor_id"),
        ("homing_methods = [36]", "homing_methods"),
        ('units = "rpm"', "units"),
        ("quick_stop_option = 9", "quick_stop_option"),
        ('preset = "nope"', "preset"),
        ("colour = 1", "colour"),
        ("pdo34_valid = 1", "pdo34_valid"),
    ]:
        path.write_text(f"[sim.axes.joint3.drive]\n{body}\n")
        with pytest.raises(ConfigError, match=rf"sim\.axes\.joint3\.drive\.{field}"):
            load_variants(path)
