"""The recorder against hostile input and a failing disk (issues 19 items 8 and 16, 14 item 1):
stamps and counters that do not fit MCAP's fields, sequence jumps, a writer that cannot write,
an output directory it cannot write to, and `armctl health recorder` that checks it is writing.

Real processes on the shared loopback router, real files; each test on its own root."""

from __future__ import annotations

import ctypes
import os
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import pytest
import zenoh

from common.keys import Keys
from common.mcaplog import LogWriter, is_complete, read_log
from common.messages import ENCODING, Fault, RecorderStats
from services.recorder.counter import MessageCounter
from tests.conftest import REPO, run_armctl, stop_process, wait_alive

WAIT_S = 20.0
STARTED: list[subprocess.Popen] = []


@pytest.fixture(autouse=True)
def stop_recorders():
    yield
    while STARTED:
        stop_process(STARTED.pop())


class Collector:
    """Samples of one key as they come, decoded, with a condition to wait on."""

    def __init__(self, session: zenoh.Session, key: str, decode):
        self.cond, self.items, self.decode = threading.Condition(), [], decode
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample):
        with self.cond:
            self.items.append(self.decode(sample.payload.to_bytes()))
            self.cond.notify_all()

    def wait(self, predicate, what: str, timeout_s: float = WAIT_S):
        with self.cond:
            assert self.cond.wait_for(lambda: predicate(self.items), timeout_s), (
                f"timed out waiting for {what}"
            )
            return list(self.items)

    def close(self):
        self.sub.undeclare()


def recorder(ep: str, root: str, out: Path, tmp_path: Path, config: str = "", preexec=None):
    cfg = tmp_path / "recorder.toml"
    cfg.write_text(config)
    log = tmp_path / "recorder.log"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.recorder",
            "--connect",
            ep,
            "--root",
            root,
            "--out",
            str(out),
            "--recorder-config",
            str(cfg),
        ],
        cwd=REPO,
        stdout=open(log, "wb"),
        stderr=subprocess.STDOUT,
        preexec_fn=preexec,
    )
    STARTED.append(proc)
    return proc, log


def joint_state(stamp_ns, cycle, **extra):
    return msgpack.packb(
        {
            "stamp_ns": stamp_ns,
            "cycle": cycle,
            "position": [0.0] * 6,
            "velocity": [0.0] * 6,
            "effort": [0.0] * 6,
            "drive_state": ["OPERATION ENABLED"] * 6,
            **extra,
        }
    )


def setpoint(stamp_ns, seq):
    return msgpack.packb(
        {"stamp_ns": stamp_ns, "seq": seq, "position": [0.0] * 6, "velocity": [0.0] * 6}
    )


def test_stamps_and_counters_that_do_not_fit_mcap_fields_are_recorded_and_the_writer_lives_on(
    router, client, tmp_path
):
    keys = Keys("h19rec/arm")
    stats = Collector(client, keys.recorder_stats, RecorderStats.from_bytes)
    proc, log = recorder(
        router, keys.root, tmp_path / "logs", tmp_path, "[report]\nperiod_s = 0.2\n"
    )
    wait_alive(client, keys.alive("recorder"), proc=proc)
    hostile = [
        (keys.state_joints, joint_state(-(2**63), 5)),
        (keys.state_joints, joint_state(time.time_ns(), 2**40)),
        (keys.state_joints, joint_state(1.5, -7)),
        (keys.cmd_joints, setpoint(-1, 1)),
        (keys.cmd_joints, setpoint(time.time_ns(), 2**32)),
        (keys.cmd_joints, setpoint(2**64 - 1, 2**63 - 1)),
    ]
    for key, payload in hostile:
        client.put(key, payload, encoding=ENCODING)
    marker = setpoint(time.time_ns(), 3)  # back to 3: a restart, the last of four jumps
    client.put(keys.cmd_joints, marker, encoding=ENCODING)
    # Stats keep coming from a writer that took every message (the dead writer sent none);
    # counters that leapt are jumps, not losses.
    got = stats.wait(lambda s: any(x.jumps >= 4 for x in s), "the writer to take every message")
    stats.close()
    assert got[-1].dropped == 0 and got[-1].jumps == 4, got[-1]
    assert proc.poll() is None, log.read_text()
    assert stop_process(proc) == 0, log.read_text()
    path = next((tmp_path / "logs").glob("*.mcap"))
    assert is_complete(path), log.read_text()
    recorded = [
        (m.topic, m.data)
        for m in read_log(path, [keys.cmd_joints, keys.state_joints], ordered=False)
    ]
    assert sorted(recorded) == sorted(
        hostile + [(keys.cmd_joints, marker)]
    )  # stored exactly as they came
    assert "Traceback" not in log.read_text()


def test_log_writer_keeps_what_does_not_fit_the_record_fields(tmp_path):
    path = tmp_path / "w.mcap"
    writer = LogWriter(path)
    writer.write("t", "X", {}, b"a", 5, publish_time_ns=-1, sequence=-3)
    writer.write("t", "X", {}, b"b", 6, publish_time_ns=2**64, sequence=2**32 + 7)
    writer.close()
    msgs = list(read_log(path))
    assert [(m.data, m.publish_time_ns, m.sequence) for m in msgs] == [(b"a", 5, 0), (b"b", 6, 7)]


