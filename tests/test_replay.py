"""armctl replay: the pure core (globs, remap, window, due times, pacing on a fake clock) and the
command as a real process against the shared test router, on real MCAP logs, received by a
real subscriber (each test under its own key root)."""

from __future__ import annotations

import math
import signal
import statistics
import subprocess
import threading
import time

import msgpack
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.mcaplog import LogMessage, LogWriter, read_log
from common.session import session_config
from hybrid_arm.tools.mcap_batch import read_ordered
from hybrid_arm.tools.replay import (
    ALIVE,
    GONE,
    PUT,
    Clock,
    CountingSink,
    OptionError,
    Remapper,
    ReplayOptions,
    ReplayPlan,
    canonical_glob,
    check_key,
    glob_match,
    make_options,
    parse_rate,
    parse_remap,
    restamp,
    run,
)
from hybrid_arm.tools.replay_log import (
    LogFileError,
    LogInfo,
    command_keys,
    inspect_log,
    recorded,
    replay_file,
)
from tests.conftest import ARMCTL, REPO, endpoint, free_port, run_armctl, stop_process

BASE_NS = 1_700_000_000_000_000_000
MS = 1_000_000
JOINTS_PERIOD_NS = 10 * MS  # 100 Hz for 2 s: offsets 0.00 .. 1.99 s
JOINTS_N = 200
MODE_PERIOD_NS = 100 * MS  # 10 Hz: offsets 0.0 .. 1.9 s
MODE_N = 20
# ms, name, alive
ALIVE_EVENTS = (
    (0, "trajectory", True),
    (250, "kinematics", True),
    (1500, "trajectory", False),
)
LOG_SPAN_S = (JOINTS_N - 1) * JOINTS_PERIOD_NS / 1e9

# Tolerances of the timing checks. This is a shared 2-core machine (the test process, the
# router's threads, the replay process and other people's jobs): one message can be tens of ms
# late when the scheduler looks away, so no single gap is checked. A systematic error (a wrong
# rate, drift that accumulates) shows in the overall span and the median gap, which are.
SPAN_REL_TOL = 0.05  # the span first..last arrival vs the log's span / rate: 5 % ...
SPAN_ABS_TOL_S = 0.050  # ... + 50 ms (one late last message, the router's hop)
MEDIAN_REL_TOL = 0.25  # the median inter-arrival gap vs the log's gap / rate: 25 % ...
MEDIAN_ABS_TOL_S = 0.001  # ... + 1 ms (at rate 10 the 100 Hz gap is 1 ms; wake-up jitter ~0.1 ms)
EVENT_ABS_TOL_S = 0.100  # a liveliness change vs the first put: its own path through the router
WAIT_S = 30.0  # every wait on the network (generous: a loaded machine starts Python slowly)


# ---------------------------------------------------------------------------- logs
def log_records(root: str) -> list[tuple[int, str, str, bytes]]:
    """(log_time_ns, key, schema name, payload), sorted: 2 s at 100 Hz, 10 Hz, liveliness."""
    out = []
    for i in range(JOINTS_N):
        t = BASE_NS + i * JOINTS_PERIOD_NS
        out.append(
            (
                t,
                f"{root}/state/joints",
                "JointState",
                msgpack.packb({"stamp_ns": t, "cycle": i, "position": [0.1 * i] * 6}),
            )
        )
    for i in range(MODE_N):
        t = BASE_NS + i * MODE_PERIOD_NS
        out.append(
            (
                t,
                f"{root}/mode",
                "ModeState",
                msgpack.packb(
                    {"stamp_ns": t, "mode": "READY", "since_ns": BASE_NS, "reason": "", "i": i}
                ),
            )
        )
    for ms, name, alive in ALIVE_EVENTS:
        t, key = BASE_NS + ms * MS, f"{root}/alive/{name}"
        out.append(
            (t, key, "AliveEvent", msgpack.packb({"stamp_ns": t, "key": key, "alive": alive}))
        )
    return sorted(out)


def write_log(path, root: str, close: bool = True):
    writer = LogWriter(path, {"recorder": {"root": root}})
    for t, key, schema, data in log_records(root):
        writer.write(key, schema, {"type": "object"}, data, t)
    if close:
        writer.close()
    else:
        writer.flush()  # a killed writer: complete chunks, no summary
    return path


def messages_of(root: str) -> list[LogMessage]:
    return [LogMessage(k, s, t, t, d) for t, k, s, d in log_records(root)]


