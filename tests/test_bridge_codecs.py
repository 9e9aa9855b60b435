"""CANopen frame codecs against hand-written byte tables, round trips and overflow errors; the
one PDO layout (protocol/pdo_layout.py) against the frames the codecs make.

The drive's side of each frame (what the bridge receives it encodes, what it sends it decodes)
is written out here with struct, independently of the bridge's codecs: production has no use
for it, and an independent inverse is the better check."""

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from services.motor_bridge.config import AxisConfig, load_bridge_config
from services.motor_bridge.protocol import cia402, codecs, pdo_layout
from services.motor_bridge.protocol.pdo_layout import NmtCommand, NmtState

I32 = st.integers(-(1 << 31), (1 << 31) - 1)
I16 = st.integers(-(1 << 15), (1 << 15) - 1)
U16 = st.integers(0, 0xFFFF)


@pytest.fixture(scope="module")
def axes():
    return load_bridge_config().axes


# ---------------------------------------------------------------- the drive's side, by hand
def drive_tpdo1(node, sw, pos, torque) -> codecs.Frame:
    return codecs.Frame(0x180 + node, struct.pack("<Hih", sw, pos, torque))


def drive_decode_rpdo1(data: bytes) -> tuple[int, int]:
    return struct.unpack("<Hi", data)


def drive_emcy(node, code, register, manufacturer=b"") -> codecs.Frame:
    return codecs.Frame(0x080 + node, struct.pack("<HB5s", code, register, manufacturer))


def drive_torque_to_per_mille(axis, torque, factor=1.0) -> int:
    return round(torque / factor / axis.rated_torque_nm * 1000.0)


# ---------------------------------------------------------------- byte tables
@pytest.mark.parametrize(
    "node, cw, target, can_id, data",
    [
        (1, 0x000F, 100000, 0x201, "0f00a0860100"),
        (6, 0x0006, -1, 0x206, "0600ffffffff"),
        (3, 0x001F, -(1 << 31), 0x203, "1f0000000080"),
        (127, 0x0080, (1 << 31) - 1, 0x27F, "8000ffffff7f"),
    ],
)
def test_rpdo1_bytes(node, cw, target, can_id, data):
    frame = codecs.encode_rpdo1(node, cw, target)
    assert frame == codecs.Frame(can_id, bytes.fromhex(data))
    assert drive_decode_rpdo1(frame.data) == (cw, target)


def test_rpdo2_bytes():
    assert codecs.encode_rpdo2(4, -100000) == codecs.Frame(0x304, bytes.fromhex("6079feff"))


@pytest.mark.parametrize(
    "sw, pos, torque, data",
    [
        (0x0237, 100000, 250, "3702a0860100fa00"),
        (0x1637, -2, -1000, "3716feffffff18fc"),
        (0x0008, 0, 0, "0800000000000000"),
    ],
)
def test_tpdo1_bytes(sw, pos, torque, data):
    frame = drive_tpdo1(2, sw, pos, torque)
    assert frame.can_id == 0x182 and frame.data == bytes.fromhex(data) and len(frame.data) == 8
    assert codecs.decode_tpdo1(bytes.fromhex(data)) == codecs.Tpdo1(sw, pos, torque)


def test_tpdo2_bytes():
    assert codecs.decode_tpdo2(bytes.fromhex("a0860100")) == 100000
    assert codecs.decode_tpdo2(bytes.fromhex("6079feff")) == -100000


def test_nmt_sync_heartbeat_bytes():
    assert codecs.encode_nmt(NmtCommand.START, 3) == codecs.Frame(0x000, b"\x01\x03")
    assert codecs.encode_nmt(NmtCommand.RESET_COMMUNICATION) == codecs.Frame(0x000, b"\x82\x00")
    assert codecs.encode_nmt(NmtCommand.PRE_OPERATIONAL, 6) == codecs.Frame(0x000, b"\x80\x06")
    assert codecs.encode_sync() == codecs.Frame(0x080, b"")
    assert codecs.encode_heartbeat(4, NmtState.OPERATIONAL) == codecs.Frame(0x704, b"\x05")
    assert codecs.encode_heartbeat(127, NmtState.OPERATIONAL) == codecs.Frame(0x77F, b"\x05")
    assert codecs.is_boot_up(b"\x00") and codecs.is_boot_up(
        b"\x80"
    )  # bit 7: node guarding's toggle
    assert (
        not codecs.is_boot_up(b"\x05")
        and not codecs.is_boot_up(b"\x7f")
        and not codecs.is_boot_up(b"")
    )