def test_a_sequence_jump_is_a_jump_not_millions_of_losses():
    counter = MessageCounter()
    second = 1_000_000_000
    for i, seq in enumerate((5, 6, 7)):
        counter.observe("s", seq, i * 2_000_000)
    assert counter.observe("s", 4_294_967_000, 3 * 2_000_000) == 0  # 2^32 jump after 2 ms
    ch = counter.channels["s"]
    assert (ch.dropped, ch.jumps) == (0, 1)
    assert (
        counter.observe("s", 4_294_967_003, 3 * 2_000_000 + 6_000_000) == 2
    )  # losses after the jump count
    assert counter.observe("s", 9, 10 * second) == 0 and ch.restarts == 1  # backwards: a restart
    # A real outage: 10 s of silence and 4,000 setpoints missing are losses, not a jump.
    assert counter.observe("s", 4_010, 20 * second) == 4_000
    assert counter.dropped == 4_002


def test_a_sequence_jump_on_the_wire_raises_no_loss_fault(router, client, tmp_path):
    keys = Keys("h19jump/arm")
    faults = Collector(client, keys.fault, Fault.from_bytes)
    stats = Collector(client, keys.recorder_stats, RecorderStats.from_bytes)
    proc, log = recorder(
        router, keys.root, tmp_path / "logs", tmp_path, "[report]\nperiod_s = 0.2\n"
    )
    wait_alive(client, keys.alive("recorder"), proc=proc)
    for seq in (1, 2, 3, 4_294_960_427, 4_294_960_428, 1, 2):
        client.put(keys.cmd_joints, setpoint(time.time_ns(), seq), encoding=ENCODING)
    got = stats.wait(lambda s: any(x.jumps >= 2 for x in s), "the jump up and the restart")
    assert got[-1].dropped == 0 and got[-1].jumps == 2, got[-1]  # up by 2^32, back to 1
    assert stop_process(proc) == 0
    assert "(0 missing)" in log.read_text(), log.read_text()
    assert not [f for f in faults.items if f.code == "recorder_drops"], faults.items
    faults.close()
    stats.close()


def _drop_dac_override():
    """preexec: root without CAP_DAC_OVERRIDE/READ_SEARCH obeys permission bits, like the
    container's uid 1000 (the test machines run as root)."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (1, 2):  # CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH
        if libc.prctl(24, cap, 0, 0, 0) != 0:  # PR_CAPBSET_DROP
            raise OSError(ctypes.get_errno(), "PR_CAPBSET_DROP")


def test_an_existing_but_unwritable_output_directory_fails_at_start_with_exit_2(
    router, client, tmp_path
):
    out = tmp_path / "logs"
    out.mkdir()
    out.chmod(0o555)
    try:
        proc, log = recorder(
            router,
            "h19ro/arm",
            out,
            tmp_path,
            preexec=_drop_dac_override if os.geteuid() == 0 else None,
        )
        assert proc.wait(30) == 2, log.read_text()
        text = log.read_text()
        assert "--out" in text and str(out) in text and "Traceback" not in text
    finally:
        out.chmod(0o755)
    assert not list(out.iterdir())


def _small_file_limit():
    resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))  # writes past it fail: EFBIG


def test_a_writer_that_fails_is_fatal_fault_token_dropped_non_zero_exit(router, client, tmp_path):
    keys = Keys("h19fail/arm")
    faults = Collector(client, keys.fault, Fault.from_bytes)
    proc, log = recorder(router, keys.root, tmp_path / "logs", tmp_path, preexec=_small_file_limit)
    wait_alive(client, keys.alive("recorder"), proc=proc)
    gone = threading.Event()
    token_sub = client.liveliness().declare_subscriber(
        keys.alive("recorder"), lambda s: gone.set() if s.kind == zenoh.SampleKind.DELETE else None
    )
    pub = client.declare_publisher(keys.state_joints, encoding=ENCODING)
    try:
        for cycle in range(20_000):  # up to 10 MB that zstd cannot shrink: past the limit
            pub.put(joint_state(time.time_ns(), cycle, pad=os.urandom(500)))
            if proc.poll() is not None or gone.is_set():
                break
        assert proc.wait(30) not in (0, None), log.read_text()
        assert gone.wait(5), "the recorder's liveliness token stayed"
        got = faults.wait(
            lambda f: any(x.code == "recorder_failed" for x in f), "a recorder_failed fault", 5
        )
        fault = next(x for x in got if x.code == "recorder_failed")
        assert fault.source == "recorder" and "File too large" in fault.message
    finally:
        pub.undeclare()
        token_sub.undeclare()
        faults.close()


def test_health_checks_the_recorder_is_writing_not_only_alive(router, client, tmp_path):
    keys = Keys("h19health/arm")
    # A token without stats: a process whose writer stalled.
    token = client.liveliness().declare_token(keys.alive("recorder"))
    try:
        stalled = run_armctl(
            "health", "recorder", "--connect", router, "--root", keys.root, "--timeout", "2"
        )
    finally:
        token.undeclare()
    assert stalled.returncode == 1, stalled.stdout + stalled.stderr
    assert "stats" in stalled.stderr
    proc, log = recorder(router, keys.root, tmp_path / "logs", tmp_path)
    wait_alive(client, keys.alive("recorder"), proc=proc)
    healthy = run_armctl(
        "health", "recorder", "--connect", router, "--root", keys.root, "--timeout", "3"
    )
    assert healthy.returncode == 0, healthy.stdout + healthy.stderr + log.read_text()
    assert stop_process(proc) == 0