# ---------------------------------------------------------------------------- the pure core: globs
CHUNKS = st.sampled_from(["a", "b", "ab", "ba", "aab", "@a", "@b"])
PATTERN_CHUNKS = st.sampled_from(["a", "b", "ab", "*", "**", "a$*", "$*b", "a$*b", "$*", "@a"])


@given(st.lists(PATTERN_CHUNKS, min_size=1, max_size=5), st.lists(CHUNKS, min_size=1, max_size=5))
def test_the_topic_filter_keeps_what_a_zenoh_subscriber_on_the_glob_would_receive(pattern, key):
    glob, concrete = "/".join(pattern), "/".join(key)
    kept = ReplayPlan(make_options(topics=[glob]), 0, 1).wanted(concrete)
    assert kept == zenoh.KeyExpr.autocanonize(glob).intersects(zenoh.KeyExpr(concrete))


@given(st.text(alphabet="ab/*$@#?", min_size=1, max_size=12))
def test_a_bad_glob_is_one_line_naming_the_option_and_a_good_one_is_canonical(text):
    try:
        options = make_options(topics=[text])
    except OptionError as exc:
        assert exc.option == "--topics" and repr(text) in str(exc)
        # Zenoh's why, not where in its source
        assert ".rs:" not in str(exc) and "\n" not in str(exc)
        return
    assert options.topics == (str(zenoh.KeyExpr.autocanonize(text)),)
    assert (
        check_key("--topics", text, wildcards=True) == text
        and canonical_glob(text) == options.topics[0]
    )


def test_glob_examples():
    assert glob_match("arm/state/*", "arm/state/joints")
    assert not glob_match("arm/state/*", "arm/state/joints/x")
    assert glob_match("arm/**", "arm") and glob_match("arm/**", "arm/a/b/c")
    assert glob_match("**/joints", "robot7/arm/state/joints")
    assert not glob_match("arm/*", "arm")
    assert glob_match("arm/alive/$*tory", "arm/alive/trajectory")
    assert not glob_match("**", "@admin/x")
    assert not glob_match("**", "arm//x")  # a recorded topic that is no key expression
    assert make_options(topics=["**/**/joints", "a/$*$*b"]).topics == ("**/joints", "a/$*b")
    for bad in ("arm/st*", "arm//x", "/arm", "arm/", "a?b", "a$b"):
        with pytest.raises(OptionError, match=r"^--topics: "):
            make_options(topics=[bad])


# ---------------------------------------------------------------------------- remap
KEYS = st.lists(
    st.sampled_from(["arm", "armx", "state", "joints", "replay", "robot7"]), min_size=1, max_size=4
)


@given(KEYS, KEYS, KEYS)
def test_remap_replaces_a_whole_chunk_prefix(old, new, key):
    o, n, k = "/".join(old), "/".join(new), "/".join(key)
    out = Remapper([(o, n)])(k)
    if key[: len(old)] == old:
        assert out == "/".join(new + key[len(old) :])
    else:
        assert out == k


def test_remap_examples_and_errors():
    remap = Remapper([parse_remap("arm=replay/arm"), parse_remap("arm/state=s")])
    assert remap("arm/state/joints") == "s/joints"  # the longest prefix wins
    assert remap("arm/mode") == "replay/arm/mode"
    assert remap("arm") == "replay/arm"
    assert remap("armx/mode") == "armx/mode"
    assert parse_remap("/arm/=/replay/arm/") == ("arm", "replay/arm")
    for bad in ("arm", "=x", "arm=", "arm/*=x", "arm=x/**", "arm=a//b"):
        with pytest.raises(OptionError, match=r"^--remap: "):
            make_options(remaps=[bad])
    with pytest.raises(OptionError, match=r"^--remap: 'arm' is remapped twice"):
        make_options(remaps=["arm=a", "arm=b"])


# ---------------------------------------------------------------------------- options
def test_option_errors_name_the_option():
    for kwargs, text in [
        ({"rate": "0"}, "--rate: must be > 0"),
        ({"rate": "-2"}, "--rate: must be > 0"),
        ({"rate": "nan"}, "--rate: must be > 0"),
        ({"rate": "fast"}, "--rate: expected a number"),
        ({"start": "-1"}, "--start: must be"),
        ({"end": "x"}, "--end: expected seconds"),
        ({"start": "1", "end": "0.5"}, "--end: must be after --start"),
        ({"end": "inf"}, "--end: must be a finite"),
    ]:
        with pytest.raises(OptionError) as err:
            make_options(**kwargs)
        assert str(err.value).startswith(text), (kwargs, str(err.value))
    assert parse_rate("max") == parse_rate("inf") == math.inf
    assert make_options(rate="2.5", start="0.5", end="1").rate == 2.5