@pytest.mark.parametrize(
    "data, code, register, text",
    [
        ("1023040000000000", 0x2310, 0x04, "over-current"),
        ("1032040000000000", 0x3210, 0x04, "over-voltage"),
        ("2032040000000000", 0x3220, 0x04, "under-voltage"),
        ("1043080000000000", 0x4310, 0x08, "temperature"),
        ("3081110000000000", 0x8130, 0x11, "heartbeat"),
        ("1186200102030405", 0x8611, 0x20, "following error"),
        ("0000000000000000", 0x0000, 0x00, "reset"),
        ("42ff800000000000", 0xFF42, 0x80, "manufacturer"),
        ("2123020000000000", 0x2321, 0x02, "current"),  # class fallback
    ],
)
def test_emcy_decodes_with_a_description(data, code, register, text):
    emcy = codecs.decode_emcy(bytes.fromhex(data))
    assert (emcy.error_code, emcy.error_register) == (code, register)
    assert text in emcy.description
    assert emcy.manufacturer == bytes.fromhex(data)[3:]


def test_emcy_short_manufacturer_bytes_are_padded():
    frame = drive_emcy(2, 0x8120, 0x11, b"\xaa")
    assert frame == codecs.Frame(0x082, bytes.fromhex("208111aa00000000"))
    assert codecs.decode_emcy(frame.data).manufacturer == b"\xaa\0\0\0\0"


def test_split_cob_id():
    assert pdo_layout.split_cob_id(0x183) == (pdo_layout.TPDO1_BASE, 3)
    assert pdo_layout.split_cob_id(0x080) == (pdo_layout.SYNC_ID, 0)
    assert pdo_layout.split_cob_id(0x085) == (pdo_layout.EMCY_BASE, 5)
    assert pdo_layout.split_cob_id(0x77F) == (pdo_layout.HEARTBEAT_BASE, 127)


def test_mapping_entries():
    assert pdo_layout.mapping_entry(0x6040, 0, 16) == 0x60400010
    assert pdo_layout.mapping_entry(0x607A, 0, 32) == 0x607A0020
    assert pdo_layout.mapping_entry(0x6099, 2, 32) == 0x60990220
    assert pdo_layout.split_mapping_entry(0x60770010) == (cia402.TORQUE_ACTUAL, 0, 16)
    with pytest.raises(ValueError):
        pdo_layout.mapping_entry(0x10000, 0, 8)


# ---------------------------------------------------------------- the one layout
@pytest.mark.parametrize(
    "mode, offset, velocity",
    [("csp", False, False), ("csp", True, True), ("csv", True, False), ("csv", False, True)],
)
def test_layout_matches_the_frames_the_codecs_make(mode, offset, velocity):
    """Every PDO of the layout carries exactly what its codec packs, at the COB-ID the codec
    uses; the second PDOs exist only when configured (RPDO2 on CSP axes only)."""
    lay = pdo_layout.layout_for(5, mode, velocity_offset=offset, map_velocity_actual=velocity)
    target = cia402.TARGET_VELOCITY if mode == "csv" else cia402.TARGET_POSITION
    assert [pdo_layout.split_mapping_entry(e) for e in lay.rpdo1.entries] == [
        (cia402.CONTROLWORD, 0, 16),
        (target, 0, 32),
    ]
    rpdo1 = codecs.encode_rpdo1(5, 0x000F, 1)
    assert (lay.rpdo1.cob_id, lay.rpdo1.size_bytes) == (rpdo1.can_id, len(rpdo1.data))
    assert [pdo_layout.split_mapping_entry(e) for e in lay.tpdo1.entries] == [
        (cia402.STATUSWORD, 0, 16),
        (cia402.POSITION_ACTUAL, 0, 32),
        (cia402.TORQUE_ACTUAL, 0, 16),
    ]
    assert (lay.tpdo1.cob_id, lay.tpdo1.size_bytes) == (0x185, len(drive_tpdo1(5, 0, 0, 0).data))
    assert (lay.rpdo2 is not None) == (offset and mode == "csp")
    if lay.rpdo2:
        rpdo2 = codecs.encode_rpdo2(5, 1)
        assert (lay.rpdo2.cob_id, lay.rpdo2.size_bytes) == (rpdo2.can_id, len(rpdo2.data))
        assert lay.rpdo2.entries == (pdo_layout.mapping_entry(cia402.VELOCITY_OFFSET, 0, 32),)
    assert (lay.tpdo2 is not None) == velocity
    if lay.tpdo2:
        assert (lay.tpdo2.cob_id, lay.tpdo2.size_bytes) == (0x285, 4)
    assert all(p.transmission_type == pdo_layout.SYNC_TRANSMISSION == 1 for p in lay.mapped)
    assert set(lay.disabled_comms) | {p.comm_index for p in lay.mapped} == {
        0x1400,
        0x1401,
        0x1402,
        0x1403,
        0x1800,
        0x1801,
        0x1802,
        0x1803,
    }


