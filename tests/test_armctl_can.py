"""`armctl can ...` against the simulated drives on a real python-can bus shared between
processes (a python-can-remote server on 127.0.0.1): the drives run in this process, the tool
in its own, and every exchange is real CANopen frames."""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import threading
import time

import can
import pytest

from hybrid_arm.testing.can import start_can_server
from services.motor_bridge.sim.drives import SimDrives
from services.motor_bridge.sim.variant import PRESETS, DriveVariant
from tests.conftest import ARMCTL, REPO, free_port, stop_process

OTHER_DRIVE = DriveVariant(
    vendor_id=0xACE, product_code=0x402402, revision=0x20003, name="ACE Servo 402"
)
LINE_TIMEOUT_S = 30.0


def can_server():
    return start_can_server()


@pytest.fixture(scope="module")
def channel():
    server, ch = can_server()
    try:
        yield ch
    finally:
        stop_process(server)


@pytest.fixture(scope="module")
def sims(channel):
    """The six simulated drives; joint4 is someone else's drive (its own identity and name)."""
    with SimDrives(
        interface="remote", channel=channel, realtime=True, variants={"joint4": OTHER_DRIVE}
    ) as drives:
        yield drives


def bus_flags(channel: str) -> list[str]:
    return ["--interface", "remote", "--channel", channel]


def armctl_can(channel: str, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    sub = list(args)
    where = 2 if sub[0] == "sdo" else 1  # the bus flags belong to the leaf command
    cmd = [*ARMCTL, "can", *sub[:where], *bus_flags(channel), *sub[where:]]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout)


def armctl_can_here(channel: str, *args: str) -> subprocess.CompletedProcess:
    """The same command line run in this process (the bus is as real; a process start costs
    seconds on a loaded machine). Output captured like a child's."""
    import contextlib
    import io

    from armctl.cli import build_parser, main

    sub = list(args)
    where = 2 if sub[0] == "sdo" else 1
    argv = ["can", *sub[:where], *bus_flags(channel), *sub[where:]]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(build_parser().parse_args(argv))
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())


def local(drive, index: int, sub: int) -> bytes:
    """An object as the drive itself holds it (its SDO server, read in-process)."""
    return drive.node.sdo.upload(index, sub)


class Frames(can.Listener):
    """Every frame on the bus, seen by a connection of the test's own."""

    def __init__(self, channel: str):
        self.frames: list[can.Message] = []
        self.bus = can.Bus(interface="remote", channel=channel)
        self.notifier = can.Notifier(self.bus, [self], timeout=0.1)

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


class Heard(Frames):
    """Frames, with an event once every one of `ids` was heard."""

    def __init__(self, channel: str, ids: set[int]):
        self.wanted, self.ids, self.all = ids, set(), threading.Event()
        super().__init__(channel)

    def on_message_received(self, msg: can.Message) -> None:
        self.ids.add(msg.arbitration_id)
        if self.wanted <= self.ids:
            self.all.set()


def assert_read_only(frames: list[can.Message]) -> None:
    """No NMT, SYNC or RPDO, and every SDO request an upload (or an abort of one)."""
    for msg in frames:
        cob = msg.arbitration_id
        assert cob not in (0x000, 0x080), f"{cob:#x}: NMT or SYNC sent"
        assert not (0x200 <= cob < 0x580 and cob & 0x80 == 0), f"{cob:#x}: an RPDO sent"
        if 0x600 < cob < 0x680:
            assert msg.data[0] & 0xE0 in (0x40, 0x60, 0x80), (
                f"{cob:#x} {msg.data.hex()}: not an upload"
            )


# ------------------------------------------------------------------ scan
def test_scan_finds_the_six_nodes_with_their_identities_and_only_reads(channel, sims):
    frames = Frames(channel)
    try:
        done = armctl_can(channel, "scan", "--json")
    finally:
        frames.close()
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert [n["node"] for n in report["nodes"]] == [d.node_id for d in sims]
    for drive, node in zip(sims, report["nodes"]):
        assert node["device_type"] & 0xFFFF == 402
        for sub, key in enumerate(("vendor_id", "product_code", "revision", "serial"), start=1):
            assert node[key] == int.from_bytes(local(drive, 0x1018, sub), "little"), (
                drive.name,
                key,
            )
        assert node["name"] == local(drive, 0x1008, 0).decode()
    assert (
        report["nodes"][5]["vendor_id"] == 0xACE and report["nodes"][5]["name"] == "ACE Servo 402"
    )
    # 127 ids one after the other with the start-up's 0.5 s SDO timeout would take over a minute
    assert report["probed"] == 127 and report["scan_s"] < 10.0
    assert_read_only(frames.frames)
    assert sum(0x600 < m.arbitration_id < 0x680 for m in frames.frames) >= 127