# ---------------------------------------------------------------------------- the plan
@given(
    st.lists(st.integers(0, 5_000), min_size=1, max_size=60).map(sorted),
    st.integers(0, 5_000),
    st.integers(1, 5_000),
    st.sampled_from([0.25, 1.0, 3.0, 10.0]),
)
def test_window_and_due_times(offsets_ms, start_ms, length_ms, rate):
    msgs = [
        LogMessage("arm/x", "X", BASE_NS + ms * MS, 0, msgpack.packb({"i": i}))
        for i, ms in enumerate(offsets_ms)
    ]
    end_ms = start_ms + length_ms
    opts = ReplayOptions(rate=rate, start_s=start_ms / 1e3, end_s=end_ms / 1e3)
    plan = ReplayPlan(opts, BASE_NS + offsets_ms[0] * MS, BASE_NS + offsets_ms[-1] * MS)
    first = offsets_ms[0]
    expected = [
        (m.data, (ms - first - start_ms) / 1e3 / rate)
        for m, ms in zip(msgs, offsets_ms)
        if start_ms <= ms - first <= end_ms
    ]
    got = [(d.payload, d.due_s) for d in plan.schedule(msgs)]
    assert [p for p, _ in got] == [p for p, _ in expected]
    assert all(math.isclose(a, b, abs_tol=1e-9) for (_, a), (_, b) in zip(got, expected))
    assert all(b >= a for (_, a), (_, b) in zip(got, got[1:]))  # never earlier than the one before


def test_rate_max_makes_every_item_due_at_once_and_keeps_the_order():
    plan = ReplayPlan(ReplayOptions(rate=math.inf), BASE_NS, BASE_NS + int(LOG_SPAN_S * 1e9))
    dues = list(plan.schedule(messages_of("arm")))
    assert {d.due_s for d in dues} == {0.0}
    assert [d.log_time_ns for d in dues] == sorted(d.log_time_ns for d in dues)
    assert plan.period_s == 0.0


def test_topic_filter_remap_and_liveliness_items():
    opts = make_options(topics=["arm/state/*", "arm/alive/**"], remaps=["arm=replay/arm"])
    plan = ReplayPlan(
        opts,
        BASE_NS,
        BASE_NS + int(LOG_SPAN_S * 1e9),
        ["arm/alive/trajectory", "arm/alive/kinematics"],
    )
    dues = list(plan.schedule(messages_of("arm")))
    puts = [d for d in dues if d.kind == PUT]
    assert len(puts) == JOINTS_N and {d.key for d in puts} == {"replay/arm/state/joints"}
    tokens = [(d.key, d.kind, round(d.due_s, 3)) for d in dues if d.kind != PUT]
    # the state at the window's start first (trajectory alive at 0 s), then the recorded changes
    assert tokens == [
        ("replay/arm/alive/trajectory", ALIVE, 0.0),
        ("replay/arm/alive/kinematics", GONE, 0.0),
        ("replay/arm/alive/kinematics", ALIVE, 0.25),
        ("replay/arm/alive/trajectory", GONE, 1.5),
    ]


def test_a_window_starts_with_the_tokens_alive_at_its_start():
    opts = make_options(start="1", end="1.6", rate="2")
    plan = ReplayPlan(
        opts,
        BASE_NS,
        BASE_NS + int(LOG_SPAN_S * 1e9),
        ["arm/alive/trajectory", "arm/alive/kinematics"],
    )
    dues = list(plan.schedule(messages_of("arm")))
    tokens = [(d.key, d.kind, d.due_s) for d in dues if d.kind != PUT]
    assert tokens == [
        ("arm/alive/trajectory", ALIVE, 0.0),
        ("arm/alive/kinematics", ALIVE, 0.0),
        ("arm/alive/trajectory", GONE, 0.25),
    ]
    joints = [msgpack.unpackb(d.payload)["cycle"] for d in dues if d.key == "arm/state/joints"]
    assert joints == list(range(100, 161)) and plan.duration_s == pytest.approx(0.6)
    with pytest.raises(OptionError, match=r"^--start: 5 s is past the log's end \(1.990 s\)"):
        ReplayPlan(make_options(start="5"), BASE_NS, BASE_NS + int(LOG_SPAN_S * 1e9)).check_window()