# ---------------------------------------------------------------- round trips and errors
@given(U16, I32, I16)
def test_tpdo1_round_trip(sw, pos, torque):
    assert codecs.decode_tpdo1(drive_tpdo1(1, sw, pos, torque).data) == codecs.Tpdo1(
        sw, pos, torque
    )


@given(U16, I32)
def test_rpdo1_round_trip(cw, target):
    assert drive_decode_rpdo1(codecs.encode_rpdo1(1, cw, target).data) == (cw, target)


@given(st.integers(0, 0xFFFF), st.integers(0, 0xFF), st.integers(1, 64))
def test_mapping_round_trip(index, sub, bits):
    assert pdo_layout.split_mapping_entry(pdo_layout.mapping_entry(index, sub, bits)) == (
        index,
        sub,
        bits,
    )


def test_field_overflow_names_the_field():
    with pytest.raises(ValueError, match="target"):
        codecs.encode_rpdo1(1, 0x000F, 1 << 31)
    with pytest.raises(ValueError, match="velocity_offset"):
        codecs.encode_rpdo2(1, 1 << 31)
    with pytest.raises(ValueError, match="node_id"):
        codecs.encode_rpdo1(0, 0x000F, 0)
    with pytest.raises(ValueError, match="8 bytes"):
        codecs.decode_tpdo1(b"\x0f\x00\x00")
    with pytest.raises(ValueError, match="4 bytes"):
        codecs.decode_tpdo2(b"\x0f\x00\x00")


def test_position_scaling_rounds_and_round_trips(axes):
    slider = axes["slider1"]  # 16384 counts per 60 mm of belt
    assert slider.counts_per_unit == pytest.approx(16384 / 0.06)
    assert codecs.position_to_counts(slider, 0.06) == 16384
    assert codecs.position_to_counts(slider, 0.06 + 0.4 / slider.counts_per_unit) == 16384
    assert codecs.position_to_counts(slider, 0.06 + 0.6 / slider.counts_per_unit) == 16385
    joint = axes["joint1"]
    assert codecs.position_to_counts(joint, -math.pi) == -16384 * 25
    assert codecs.counts_to_position(joint, 16384 * 25) == pytest.approx(math.pi)
    assert codecs.velocity_to_counts(slider, 1.5) == round(1.5 * 16384 / 0.06)
    assert codecs.counts_to_velocity(slider, 409600) == pytest.approx(1.5)


@given(st.floats(-1.3, 1.3, allow_nan=False))
def test_position_round_trip_within_half_a_count(x):
    axis = AxisConfig(
        "slider2", 2, "csv", 16384 / 0.06, 1.27, 0.004, 18, home_position=0.55, homing_speed=0.1
    )
    back = codecs.counts_to_position(axis, codecs.position_to_counts(axis, x))
    assert abs(back - x) <= 0.5 / axis.counts_per_unit + 1e-15


def test_scaling_refuses_overflow_naming_the_axis(axes):
    slider = axes["slider1"]
    limit = (2**31) / slider.counts_per_unit  # about 7.9 km of belt
    with pytest.raises(ValueError, match="slider1.*overflow"):
        codecs.position_to_counts(slider, limit + 1.0)
    with pytest.raises(ValueError, match="joint4.*overflow"):
        codecs.velocity_to_counts(axes["joint4"], -1e9)
    with pytest.raises(ValueError, match="joint2.*not finite"):
        codecs.position_to_counts(axes["joint2"], math.nan)


def test_torque_scaling(axes):
    joint = axes["joint1"]  # rated 0.64 N m
    assert codecs.per_mille_to_torque(joint, 500) == pytest.approx(0.32)
    assert codecs.per_mille_to_torque(joint, -1000, factor=10.0) == pytest.approx(-6.4)
    for per_mille in (500, -1000, 0, 1):  # the drive's inverse, by hand
        assert (
            drive_torque_to_per_mille(joint, codecs.per_mille_to_torque(joint, per_mille))
            == per_mille
        )