# ------------------------------------------------------------------ sdo
def test_sdo_write_then_read_round_trips_through_the_drive(channel, sims):
    drive = sims["joint3"]
    before = local(drive, 0x607C, 0)
    try:
        done = armctl_can_here(
            channel, "sdo", "write", "5", "607c", "-12345", "--type", "i32", "--json"
        )
        assert done.returncode == 0, done.stderr
        assert (
            json.loads(done.stdout)["reads_back"]
            == (-12345).to_bytes(4, "little", signed=True).hex()
        )
        # the drive has it
        assert int.from_bytes(local(drive, 0x607C, 0), "little", signed=True) == -12345
        done = armctl_can_here(channel, "sdo", "read", "5", "0x607C:0", "--type", "i32", "--json")
        assert done.returncode == 0, done.stderr
        assert json.loads(done.stdout)["value"] == -12345
    finally:
        drive.node.sdo.download(0x607C, 0, before)
    done = armctl_can_here(channel, "sdo", "read", "6", "1008", "--type", "str")
    assert done.returncode == 0 and "ACE Servo 402" in done.stdout


def test_sdo_refusals_and_silence_exit_1_naming_the_object(channel, sims):
    done = armctl_can_here(channel, "sdo", "read", "3", "7777")
    assert done.returncode == 1 and "0x7777:00" in done.stderr and "0x06020000" in done.stderr
    done = armctl_can_here(channel, "sdo", "write", "3", "1000", "1", "--type", "u32")
    assert done.returncode == 1 and "read only" in done.stderr.lower()
    done = armctl_can_here(channel, "sdo", "read", "42", "1000", "--timeout", "200")
    assert (
        done.returncode == 1
        and "node 42" in done.stderr
        and "no valid answer within 200 ms" in done.stderr
    )


@pytest.mark.parametrize(
    "args, argument",
    [
        (["sdo", "read", "0", "1000"], "NODE"),
        (["sdo", "read", "128", "1000"], "NODE"),
        (["sdo", "read", "three", "1000"], "NODE"),
        (["sdo", "read", "3", "60zz"], "INDEX[:SUB]"),
        (["sdo", "read", "3", "12345"], "INDEX[:SUB]"),
        (["sdo", "read", "3", "1018:100"], "INDEX[:SUB]"),
        (["sdo", "write", "3", "1017", "256", "--type", "u8"], "VALUE"),
        (["sdo", "write", "3", "1017", "-1", "--type", "u16"], "VALUE"),
        (["sdo", "write", "3", "1017", "abc", "--type", "i16"], "VALUE"),
        (["sdo", "write", "3", "1017", "0g", "--type", "hex"], "VALUE"),
        (["sdo", "read", "3", "1000", "--timeout", "0"], "--timeout"),
        (["scan", "--nodes", "0-5"], "--nodes"),
        (["monitor", "--duration", "-1"], "--duration"),
        (["record", "out.txt"], "FILE"),
        (["record", "out.asc", "--count", "0"], "--count"),
        (["check", "--axes", "elbow"], "--axes"),
    ],
)
def test_bad_input_is_one_line_naming_the_argument_exit_2(args, argument, capsys):
    from armctl.cli import build_parser, main

    where = 2 if args[0] == "sdo" else 1  # never reaches a bus: checked before one is opened
    argv = [
        "can",
        *args[:where],
        "--interface",
        "remote",
        "--channel",
        "127.0.0.1:9",
        *args[where:],
    ]
    assert main(build_parser().parse_args(argv)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f": {argument}: " in err, err


def test_bad_input_from_the_shell_has_no_traceback(channel):
    done = armctl_can(channel, "sdo", "write", "3", "1017", "70000", "--type", "u16")
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [
        "armctl can sdo write: VALUE: 70000 does not fit u16 (0..65535)"
    ]


def test_a_bus_that_cannot_be_opened_is_one_line_exit_2(capsys):
    from armctl.cli import build_parser, main

    # a port nothing listens on
    argv = [
        "can",
        "scan",
        "--interface",
        "remote",
        "--channel",
        f"127.0.0.1:{free_port()}",
    ]
    assert main(build_parser().parse_args(argv)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot open the CAN bus remote/" in err, err


# ------------------------------------------------------------------ record
@pytest.fixture(scope="module")
def quiet_channel():
    """A bus of its own: only the frames the test sends."""
    server, ch = can_server()
    try:
        yield ch
    finally:
        stop_process(server)


class Stream:
    """Lines of one of a child's pipes, readable with a timeout."""

    def __init__(self, pipe):
        self.q: queue.Queue = queue.Queue()
        self.lines: list[str] = []
        threading.Thread(target=self._pump, args=(pipe,), daemon=True).start()

    def _pump(self, pipe) -> None:
        for line in pipe:
            self.q.put(line)
        self.q.put(None)

    def next(self, timeout_s: float = LINE_TIMEOUT_S) -> str | None:
        line = self.q.get(timeout=timeout_s)
        if line is not None:
            self.lines.append(line)
        return line

    def until(self, predicate, what: str, timeout_s: float = LINE_TIMEOUT_S) -> str:
        deadline = time.monotonic() + timeout_s
        while True:
            line = self.next(max(0.1, deadline - time.monotonic()))
            if line is None:
                raise AssertionError(f"stream ended before {what}; got {self.lines}")
            if predicate(line):
                return line


def spawn_can(channel: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*ARMCTL, "can", args[0], *bus_flags(channel), *args[1:]],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**__import__("os").environ, "PYTHONUNBUFFERED": "1"},
    )