def test_restamp_moves_only_an_integer_stamp_ns():
    payload = msgpack.packb({"stamp_ns": 100, "cycle": 3, "position": [1.0]})
    assert msgpack.unpackb(restamp(payload, 50)) == {"stamp_ns": 150, "cycle": 3, "position": [1.0]}
    for other in (
        msgpack.packb([1, 2]),
        msgpack.packb({"stamp_ns": 1.5}),
        msgpack.packb({"x": 1}),
        b"\xc1",
    ):
        assert restamp(other, 50) == other


# ---------------------------------------------------------------------------- pacing on a fake
# clock
class FakeClock:
    """Monotonic time that moves only when slept on; every sleep overshoots by `oversleep`."""

    def __init__(self, oversleep: float = 0.0):
        self.now, self.oversleep, self.sleeps = 1000.0, oversleep, 0

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps += 1
        self.now += s + self.oversleep


class TimedSink(CountingSink):
    def __init__(self, clock):
        super().__init__()
        self.clock, self.times = clock, []

    def put(self, key, payload):
        super().put(key, payload)
        self.times.append(self.clock())


@pytest.mark.parametrize("rate", [1.0, 10.0])
def test_pacing_uses_absolute_due_times_so_oversleeping_does_not_accumulate(rate):
    clock = FakeClock(oversleep=0.002)  # every wake-up 2 ms late
    sink = TimedSink(clock)
    plan = ReplayPlan(
        ReplayOptions(rate=rate, topics=("arm/state/joints",)),
        BASE_NS,
        BASE_NS + int(LOG_SPAN_S * 1e9),
    )
    t0 = clock.now
    stats = run(plan, lambda: messages_of("arm"), sink, clock=Clock(clock, clock.sleep, lambda: 0))
    errors = [t - t0 - i * 0.01 / rate for i, t in enumerate(sink.times)]
    assert len(errors) == JOINTS_N and max(errors) <= 0.002 + 1e-9  # one oversleep, not 199 of them
    assert stats.published == JOINTS_N and stats.late_max_s == pytest.approx(0.002)
    assert stats.replayed_s == pytest.approx(LOG_SPAN_S) and stats.speed == pytest.approx(
        rate, rel=0.02
    )


def test_loop_passes_are_periodic_and_tokens_follow_the_window_start():
    clock = FakeClock()
    sink = TimedSink(clock)
    opts = make_options(rate="10", end="1", loop=True, topics=["arm/mode", "arm/alive/*"])
    plan = ReplayPlan(
        opts,
        BASE_NS,
        BASE_NS + int(LOG_SPAN_S * 1e9),
        ["arm/alive/trajectory", "arm/alive/kinematics"],
    )
    stats = run(
        plan, lambda: messages_of("arm"), sink, clock=Clock(clock, clock.sleep), max_passes=3
    )
    assert stats.passes == 3 and stats.published == 3 * 11
    firsts = sink.times[::11]
    # period = 1 s window / rate 10
    assert [round(t - firsts[0], 9) for t in firsts] == [
        0.0,
        0.1,
        0.2,
    ]
    assert sink.tokens == {"arm/alive/trajectory", "arm/alive/kinematics"}
    # trajectory (alive from 0 s) stays declared across passes; kinematics (alive from 0.25 s) goes
    # at each new pass's start and comes back at 0.25 s
    assert stats.liveliness == 2 + 2 * 2
    assert stats.replayed_s == pytest.approx(3.0)


def test_rate_max_never_sleeps_and_restamps_to_now():
    clock = FakeClock()
    got = []

    class Sink(CountingSink):
        def put(self, key, payload):
            got.append(msgpack.unpackb(payload)["stamp_ns"])

    plan = ReplayPlan(
        make_options(rate="max", restamp=True, topics=["arm/mode"]),
        BASE_NS,
        BASE_NS + int(LOG_SPAN_S * 1e9),
    )
    stats = run(
        plan, lambda: messages_of("arm"), Sink(), clock=Clock(clock, clock.sleep, lambda: 42)
    )
    assert clock.sleeps == 0 and stats.published == MODE_N and got == [42] * MODE_N