# ---------------------------------------------------------------- cycle statistics (stats.py)
# Here, beside the frame codecs, because the brief allows no test_bridge_stats.py yet.
from services.motor_bridge.core.stats import CycleStats  # noqa: E402
from services.motor_bridge.protocol import busload  # noqa: E402

PERIOD = 0.002


def run(stats, periods, start=100.0, frames=()):
    t = start
    for k, p in enumerate(periods):
        stats.record(t)
        for data_bytes, n, every in frames:
            if k % every == 0:
                stats.count_frame(data_bytes, n)
        t += p
    return t


def test_stats_of_a_perfect_cycle():
    stats = CycleStats(rate_hz=500.0, window_s=1.0, bitrate=1_000_000)
    run(stats, [PERIOD] * 3000)
    r = stats.report()
    assert r.cycles in (500, 501)  # 1 s of cycles, boundary up to rounding
    assert r.rate_hz == pytest.approx(500.0)
    assert r.period_p50_us == pytest.approx(2000.0) and r.period_max_us == pytest.approx(2000.0)
    assert r.jitter_p99_us < 1e-3 and r.overruns == 0


def test_stats_percentiles_jitter_and_max():
    stats = CycleStats(rate_hz=500.0, window_s=10.0, bitrate=1_000_000)
    periods = [PERIOD] * 979 + [0.003] * 20  # 999 periods, 2 % of them 1 ms late
    run(stats, periods + [PERIOD])
    r = stats.report()
    assert r.cycles == 1000
    assert r.period_p50_us == pytest.approx(2000.0)
    assert r.period_p99_us == pytest.approx(3000.0)
    assert r.period_max_us == pytest.approx(3000.0)
    assert r.jitter_p99_us == pytest.approx(1000.0)
    assert r.rate_hz == pytest.approx(999 / (979 * PERIOD + 20 * 0.003))


def test_stats_window_slides_and_counts_overruns():
    stats = CycleStats(rate_hz=500.0, window_s=1.0, bitrate=1_000_000)
    t = run(stats, [PERIOD] * 1000)  # 2 s at 500 Hz
    stats.record(t, overrun=True)
    stats.mark_overrun()  # counted once
    t = run(stats, [0.004] * 300, start=t + 0.004)  # then 1.2 s at 250 Hz
    stats.record(t, overrun=True)
    stats.record(t + 0.004, overrun=True)
    r = stats.report()
    assert r.rate_hz == pytest.approx(250.0)
    assert r.period_max_us == pytest.approx(4000.0)
    assert r.overruns == 2 and r.overruns_total == 3


def test_stats_bus_load_matches_the_configured_arithmetic():
    """Counting what one cycle puts on the bus (6 RPDOs, 6 TPDO1s, SYNC, six drives' heartbeats
    every heartbeat_producer_ms and the bridge's own every master_heartbeat_ms) gives the load
    busload computes for the configuration."""
    config = load_bridge_config()
    stats = CycleStats.from_config(config)
    cycles_ms = config.cycle.period_s * 1000
    run(
        stats,
        [PERIOD] * 1500,
        frames=[
            (pdo_layout.RPDO1_BYTES, 6, 1),
            (pdo_layout.TPDO1_BYTES, 6, 1),
            (pdo_layout.SYNC_BYTES, 1, 1),
            (pdo_layout.HEARTBEAT_BYTES, 6, round(config.cycle.heartbeat_producer_ms / cycles_ms)),
            (pdo_layout.HEARTBEAT_BYTES, 1, round(config.cycle.master_heartbeat_ms / cycles_ms)),
        ],
    )
    r = stats.report()
    assert r.bus_load == pytest.approx(busload.bus_load(config).load, rel=1e-3)
    assert r.bits_per_s == pytest.approx(r.bus_load * config.bus.bitrate)


def test_stats_edge_cases():
    stats = CycleStats(rate_hz=500.0, window_s=1.0, bitrate=1_000_000)
    assert stats.report().cycles == 0 and stats.report().rate_hz == 0.0
    with pytest.raises(ValueError, match="no cycle"):
        stats.count_frame(8)
    stats.record(1.0)
    assert stats.report().cycles == 1 and stats.report().rate_hz == 0.0
    with pytest.raises(ValueError, match="increase"):
        stats.record(1.0)
    with pytest.raises(ValueError, match="0..8"):
        stats.count_frame(9)