def sent_frames() -> list[can.Message]:
    out = [
        can.Message(arbitration_id=0x700 + n, data=[0x7F], is_extended_id=False)
        for n in range(1, 4)
    ]
    out += [
        can.Message(arbitration_id=0x183, data=bytes(range(i, i + 8)), is_extended_id=False)
        for i in range(20)
    ]
    out += [
        can.Message(arbitration_id=0x1ABCDE0 + i, data=bytes([i] * (i % 9)), is_extended_id=True)
        for i in range(9)
    ]
    out.append(
        can.Message(
            arbitration_id=0x83, data=bytes.fromhex("1023 05 0000000000"), is_extended_id=False
        )
    )
    return out


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
def test_record_writes_a_file_python_can_reads_back(quiet_channel, tmp_path, suffix):
    path = tmp_path / f"bus{suffix}"
    frames = sent_frames()
    proc = spawn_can(
        quiet_channel,
        "record",
        str(path),
        "--count",
        str(len(frames)),
        "--duration",
        "60",
        "--json",
    )
    try:
        Stream(proc.stderr).until(
            lambda line: line.startswith("recording"), "the recorder to listen"
        )
        with can.Bus(interface="remote", channel=quiet_channel) as bus:
            for msg in frames:
                bus.send(msg)
        out, _ = proc.communicate(timeout=LINE_TIMEOUT_S)  # it stops by itself after --count frames
    finally:
        stop_process(proc)
    assert proc.returncode == 0
    assert json.loads(out)["frames"] == len(frames)
    reader = can.BLFReader(str(path)) if suffix == ".blf" else can.LogReader(str(path))
    back = list(reader)
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in back] == [
        (m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in frames
    ]
    stamps = [m.timestamp for m in back]
    assert stamps == sorted(stamps)


# ------------------------------------------------------------------ check
def test_check_reports_ok_on_the_simulated_drives_and_only_reads(channel, sims):
    frames = Frames(channel)
    try:
        done = armctl_can(channel, "check", "--json")
    finally:
        frames.close()
    assert done.returncode == 0, done.stdout + done.stderr
    result = json.loads(done.stdout)
    assert result["blockers"] == 0 and result["other_nodes"] == []
    assert [a["axis"] for a in result["axes"]] == [d.name for d in sims]
    for axis in result["axes"]:
        levels = {f["object"]: f["level"] for f in axis["findings"]}
        assert (
            axis["ok"]
            and levels["0x1000"] == "ok"
            and levels["0x1018"] == "ok"
            and levels["0x6502"] == "ok"
        )
        assert "block" not in levels.values()
    assert_read_only(frames.frames)
    assert all(d.nmt_state == "PRE-OPERATIONAL" for d in sims)


def test_check_names_the_blockers_of_a_misconfigured_bridge(channel, sims, tmp_path):
    cfg = tmp_path / "bridge.toml"
    # joint4's identity is not this drive's
    cfg.write_text(
        "[axes.joint1]\nnode_id = 42\n"  # nothing answers there
        "[axes.joint4.identity]\nvendor_id = 0x5E1\nproduct_code = 0x402\n"
    )
    done = armctl_can_here(
        channel, "check", "--bridge-config", str(cfg), "--json", "--timeout", "200"
    )
    assert done.returncode == 1, done.stdout + done.stderr
    result = json.loads(done.stdout)
    axes = {a["axis"]: a for a in result["axes"]}
    assert result["blockers"] == 2 and result["other_nodes"] == [3]
    assert [a for a, r in axes.items() if not r["ok"]] == ["joint1", "joint4"]
    (j1,) = [f for f in axes["joint1"]["findings"] if f["level"] == "block"]
    assert j1["object"] == "0x1000" and "node 42 answers nothing" in j1["message"]
    (j4,) = [f for f in axes["joint4"]["findings"] if f["level"] == "block"]
    assert (
        j4["object"] == "0x1018"
        and "vendor 0xACE, expected 0x5E1" in j4["message"]
        and "product 0x402402, expected 0x402" in j4["message"]
    )
    human = armctl_can_here(
        channel, "check", "--bridge-config", str(cfg), "--axes", "joint4", "--timeout", "200"
    )
    assert (
        human.returncode == 1
        and "joint4 (node 6): BLOCKED" in human.stdout
        and "identity differs" in human.stdout
    )


def test_check_refuses_a_bad_bridge_config_naming_the_field(channel, tmp_path):
    cfg = tmp_path / "bridge.toml"
    cfg.write_text('[axes.joint2.identity]\nvendor_id = "acme"\n')
    done = armctl_can_here(channel, "check", "--bridge-config", str(cfg))
    assert done.returncode == 2 and "axes.joint2.identity.vendor_id" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_check_reads_the_units_of_a_drive_configured_unlike_ours(quiet_channel, tmp_path):
    """A drive speaking 0.001 deg by its factor group: blocked while bridge.toml says counts,
    ready once the axis names the drive's units (as the bridge's start-up decides)."""
    ace = DriveVariant(**PRESETS["ace"])
    with SimDrives(
        interface="remote", channel=quiet_channel, names=("joint1",), variants={"joint1": ace}
    ):
        done = armctl_can_here(quiet_channel, "check", "--axes", "joint1", "--json")
        assert done.returncode == 1, done.stdout + done.stderr
        (axis,) = json.loads(done.stdout)["axes"]
        blocks = {f["object"]: f["message"] for f in axis["findings"] if f["level"] == "block"}
        assert set(blocks) == {"0x60A8", "0x60A9"}
        assert "axes.joint1.position_unit is 'counts'" in blocks["0x60A8"]
        cfg = tmp_path / "bridge.toml"
        cfg.write_text('[axes.joint1]\nposition_unit = "0.001deg"\nvelocity_unit = "0.001deg/s"\n')
        done = armctl_can_here(
            quiet_channel, "check", "--axes", "joint1", "--bridge-config", str(cfg), "--json"
        )
        assert done.returncode == 0, done.stdout + done.stderr
        (axis,) = json.loads(done.stdout)["axes"]
        assert axis["ok"] and {f["object"]: f["level"] for f in axis["findings"]}["0x60A8"] == "ok"


# ------------------------------------------------------------------ monitor (last: it faults a
# drive)
def test_monitor_shows_heartbeats_and_an_injected_emcy_live(channel, sims):
    from armctl.can_bus import Master

    heartbeat = lambda ms: ms.to_bytes(2, "little")  # noqa: E731  0x1017, u16
    with Master(can.Bus(interface="remote", channel=channel), 1.0) as master:
        heard = Heard(channel, {0x703, 0x704})
        try:
            for node in (3, 4):  # heartbeats are off at power-up
                master.download(node, 0x1017, 0, heartbeat(50))
            assert heard.all.wait(LINE_TIMEOUT_S), (
                f"the drives produce no heartbeat; heard {heard.ids}"
            )
        finally:
            heard.close()
        proc = spawn_can(channel, "monitor", "--json", "--nodes", "1-6")
        try:
            out = Stream(proc.stdout)
            for node in (3, 4):
                seen = json.loads(out.until(event("heartbeat", node), f"node {node}'s heartbeat"))
                assert seen["state"] == "PRE-OPERATIONAL"
            sims["joint1"].inject_emcy(0x2310)  # the simulator's fault injection
            emcy = json.loads(out.until(event("emcy", 3), "the EMCY"))
            assert (
                emcy["code"] == 0x2310
                and emcy["text"] == "continuous over-current"
                and emcy["class"] == "error"
            )
            assert {"generic", "current"} <= set(emcy["register_bits"])
            proc.send_signal(signal.SIGINT)  # Ctrl-C: the summary still comes
            summary = json.loads(
                out.until(lambda line: json.loads(line)["event"] == "summary", "the summary")
            )
            assert proc.wait(timeout=LINE_TIMEOUT_S) == 0
        finally:
            stop_process(proc)
            for node in (3, 4):
                master.download(node, 0x1017, 0, heartbeat(0))
    nodes = {n["node"]: n for n in summary["nodes"]}
    assert (
        set(nodes) == {3, 4} and nodes[3]["emcys"] >= 1 and nodes[3]["last_emcy"]["code"] == 0x2310
    )
    assert nodes[4]["emcys"] == 0, summary  # the live events above showed the NMT states
    # 50 ms written; a loaded host only stretches it. A second process on the python-can-remote bus
    # now and then hears only the first heartbeat (docs/can_bringup.md): then no period is shown,
    # never a wrong one (BusWatch's period itself is tested on its own, in process).
    assert nodes[3]["period_ms"] is None or 25 < nodes[3]["period_ms"] < 100, nodes[3]


def test_monitor_core_reports_a_silent_node_once_and_its_reboot():
    """BusWatch, the monitor's pure core, on real frames with chosen reception times."""
    from armctl.can_monitor import BusWatch

    watch = BusWatch(frozenset({4}))
    hb = lambda state: can.Message(arbitration_id=0x704, data=[state], is_extended_id=False)  # noqa: E731
    events = [e for i in range(10) for e in watch.frame(hb(0x7F), i * 0.05)]
    assert [e["event"] for e in events] == ["heartbeat"]
    assert watch.silence(0.70) == []  # 0.25 s late: under the 0.3 s floor
    (lost,) = watch.silence(0.80)
    assert lost["event"] == "heartbeat_lost" and lost["silent_s"] == pytest.approx(0.35)
    assert watch.silence(0.90) == []  # once
    assert [e["event"] for e in watch.frame(hb(0x00), 1.0)] == ["bootup"]
    (back,) = watch.frame(hb(0x7F), 1.05)
    assert back["state"] == "PRE-OPERATIONAL"
    # not watched
    assert watch.frame(can.Message(arbitration_id=0x705, data=[5], is_extended_id=False), 1.1) == []
    (nmt,) = watch.frame(can.Message(arbitration_id=0, data=[0x01, 0], is_extended_id=False), 1.2)
    assert nmt["command"] == "start" and nmt["node"] == "all"
    warned = BusWatch(frozenset({4}), warning_codes=frozenset({0x8120}))
    emcy = lambda code: can.Message(
        arbitration_id=0x84,
        data=code.to_bytes(2, "little") + bytes([0x11, 0, 0, 0, 0, 0]),  # noqa: E731
        is_extended_id=False,
    )
    assert [e["class"] for c in (0x8120, 0x8611, 0) for e in warned.frame(emcy(c), 2.0)] == [
        "warning",
        "error",
        "reset",
    ]
    assert warned.seen[4].last_emcy["text"] == "error reset or no error"


def event(kind: str, node: int):
    def match(line: str) -> bool:
        e = json.loads(line)
        return e["event"] == kind and e.get("node") == node

    return match


def test_the_monitors_heartbeat_period_from_frames_in_process():
    """BusWatch alone: heartbeats every 50 ms give a 50 ms period, a boot-up starts it again."""
    from armctl.can_monitor import BusWatch

    watch = BusWatch(frozenset({3}))
    frame = lambda state: can.Message(arbitration_id=0x703, data=[state], is_extended_id=False)  # noqa: E731
    for k in range(5):
        watch.frame(frame(0x7F), 10.0 + 0.05 * k)
    assert watch.seen[3].period_s == pytest.approx(0.05)
    watch.frame(frame(0x00), 11.0)  # boot-up
    assert watch.seen[3].period_s is None