# ---------------------------------------------------------------------------- the fast reader's
# order
def _fields(messages):
    return [(m.topic, m.schema_name, m.log_time_ns, m.data) for m in messages]


TOPICS = ("arm/state/joints", "arm/cmd/joints", "arm/mode", "arm/alive/trajectory")


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    st.lists(st.tuples(st.sampled_from(TOPICS), st.integers(0, 40)), min_size=1, max_size=120),
    st.sampled_from([60, 200, 1 << 20]),
    st.sampled_from([None, ["arm/mode"], ["arm/cmd/joints", "arm/mode"]]),
)
def test_the_batch_reader_gives_mcaps_own_log_time_order_and_filter(
    tmp_path, records, chunk_size, topics
):
    """Messages written out of log-time order, with equal times inside and across overlapping
    chunks: read_ordered yields exactly what mcap's ordered reader (common.mcaplog.read_log)
    yields."""
    path = tmp_path / f"order_{chunk_size}.mcap"
    writer = LogWriter(path, chunk_size=chunk_size)
    for i, (topic, t) in enumerate(records):
        schema = "AliveEvent" if "alive" in topic else "Msg"
        writer.write(
            topic, schema, {"type": "object"}, msgpack.packb({"i": i}), BASE_NS + t * 1_000_000
        )
    writer.close()
    expected = _fields(read_log(path, topics=topics))
    assert _fields(m for batch in read_ordered(path, topics) for m in batch) == expected
    assert _fields(m for batch in read_ordered(path, topics, batch=3) for m in batch) == expected


def test_a_replay_reads_the_session_log_in_the_order_and_with_the_filter_it_had(tmp_path):
    session_log = REPO / "tests" / "data" / "session.mcap"
    info = inspect_log(session_log)
    for topics in (None, ["arm/state/joints", "arm/alive/trajectory"]):
        assert _fields(recorded(info, topics)) == _fields(read_log(session_log, topics=topics))
    killed = inspect_log(write_log(tmp_path / "killed.mcap", "arm", close=False))
    # file order, as before
    assert _fields(recorded(killed, None)) == _fields(read_log(killed.path))


def test_a_killed_writers_file_is_inspected_and_scheduled(tmp_path):
    path = write_log(tmp_path / "killed.mcap", "arm", close=False)
    info = inspect_log(path)
    assert not info.complete and info.messages == JOINTS_N + MODE_N + len(ALIVE_EVENTS)
    assert info.start_ns == BASE_NS and info.alive_topics == [
        "arm/alive/trajectory",
        "arm/alive/kinematics",
    ]
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(LogFileError, match="empty.mcap: not an MCAP file"):
        inspect_log(tmp_path / "empty.mcap")


# ---------------------------------------------------------------------------- against a real router
class Receiver:
    """Samples and liveliness changes under `root/**`, with their monotonic arrival times.
    `ready()` returns once a probe from another session has come through the router both ways,
    so the router has this subscriber's declarations before a replay starts."""

    def __init__(self, session: zenoh.Session, root: str):
        self.root, self.probe_key = root, f"{root}/_probe"
        self.samples: list[tuple[float, str, bytes, str]] = []
        self.tokens: list[tuple[float, str, str]] = []
        self.changed = threading.Condition()
        # liveliness first: both go to the router over one link, in order, so a put that comes
        # through the sample subscriber shows the router has the liveliness subscriber too
        self.subs = [
            session.liveliness().declare_subscriber(f"{root}/**", self._on_token, history=True),
            session.declare_subscriber(f"{root}/**", self._on_sample),
        ]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        item = (
            time.monotonic(),
            str(sample.key_expr),
            sample.payload.to_bytes(),
            str(sample.encoding),
        )
        with self.changed:
            self.samples.append(item)
            self.changed.notify_all()

    def _on_token(self, sample: zenoh.Sample) -> None:
        kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
        with self.changed:
            self.tokens.append((time.monotonic(), str(sample.key_expr), kind))
            self.changed.notify_all()

    def wait(self, predicate, timeout_s: float = WAIT_S) -> bool:
        with self.changed:
            return self.changed.wait_for(predicate, timeout_s)

    def ready(self, probe: zenoh.Session) -> None:
        deadline = time.monotonic() + WAIT_S
        while not self.wait(lambda: any(k == self.probe_key for _, k, _, _ in self.samples), 0.05):
            assert time.monotonic() < deadline, "the probe never came through the router"
            probe.put(self.probe_key, b"probe")
        token = probe.liveliness().declare_token(self.probe_key)
        try:
            assert self.wait(lambda: any(k == self.probe_key for _, k, _ in self.tokens)), (
                "no probe token"
            )
        finally:
            token.undeclare()
        assert self.wait(lambda: (self.probe_key, "gone") in [(k, c) for _, k, c in self.tokens])
        with self.changed:
            self.samples.clear()
            self.tokens.clear()

    def puts(self, key: str | None = None) -> list[tuple[float, str, bytes, str]]:
        with self.changed:
            return [s for s in self.samples if key is None or s[1] == key]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


