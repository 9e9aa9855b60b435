"""The recorder end to end: a standalone recorder on the simulated 500 Hz stack (`armctl up
--sim`), and on a bare router for drops and configuration errors. Real MCAP files throughout."""

from __future__ import annotations

import json
import re
import signal
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from armctl.client import query
from common.keys import Keys
from common.mcaplog import (
    MESSAGE_ENCODING,
    ReadResult,
    is_complete,
    read_log,
    read_metadata,
    read_schemas,
    recover,
)
from common.messages import ENCODING, Fault, JointCommand, JointState, MotionStatus, RecorderStats
from common.schemas import json_schema, schema_for
from common.session import session_config
from hybrid_arm import testing
from hybrid_arm.testing import Topic, Watcher
from services.recorder.counter import MessageCounter
from tests.conftest import armctl_stack, start_module, stop_process, wait_alive
from tests.test_trajectory_service import A, pose_joints  # the paper's point A, tool along +y

KEYS = Keys("arm")
MAX_KILL_LOSS_S = 0.1  # the bound; the recorder flushes every 50 ms by default
# A chunk is 50 ms of messages: a lost chunk would be 25 missing joint states in a row.
MAX_GAP_CYCLES = 10


class Stats(Watcher):
    """arm/recorder/stats as they come; `wait`'s predicate gets the list of them."""

    def __init__(self, session: zenoh.Session, keys: Keys = KEYS):
        self.key = keys.recorder_stats
        super().__init__(session, Topic(self.key, RecorderStats.from_bytes, keep=None))

    @property
    def items(self) -> list[RecorderStats]:
        return self.history(self.key)

    def wait(self, predicate, timeout_s: float, what: str):
        return super().wait(lambda w: predicate(w.items), timeout_s, what)


@pytest.fixture(scope="module")
def stack():
    with armctl_stack() as (ep, proc, lines):
        session = zenoh.open(session_config(connect=[ep], mode="client"))
        yield ep, session
        session.close()


STARTED: list = []  # every recorder a test started; the autouse fixture stops what is left


@pytest.fixture(autouse=True)
def stop_recorders():
    yield
    while STARTED:
        stop_process(STARTED.pop())


def start_recorder(
    ep: str, session, out: Path, tmp_path: Path, config: str = "", root: str = "arm"
):
    cfg = tmp_path / "recorder.toml"
    cfg.write_text(config)
    log = tmp_path / "recorder.log"
    proc = start_module(
        "services.recorder",
        ep,
        "--root",
        root,
        "--out",
        str(out),
        "--recorder-config",
        str(cfg),
        log_path=log,
    )
    STARTED.append(proc)
    wait_alive(session, Keys(root).alive("recorder"), proc=proc)
    return proc, log


def cycles(path: Path, topic="arm/state/joints", field="cycle") -> np.ndarray:
    return np.array([msgpack.unpackb(m.data)[field] for m in read_log(path, [topic])])


def gaps(seq: np.ndarray) -> int:
    d = np.diff(seq)
    return int(np.sum(d[d > 1] - 1))


def longest_gap(seq: np.ndarray) -> int:
    return int(max(np.max(np.diff(seq)) - 1, 0)) if len(seq) > 1 else 0


def test_every_message_is_accounted_for_and_sigterm_finishes_the_file(stack, tmp_path):
    ep, session = stack
    stats = Stats(session)
    proc, log = start_recorder(ep, session, tmp_path / "logs", tmp_path)
    # Setpoints as well as states: a joint move through the supervisor.
    # (through a reset when the stack came up in FAULT, e.g. a drive's EMCY latched at start-up)
    testing.recover(session, KEYS, reset=False)
    reply = query(
        session,
        KEYS.motion_goal,
        {"type": "joint", "joints": pose_joints(A).tolist(), "speed_scale": 0.5},
        10.0,
    )
    assert reply["goal_id"]
    done = threading.Event()
    status_sub = session.declare_subscriber(
        KEYS.motion_status,
        lambda s: (
            done.set()
            if MotionStatus.from_bytes(s.payload.to_bytes()).state
            in ("succeeded", "aborted", "cancelled")
            else None
        ),
    )
    assert done.wait(20), "the joint move did not end"
    status_sub.undeclare()
    stats.wait(lambda s: any(x.messages > 2000 for x in s), 10, "two seconds or more recorded")
    assert stop_process(proc) == 0
    files = list((tmp_path / "logs").glob("*.mcap"))
    assert len(files) == 1 and is_complete(files[0])
    path = files[0]
    total = sum(1 for _ in read_log(path))
    states, setpoints = cycles(path), cycles(path, "arm/cmd/joints", "seq")
    assert len(states) > 500 and len(setpoints) > 100
    recorded, missing = map(
        int, re.search(r"recorded (\d+) messages \((\d+) missing\)", log.read_text()).groups()
    )
    # Everything received is in the file, and every gap in cycle and seq was counted.
    assert recorded == total and missing == gaps(states) + gaps(setpoints)
    # (How many were lost upstream, between the publishers and the router, depends on the load:
    # none in quiet runs; bench/recorder.py measures it against an independent subscriber.)
    # One channel per key, msgpack, the message type's JSON Schema; metadata for the log's reader.
    schemas = read_schemas(path)
    assert schemas["arm/state/joints"]["schema_name"] == "JointState"
    assert schemas["arm/state/joints"]["schema"] == json_schema(JointState)
    assert schemas["arm/cmd/joints"]["schema"] == schema_for("JointCommand")
    assert all(s["message_encoding"] == MESSAGE_ENCODING for s in schemas.values())
    assert schemas["arm/alive/motor_bridge"]["schema_name"] == "AliveEvent"
    meta = read_metadata(path)
    assert (
        meta["recorder"]["root"] == "arm"
        and meta["recorder"]["host"]
        and meta["recorder"]["version"]
    )
    assert "joints" in json.loads(meta["arm_model"]["config_json"])