@pytest.fixture(scope="module")
def probe(router):
    session = zenoh.open(session_config(connect=[router], mode="client"))
    yield session
    session.close()


@pytest.fixture
def receive(client, probe):
    made = []

    def make(root: str) -> Receiver:
        rx = Receiver(client, root)
        made.append(rx)
        rx.ready(probe)
        return rx

    yield make
    for rx in made:
        rx.close()


def replay(path, router, *opts, timeout=60):
    out = run_armctl("replay", str(path), "-e", router, *opts, timeout=timeout)
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr
    return out


def check_timing(
    arrivals: list[float], log_gap_s: float, log_span_s: float, rate: float, what: str
) -> dict:
    gaps = [b - a for a, b in zip(arrivals, arrivals[1:])]
    median, span = statistics.median(gaps), arrivals[-1] - arrivals[0]
    want_gap, want_span = log_gap_s / rate, log_span_s / rate
    measured = {
        "what": what,
        "rate": rate,
        "median_gap_ms": median * 1e3,
        "want_gap_ms": want_gap * 1e3,
        "span_s": span,
        "want_span_s": want_span,
        "max_gap_ms": max(gaps) * 1e3,
    }
    print(measured)
    assert abs(median - want_gap) <= MEDIAN_REL_TOL * want_gap + MEDIAN_ABS_TOL_S, measured
    assert abs(span - want_span) <= SPAN_REL_TOL * want_span + SPAN_ABS_TOL_S, measured
    return measured


def test_replay_at_rate_1_delivers_every_message_with_its_timing_and_liveliness(
    tmp_path, router, receive
):
    root = "replaytest/rate1/arm"
    path = write_log(tmp_path / "log.mcap", root)
    rx = receive(root)
    out = replay(path, router)
    records = log_records(root)
    puts = [(k, d) for _, k, s, d in records if s != "AliveEvent"]
    assert rx.wait(lambda: len(rx.samples) >= len(puts)), (
        f"{len(rx.samples)} of {len(puts)} arrived"
    )
    for key in (f"{root}/state/joints", f"{root}/mode"):  # every message, same payload, in order
        assert [d for _, k, d, _ in rx.puts(key)] == [d for k, d in puts if k == key]
    assert len(rx.puts()) == len(puts)
    assert {enc for _, _, _, enc in rx.puts()} == {"application/msgpack"}
    joints = [t for t, *_ in rx.puts(f"{root}/state/joints")]
    mode = [t for t, *_ in rx.puts(f"{root}/mode")]
    check_timing(joints, JOINTS_PERIOD_NS / 1e9, LOG_SPAN_S, 1.0, "100 Hz, rate 1")
    check_timing(
        mode, MODE_PERIOD_NS / 1e9, (MODE_N - 1) * MODE_PERIOD_NS / 1e9, 1.0, "10 Hz, rate 1"
    )
    # liveliness: trajectory alive at 0 s, gone at 1.5 s; kinematics alive at 0.25 s, gone when the
    # replay ends
    traj, kin = f"{root}/alive/trajectory", f"{root}/alive/kinematics"
    assert rx.wait(
        lambda: [(k, c) for _, k, c in rx.tokens if k == kin] == [(kin, "alive"), (kin, "gone")]
    )
    events = {(k, c): t - joints[0] for t, k, c in rx.tokens}
    assert [(k, c) for _, k, c in rx.tokens if k == traj] == [(traj, "alive"), (traj, "gone")]
    assert abs(events[(traj, "alive")]) <= EVENT_ABS_TOL_S, events
    assert abs(events[(kin, "alive")] - 0.25) <= EVENT_ABS_TOL_S, events
    assert abs(events[(traj, "gone")] - 1.5) <= EVENT_ABS_TOL_S, events
    assert f"published {len(puts)} messages and 3 liveliness changes" in out.stdout
    assert "x real time (--rate 1)" in out.stdout


def test_replay_at_rate_10_is_ten_times_faster(tmp_path, router, receive):
    root = "replaytest/rate10/arm"
    path = write_log(tmp_path / "log.mcap", root)
    rx = receive(root)
    out = replay(path, router, "--rate", "10", "--quiet")
    n = JOINTS_N + MODE_N
    assert rx.wait(lambda: len(rx.samples) >= n)
    joints = [t for t, *_ in rx.puts(f"{root}/state/joints")]
    mode = [t for t, *_ in rx.puts(f"{root}/mode")]
    check_timing(joints, JOINTS_PERIOD_NS / 1e9, LOG_SPAN_S, 10.0, "100 Hz, rate 10")
    check_timing(
        mode, MODE_PERIOD_NS / 1e9, (MODE_N - 1) * MODE_PERIOD_NS / 1e9, 10.0, "10 Hz, rate 10"
    )
    assert "(--rate 10)" in out.stdout


def test_topic_filter_and_remap(tmp_path, router, receive):
    top = "replaytest/remap"
    root, new = f"{top}/arm", f"{top}/replay/arm"
    path = write_log(tmp_path / "log.mcap", root)
    rx = receive(top)
    replay(
        path,
        router,
        "--rate",
        "10",
        "--topics",
        f"{root}/state/*",
        "--topics",
        f"{root}/alive/**",
        "--remap",
        f"{root}={new}",
    )
    assert rx.wait(lambda: len(rx.samples) >= JOINTS_N)
    # the log's last message is a joint state: everything published before it has arrived too
    assert {k for _, k, _, _ in rx.puts()} == {f"{new}/state/joints"}
    assert [d for _, _, d, _ in rx.puts()] == [
        d for _, k, s, d in log_records(root) if k == f"{root}/state/joints"
    ]
    kin = f"{new}/alive/kinematics"
    assert rx.wait(lambda: (kin, "gone") in [(k, c) for _, k, c in rx.tokens])
    assert {k for _, k, _ in rx.tokens} == {f"{new}/alive/trajectory", kin}
    assert not any(k.startswith(root + "/") for _, k, _, _ in rx.puts()) and not any(
        k.startswith(root + "/") for _, k, _ in rx.tokens
    )


def test_start_end_window_with_restamp(tmp_path, router, receive):
    root = "replaytest/window/arm"
    path = write_log(tmp_path / "log.mcap", root)
    rx = receive(root)
    before_ns = time.time_ns()
    replay(path, router, "--start", "0.5", "--end", "1.0", "--rate", "10", "--restamp")
    after_ns = time.time_ns()
    n = 51 + 6  # joints at 0.50 .. 1.00 s, mode at 0.5 .. 1.0 s (both ends included)
    assert rx.wait(lambda: len(rx.samples) >= n)
    joints = [msgpack.unpackb(d) for _, _, d, _ in rx.puts(f"{root}/state/joints")]
    modes = [msgpack.unpackb(d) for _, _, d, _ in rx.puts(f"{root}/mode")]
    assert [j["cycle"] for j in joints] == list(range(50, 101)) and [m["i"] for m in modes] == list(
        range(5, 11)
    )
    assert len(rx.puts()) == n
    # restamped: now, not the recorded 2023 stamps; the rest of the payload as recorded
    assert all(before_ns <= j["stamp_ns"] <= after_ns for j in joints + modes)
    assert all(m["since_ns"] == BASE_NS for m in modes) and joints[0]["position"] == [5.0] * 6
    # both tokens were alive at 0.5 s: they are declared at the window's start, undeclared at the
    # end
    for name in ("trajectory", "kinematics"):
        key = f"{root}/alive/{name}"
        assert rx.wait(lambda: [c for _, k, c in rx.tokens if k == key] == ["alive", "gone"]), (
            rx.tokens
        )