def test_a_killed_recorder_loses_at_most_one_flush_period_and_recover_completes_the_file(
    stack, tmp_path
):
    ep, session = stack
    stats = Stats(session)
    proc, _ = start_recorder(ep, session, tmp_path / "logs", tmp_path)  # the default flush period
    stats.wait(lambda s: any(x.messages > 1000 for x in s), 15, "a second or more recorded")
    killed_ns = time.time_ns()
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    path = next((tmp_path / "logs").glob("*.mcap"))
    assert not is_complete(path)
    result = ReadResult()
    received = [m.log_time_ns for m in read_log(path, ["arm/state/joints"], result=result)]
    assert not result.complete
    lost_s = (killed_ns - max(received)) / 1e9
    assert lost_s <= MAX_KILL_LOSS_S, f"{lost_s * 1000:.0f} ms lost"
    states = cycles(path)
    assert (
        len(states) > 500 and longest_gap(states) <= MAX_GAP_CYCLES
    )  # no chunk missing before the cut
    fixed = tmp_path / "fixed.mcap"
    summary = recover(path, fixed)
    assert is_complete(fixed) and summary.channels["arm/state/joints"].count == len(states)
    assert read_metadata(fixed) == read_metadata(path)


@pytest.mark.parametrize(
    "config",
    ["[rotate]\nmax_size_mb = 0.03\n", "[rotate]\nmax_duration_s = 0.7\n"],
    ids=["size", "duration"],
)
def test_rotation_makes_complete_files_with_nothing_lost_between_them(stack, tmp_path, config):
    ep, session = stack
    stats = Stats(session)
    proc, _ = start_recorder(ep, session, tmp_path / "logs", tmp_path, config)
    stats.wait(lambda s: len({x.path for x in s if x.path}) >= 3, 20, "a third file")
    assert stop_process(proc) == 0
    files = sorted(
        (tmp_path / "logs").glob("*.mcap"), key=lambda p: int(read_metadata(p)["recorder"]["part"])
    )
    assert len(files) >= 3 and all(is_complete(f) for f in files)
    parts = [cycles(f) for f in files]
    assert all(len(p) for p in parts)
    joined = np.concatenate(parts)
    assert (
        np.all(np.diff(joined) > 0) and longest_gap(joined) <= MAX_GAP_CYCLES
    )  # none lost between files
    if "size" in config:  # each full file stopped soon after reaching the size (one flush's worth)
        assert all(f.stat().st_size < 0.03e6 * 2 for f in files[:-1])


def test_gaps_in_seq_are_reported_as_a_warning_fault(router, client, tmp_path):
    keys = Keys("drops/arm")
    faults, got = [], threading.Event()

    def on_fault(sample):
        fault = Fault.from_bytes(sample.payload.to_bytes())
        if fault.code == "recorder_drops":
            faults.append(fault)
            got.set()

    sub = client.declare_subscriber(keys.fault, on_fault)
    proc, _ = start_recorder(
        router, client, tmp_path / "logs", tmp_path, "[report]\nperiod_s = 0.2\n", root=keys.root
    )
    pub = client.declare_publisher(keys.cmd_joints, encoding=ENCODING)
    try:
        for seq in (1, 2, 3, 7, 8, 9):  # 4, 5 and 6 never sent
            pub.put(
                JointCommand(
                    stamp_ns=time.time_ns(), seq=seq, position=[0] * 6, velocity=[0] * 6
                ).to_bytes()
            )
        assert got.wait(10), "no recorder_drops fault"
        assert faults[0].severity == "warning" and "3 messages missing" in faults[0].message
    finally:
        pub.undeclare()
        sub.undeclare()
        stop_process(proc)
    path = next((tmp_path / "logs").glob("*.mcap"))
    assert list(cycles(path, keys.cmd_joints, "seq")) == [1, 2, 3, 7, 8, 9]


def test_counter_counts_gaps_and_takes_a_restart_for_what_it_is():
    counter = MessageCounter()
    assert [counter.observe("s", q) for q in (5, 6, 9, 10)] == [0, 0, 2, 0]
    assert (
        counter.observe("s", 1) == 0 and counter.channels["s"].restarts == 1
    )  # a restarted publisher
    assert counter.observe("other") == 0
    assert (counter.received, counter.dropped) == (6, 2)


@pytest.mark.parametrize(
    "config, field",
    [
        ("[flush]\nperiod_s = 0\n", "flush.period_s"),
        ("[rotate]\nmax_size_mb = 'big'\n", "rotate.max_size_mb"),
        ("[output]\ndir = ''\n", "output.dir"),
    ],
)
def test_bad_configuration_is_refused_naming_the_field(router, tmp_path, config, field):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(config)
    log = tmp_path / "recorder.log"
    proc = start_module("services.recorder", router, "--recorder-config", str(cfg), log_path=log)
    assert proc.wait(30) == 2 and field in log.read_text()


def test_an_unwritable_output_directory_is_refused_naming_it(router, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    log = tmp_path / "recorder.log"
    proc = start_module("services.recorder", router, "--out", str(blocker / "logs"), log_path=log)
    assert proc.wait(30) == 2 and "--out" in log.read_text()