def test_loop_until_ctrl_c(tmp_path, router, receive):
    root = "replaytest/loop/arm"
    path = write_log(tmp_path / "log.mcap", root)
    rx = receive(root)
    proc = subprocess.Popen(
        [
            *ARMCTL,
            "replay",
            str(path),
            "-e",
            router,
            "--loop",
            "--rate",
            "10",
            "--end",
            "0.3",
            "--topics",
            f"{root}/mode",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert rx.wait(lambda: len(rx.samples) >= 12 or proc.poll() is not None), (
            "fewer than 3 passes"
        )
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=WAIT_S)
    finally:
        stop_process(proc)
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr and "full passes" in stdout and "(interrupted)" in stdout
    seen = [msgpack.unpackb(d)["i"] for _, _, d, _ in rx.puts()]
    assert seen[:12] == [0, 1, 2, 3] * 3  # mode at 0.0, 0.1, 0.2, 0.3 s, again and again


def test_replay_file_as_fast_as_possible(tmp_path, probe, receive):
    """What a benchmark calls: replay_file(session, path, ReplayOptions(rate=math.inf))."""
    root = "replaytest/max/arm"
    path = write_log(tmp_path / "log.mcap", root)
    rx = receive(root)
    stats = replay_file(probe, path, ReplayOptions(rate=math.inf))
    n = JOINTS_N + MODE_N
    assert (
        stats.published == n and stats.passes == 1 and stats.replayed_s == pytest.approx(LOG_SPAN_S)
    )
    assert stats.speed > 1.0, stats  # far above in practice; only "not paced" is asserted
    print({"rate max speed x real time": round(stats.speed, 1), "wall_s": round(stats.wall_s, 4)})
    assert rx.wait(lambda: len(rx.samples) >= n)
    assert [d for _, _, d, _ in rx.puts()] == [
        d for _, _, s, d in log_records(root) if s != "AliveEvent"
    ]


# ---------------------------------------------------------------------------- bad options, bad
# files
@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    return write_log(tmp_path_factory.mktemp("replay") / "log.mcap", "replaytest/bad/arm")


@pytest.mark.parametrize(
    "opts, text",
    [
        (["--rate", "0"], "--rate: must be > 0"),
        (["--rate", "quick"], "--rate: expected a number > 0 or 'max'"),
        (["--remap", "arm"], "--remap: expected OLD=NEW"),
        (["--remap", "arm/**=x"], "--remap: "),
        (["--topics", "arm/st*"], "--topics: "),
        (["--topics", "nothing/**"], "--topics: no key of"),
        (["--start", "-1"], "--start: must be"),
        (["--start", "1", "--end", "0.5"], "--end: must be after --start"),
        (["--start", "5"], "--start: 5 s is past the log's end"),
    ],
)
def test_bad_options_exit_2_naming_the_option(small_log, capsys, opts, text):
    from armctl.cli import build_parser, main

    port = free_port()  # nothing listens: options are checked before connecting
    assert (
        main(build_parser().parse_args(["replay", str(small_log), "-e", endpoint(port), *opts]))
        == 2
    )
    assert f"armctl replay: {text}" in capsys.readouterr().err


def test_bad_files_and_no_router_exit_2_naming_them(tmp_path, small_log, capsys):
    from armctl.cli import build_parser, main

    ep = endpoint(free_port())
    not_mcap = tmp_path / "notes.txt"
    not_mcap.write_text("hello")
    for path, text in [
        (tmp_path / "missing.mcap", "missing.mcap: no such file"),
        (not_mcap, "notes.txt: not an MCAP file"),
        (tmp_path, "is a directory"),
    ]:
        assert main(build_parser().parse_args(["replay", str(path), "-e", ep])) == 2
        assert text in capsys.readouterr().err
    assert main(build_parser().parse_args(["replay", str(small_log), "-e", ep])) == 2
    assert "cannot reach a Zenoh router" in capsys.readouterr().err


def test_command_keys_replayed_unchanged_are_named_for_the_warning(tmp_path):
    info = LogInfo(
        tmp_path / "x.mcap",
        BASE_NS,
        BASE_NS + 10**9,
        3,
        True,
        {
            "arm/cmd/joints": "JointCommand",
            "arm/state/joints": "JointState",
            "arm/alive/x": "AliveEvent",
        },
    )
    assert command_keys(info, make_options()) == ["arm/cmd/joints"]
    assert command_keys(info, make_options(remaps=["arm=replay/arm"])) == []
    assert command_keys(info, make_options(topics=["arm/state/**"])) == []


def test_the_real_command_exits_2_without_a_traceback(small_log):
    out = run_armctl("replay", str(small_log), "--rate", "0")
    assert out.returncode == 2 and "armctl replay: --rate: must be > 0" in out.stderr
    assert "Traceback" not in out.stderr
