"""python -m bench.recorder: the recorder's throughput at the full stack's rate, the MCAP writer's
ceiling, and replay speed (issue 6).

1. Live: `armctl up --sim --record DIR`, the drives enabled through the supervisor, joint goals
   back and forth between the tracking test's A and B poses at speed_scale 0.3 so setpoints flow,
   for LIVE_S seconds. Baseline in the same run: an independent client subscriber on `arm/**`
   (a zenoh FIFO channel, no Python callback per message) counting what is on the wire. Both
   sides are binned by the router's timestamp (the recorder's log time), so they count the same
   messages. Reported: messages/s in the file vs on the wire (ratio 1.0 = kept up), file MB/s
   (zstd) and payload MB/s (msgpack) and their ratio, the recorder process's CPU share
   (utime + stime from /proc/<pid>/stat over wall time), gaps in seq / cycle in the file and on
   the wire, and the `dropped` of arm/recorder/stats.
2. The writer's ceiling, in process: `LogWriter.write` of real JointState payloads, a flush every
   0.1 s of log time (the recorder's flush period; log time advancing at the live message rate,
   so chunks hold as many messages as live), as fast as possible for WRITER_S seconds; the same
   through the recorder's per-message path (`Recorder._write`: unpack, count, RotatingLog.write).
   Against the live wire rate: headroom. The cost of one write and of one flush, per call.
3. Replay of the file from 1 as a multiple of real time (log duration / wall time) and the
   messages/s it publishes, against the log's own rate; `armctl replay` onto a router of its own,
   a subscriber counting arrivals. Also the reading speed of `read_log` over the same file.
"""

from __future__ import annotations

import logging
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import zenoh

from armctl.client import query
from bench._util import cli, fmt, free_port, kinematics, met, progress
from bench.supervisor import armctl_up_pid, child_pid
from bench.trajectory import KEYS, ROOT, TOOL, A, B, enable_drives, sim_stack, stack_warnings
from common.errors import RemoteError, ServiceUnavailable
from common.mcaplog import LogWriter, read_log
from common.messages import JointState, RecorderStats, unpack
from common.schemas import schema_for
from common.session import session_config
from services.recorder.config import load_recorder_config
from services.recorder.counter import SEQUENCE_FIELD, MessageCounter
from services.recorder.files import RotatingLog
from services.recorder.service import Recorder, arrival_ns

log = logging.getLogger("bench.recorder")
PROFILE_TITLE = "recorder"
LIVE_S, SETTLE_S, WRITER_S, TIMED_CALLS, PAYLOADS = 30.0, 2.0, 5.0, 20_000, 4096
SPEED_SCALE = 0.3
KEPT_UP = 0.999  # messages in the file / on the wire over the window
REPLAY_RATE, REPLAY_TIMEOUT_S = 1000.0, 60.0
INBOX = 500_000
SEQ_KEYS = {f"{KEYS.root}/{k}": v for k, v in SEQUENCE_FIELD.items()}
ALIVE = f"{KEYS.root}/alive/"
TICK = os.sysconf("SC_CLK_TCK")


# ---------------------------------------------------------------------------- helpers
def cpu_s(pid: int) -> float:
    """utime + stime of a process (all its threads) in seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def per_bin(times_ns: np.ndarray, t0: int, n: int, weights=None) -> np.ndarray:
    """Counts (or sums of weights) in n 1-second bins from t0."""
    return np.histogram(
        (np.asarray(times_ns, dtype=np.int64) - t0) / 1e9, bins=n, range=(0, n), weights=weights
    )[0]


def med_p99(values) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    if not len(a):
        return float("nan"), float("nan")
    return float(np.median(a)), float(np.percentile(a, 99))


def gaps(seqs: dict[str, list[int]]) -> dict[str, dict]:
    """Per channel: missing sequence numbers and restarts (MessageCounter's rule)."""
    out = {}
    for topic, values in seqs.items():
        c = MessageCounter()
        for v in values:
            c.observe(topic, v)
        ch = c.channels.get(topic)
        out[topic] = {
            "received": ch.received if ch else 0,
            "dropped": ch.dropped if ch else 0,
            "restarts": ch.restarts if ch else 0,
        }
    return out


class Wire:
    """Everything on arm/** at this client, through a zenoh FIFO channel drained by a thread:
    (router timestamp, key, payload bytes, seq / cycle of the counted keys). Also the latest
    arm/state/joints (for enable_drives) and arm/recorder/stats."""

    def __init__(self, session: zenoh.Session):
        self.sub = session.declare_subscriber(KEYS.everything, zenoh.handlers.FifoChannel(INBOX))
        self.t: list[int] = []
        self.key: list[str] = []
        self.size: list[int] = []
        self.seq: list[tuple[int, str, int]] = []
        self.last_state: bytes | None = None
        self.stats: list[RecorderStats] = []
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="wire", daemon=True)
        self.thread.start()

    def _drain(self) -> None:
        while (sample := self.sub.try_recv()) is not None:
            key, payload, t = str(sample.key_expr), sample.payload.to_bytes(), arrival_ns(sample)
            self.t.append(t)
            self.key.append(key)
            self.size.append(len(payload))
            field = SEQ_KEYS.get(key)
            if field is not None:
                if key == KEYS.state_joints:
                    self.last_state = payload
                value = unpack(payload).get(field)
                if isinstance(value, int):
                    self.seq.append((t, key, value))
            elif key == KEYS.recorder_stats:
                self.stats.append(RecorderStats.from_bytes(payload))

    def _run(self) -> None:
        while not self._stop.is_set():
            self._drain()
            self._stop.wait(0.005)

    def state(self) -> JointState | None:  # what enable_drives asks of a Recorder
        return JointState.from_bytes(self.last_state) if self.last_state else None

    def close(self) -> None:
        self._stop.set()
        self.thread.join()
        self._drain()
        self.sub.undeclare()


class Sampler:
    """Every second: wall time, the MCAP file's size, the services' CPU seconds."""

    def __init__(self, rec_dir: Path, pids: dict[str, int], seconds: int, bar, task):
        self.rec_dir, self.pids, self.seconds, self.bar, self.task = (
            rec_dir,
            pids,
            seconds,
            bar,
            task,
        )
        self.samples: list[dict] = []
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, name="sampler", daemon=True)

    def sample(self) -> dict:
        files = sorted(self.rec_dir.glob("*.mcap"))
        return {
            "t_ns": time.time_ns(),
            "mono": time.monotonic(),
            "file_bytes": sum(f.stat().st_size for f in files),
            "own_cpu_s": sum(os.times()[:2]),
            **{f"cpu {n}": cpu_s(p) for n, p in self.pids.items()},
        }

    def _run(self) -> None:
        t0 = time.monotonic()
        self.samples.append(self.sample())
        for k in range(1, self.seconds + 1):
            time.sleep(max(0.0, t0 + k - time.monotonic()))
            self.samples.append(self.sample())
            self.bar.advance(self.task)
        self.done.set()


def mover(
    session: zenoh.Session, poses: list[np.ndarray], stop: threading.Event, out: dict
) -> None:
    """Joint goals back and forth between the poses until stop: the next one as the last ends."""
    k, out["goals"], out["refused"] = 0, 0, 0
    while not stop.is_set():
        try:
            reply = query(
                session,
                KEYS.motion_goal,
                {
                    "type": "joint",
                    "joints": [float(v) for v in poses[k % 2]],
                    "speed_scale": SPEED_SCALE,
                },
                10.0,
            )
        except (RemoteError, ServiceUnavailable) as exc:
            out["notes"].append(f"joint goal: {exc}")
            stop.wait(0.5)
            continue
        if reply.get("goal_id"):
            out["goals"] += 1
            k += 1
            stop.wait((reply.get("duration") or 0.0) + 0.05)
        else:
            out["refused"] += 1
            if out["refused"] <= 3:
                out["notes"].append(
                    f"joint goal refused: {reply.get('reason')}: {reply.get('message')}"
                )
            stop.wait(0.2)


# ---------------------------------------------------------------------------- 1. live
def live(out: dict, rec_dir: Path) -> Path | None:
    kin = kinematics()
    poses = [kin.ik_pose(A, TOOL).joints[0], kin.ik_pose(B, TOOL).joints[0]]
    n = int(LIVE_S)
    with (
        sim_stack("--record", str(rec_dir)) as (ep, lines),
        zenoh.open(session_config(connect=[ep], mode="client")) as session,
    ):
        up = armctl_up_pid(ep)
        pids = {
            name: child_pid(up, f"services.{name}")
            for name in ("recorder", "motor_bridge", "kinematics", "trajectory", "supervisor")
        }
        pids["router (armctl up)"] = up
        wire, sampler = Wire(session), None
        stop, moving = threading.Event(), {"notes": out["notes"], "goals": 0, "refused": 0}
        try:
            enable_drives(session, wire, out["notes"])
            goals = threading.Thread(
                target=mover, args=(session, poses, stop, moving), name="goals", daemon=True
            )
            goals.start()
            time.sleep(SETTLE_S)  # the first goal under way, setpoints flowing
            with progress() as bar:
                sampler = Sampler(rec_dir, pids, n, bar, bar.add_task(f"recording {n} s", total=n))
                sampler.thread.start()
                sampler.done.wait(n + 30)
            stop.set()
            goals.join(15)
            time.sleep(1.5)  # the last arm/recorder/stats of the window
        finally:
            wire.close()
        out["stack_log"] = stack_warnings(lines)
    out.update(goals=moving["goals"], refused=moving["refused"], loadavg=os.getloadavg()[0])
    files = sorted(rec_dir.glob("*.mcap"))
    out["files"] = len(files)
    if not files or sampler is None or len(sampler.samples) < 2:
        out["notes"].append(
            f"no MCAP file in {rec_dir}" if not files else "the recording window did not run"
        )
        return files[0] if files else None
    analyse_live(out, sampler.samples, wire, files)
    return files[0]


def analyse_live(out: dict, samples: list[dict], wire: Wire, files: list[Path]) -> None:
    t0, t1 = samples[0]["t_ns"], samples[-1]["t_ns"]
    n = len(samples) - 1
    window_s = (t1 - t0) / 1e9
    out["window_s"] = window_s
    # the file: every message, its log time (the router's timestamp, as on the wire) and size
    f_t, f_size, f_topic, seqs, seqs_window = [], [], [], {}, {}
    for path in files:
        for m in read_log(path, ordered=False):  # file order = the recorder's arrival order
            if m.topic.startswith(ALIVE):
                continue
            f_t.append(m.log_time_ns)
            f_size.append(len(m.data))
            f_topic.append(m.topic)
            if m.topic in SEQ_KEYS:
                seqs.setdefault(m.topic, []).append(m.sequence)
                if t0 <= m.log_time_ns < t1:
                    seqs_window.setdefault(m.topic, []).append(m.sequence)
    f_t, f_size = np.array(f_t, dtype=np.int64), np.array(f_size, dtype=float)
    w_t, w_size = np.array(wire.t, dtype=np.int64), np.array(wire.size, dtype=float)
    in_f, in_w = (f_t >= t0) & (f_t < t1), (w_t >= t0) & (w_t < t1)
    out["file_messages_window"], out["wire_messages_window"] = int(in_f.sum()), int(in_w.sum())
    out["file_messages_total"] = int(len(f_t))
    out["file_payload_bytes_window"], out["wire_payload_bytes_window"] = (
        float(f_size[in_f].sum()),
        float(w_size[in_w].sum()),
    )
    out["file_rate_bins"] = per_bin(f_t[in_f], t0, n).tolist()
    out["wire_rate_bins"] = per_bin(w_t[in_w], t0, n).tolist()
    out["payload_bytes_bins"] = per_bin(f_t[in_f], t0, n, f_size[in_f]).tolist()
    sizes = np.array([s["file_bytes"] for s in samples], dtype=float)
    mono = np.array([s["mono"] for s in samples])
    out["file_bytes_window"] = float(sizes[-1] - sizes[0])
    out["file_bytes_per_s_bins"] = (np.diff(sizes) / np.diff(mono)).tolist()
    out["file_bytes_total"] = float(sum(p.stat().st_size for p in files))
    out["file_payload_bytes_total"] = float(f_size.sum())
    for name in [k[4:] for k in samples[0] if k.startswith("cpu ")]:
        cpu = np.array([s[f"cpu {name}"] for s in samples])
        out[f"cpu_share {name}"] = float((cpu[-1] - cpu[0]) / (mono[-1] - mono[0]))
        out[f"cpu_share_bins {name}"] = (np.diff(cpu) / np.diff(mono)).tolist()
    own = np.array([s["own_cpu_s"] for s in samples])
    out["cpu_share client"] = float((own[-1] - own[0]) / (mono[-1] - mono[0]))
    # per topic on the wire during the window
    keys = np.array(wire.key, dtype=object)[in_w]
    topics, counts = np.unique(keys, return_counts=True) if len(keys) else ([], [])
    out["wire_topic_hz"] = {
        str(k): float(c / window_s) for k, c in sorted(zip(topics, counts), key=lambda kc: -kc[1])
    }
    f_topics = np.array(f_topic, dtype=object)[in_f]
    out["file_topic_count_window"] = {
        str(k): int((f_topics == k).sum()) for k in out["wire_topic_hz"]
    }
    out["wire_topic_count_window"] = {str(k): int(c) for k, c in zip(topics, counts)}
    # drops: gaps in seq / cycle
    out["file_gaps"], out["file_gaps_window"] = gaps(seqs), gaps(seqs_window)
    wseq: dict[str, list[int]] = {}
    for t, key, value in wire.seq:
        if t0 <= t < t1:
            wseq.setdefault(key, []).append(value)
    out["wire_gaps_window"] = gaps(wseq)
    out["lost_by_recorder"] = {
        k: len(set(v) - set(seqs_window.get(k, []))) for k, v in wseq.items()
    }
    out["lost_by_client"] = {k: len(set(v) - set(wseq.get(k, []))) for k, v in seqs_window.items()}
    if wire.stats:
        last = wire.stats[-1]
        out["recorder_stats"] = {
            "messages": last.messages,
            "bytes": last.bytes,
            "dropped": last.dropped,
            "reports": len(wire.stats),
        }


# ---------------------------------------------------------------------------- 2. the writer's
# ceiling
def joint_payloads(n: int) -> list[bytes]:
    """n real JointState payloads along a smooth motion, as the simulated bridge publishes them."""
    t = np.arange(n) * 0.002
    now = time.time_ns()
    out = []
    for k in range(n):
        q = 0.3 * np.sin(2 * np.pi * 0.2 * t[k] + np.arange(6))
        qd = 0.3 * 2 * np.pi * 0.2 * np.cos(2 * np.pi * 0.2 * t[k] + np.arange(6))
        out.append(
            JointState(
                stamp_ns=now + k * 2_000_000,
                cycle=k,
                position=tuple(map(float, q)),
                velocity=tuple(map(float, qd)),
                effort=tuple(map(float, 0.1 * qd)),
                drive_state=("OPERATION ENABLED",) * 6,
            ).to_bytes()
        )
    return out


def timed_loop(
    write, flush, payloads: list[bytes], step_ns: int, flush_ns: int, seconds: float, bar, task
) -> dict:
    """write(payload, log_time) as fast as possible for `seconds`, flush() every flush_ns of log
    time."""
    n_p, k, t_log, next_flush, flushes, nbytes = len(payloads), 0, time.time_ns(), 0, 0, 0
    next_flush = t_log + flush_ns
    slices, t_start = [], time.perf_counter()
    t_slice, k_slice = t_start, 0
    while True:
        for _ in range(500):
            p = payloads[k % n_p]
            write(p, t_log)
            nbytes += len(p)
            k += 1
            t_log += step_ns
            if t_log >= next_flush:
                flush()
                flushes += 1
                next_flush += flush_ns
        now = time.perf_counter()
        if now - t_slice >= 0.5:
            slices.append((k - k_slice) / (now - t_slice))
            t_slice, k_slice = now, k
            bar.update(task, completed=min(now - t_start, seconds))
        if now - t_start >= seconds:
            break
    wall = time.perf_counter() - t_start
    return {
        "messages": k,
        "wall_s": wall,
        "rate": k / wall,
        "payload_bytes": nbytes,
        "flushes": flushes,
        "slice_rates": slices,
    }


def writer_ceiling(out: dict, tmp: Path, live_rate: float) -> None:
    flush_s = load_recorder_config().flush_period_s
    rate = live_rate if live_rate > 0 else 1000.0
    step_ns, flush_ns = int(1e9 / rate), int(flush_s * 1e9)
    payloads = joint_payloads(PAYLOADS)
    topic, schema_name = KEYS.state_joints, "JointState"
    schema = schema_for(schema_name)
    out.update(writer_flush_s=flush_s, writer_log_rate=rate, writer_msgs_per_flush=rate * flush_s)
    with progress() as bar:
        # LogWriter alone
        w = LogWriter(tmp / "writer.mcap")
        task = bar.add_task(f"LogWriter.write {WRITER_S:g} s", total=WRITER_S)
        res = timed_loop(
            lambda p, t: w.write(topic, schema_name, schema, p, t, t),
            w.flush,
            payloads,
            step_ns,
            flush_ns,
            WRITER_S,
            bar,
            task,
        )
        w.close()
        res["file_bytes"] = (tmp / "writer.mcap").stat().st_size
        out["writer"] = res
        # the recorder's per-message path: unpack, count, RotatingLog.write
        files = RotatingLog(tmp / "path", KEYS.root, lambda part: {}, 1e12, 1e9)
        me = SimpleNamespace(counter=MessageCounter(), files=files, _suffix_at=len(KEYS.root) + 1)
        task = bar.add_task(f"Recorder._write {WRITER_S:g} s", total=WRITER_S)
        res = timed_loop(
            lambda p, t: Recorder._write(me, topic, p, t),
            files.flush,
            payloads,
            step_ns,
            flush_ns,
            WRITER_S,
            bar,
            task,
        )
        files.close()
        res["dropped"] = me.counter.dropped
        out["recorder_path"] = res
        # one call at a time
        w = LogWriter(tmp / "timed.mcap")
        write_ns, flush_call_ns = [], []
        t_log, next_flush = time.time_ns(), 0
        next_flush = t_log + flush_ns
        task = bar.add_task("timed calls", total=TIMED_CALLS)
        pc = time.perf_counter_ns
        for k in range(TIMED_CALLS):
            p = payloads[k % PAYLOADS]
            a = pc()
            w.write(topic, schema_name, schema, p, t_log, t_log)
            write_ns.append(pc() - a)
            t_log += step_ns
            if t_log >= next_flush:
                a = pc()
                w.flush()
                flush_call_ns.append(pc() - a)
                next_flush += flush_ns
            if k % 2000 == 0:
                bar.update(task, completed=k)
        w.close()
        out["write_call_ns"], out["flush_call_ns"] = write_ns, flush_call_ns
    for name in ("writer.mcap", "timed.mcap"):
        (tmp / name).unlink(missing_ok=True)
    shutil.rmtree(tmp / "path", ignore_errors=True)


# ---------------------------------------------------------------------------- 3. replay and reading
def log_span(path: Path) -> tuple[int, float]:
    """(messages, log duration in s) of a file."""
    first, last, n = None, None, 0
    for m in read_log(path, ordered=False):
        first = m.log_time_ns if first is None else min(first, m.log_time_ns)
        last = m.log_time_ns if last is None else max(last, m.log_time_ns)
        n += 1
    return n, ((last - first) / 1e9 if n > 1 else 0.0)


def reading(out: dict, path: Path) -> None:
    n, span = log_span(path)
    out["log_messages"], out["log_duration_s"] = n, span
    for ordered in (True, False):
        t = time.perf_counter()
        k = sum(1 for _ in read_log(path, ordered=ordered))
        wall = time.perf_counter() - t
        out[f"read_{'ordered' if ordered else 'file_order'}"] = {"messages": k, "wall_s": wall}
    from hybrid_arm.tools.mcap_batch import read_ordered

    t = time.perf_counter()
    k = sum(len(batch) for batch in read_ordered(path))
    out["read_batch"] = {"messages": k, "wall_s": time.perf_counter() - t}


def replay_cli() -> list[str] | None:
    """The arguments for the fastest replay `armctl replay` offers, None while it is a stub."""
    src = (ROOT / "armctl" / "replay_cmd.py").read_text()
    if "raise NotImplementedError" in src:
        return None
    p = subprocess.run(
        [sys.executable, "-m", "armctl", "replay", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    if p.returncode != 0 or "--rate" not in p.stdout:
        return None
    return (["--rate", "max"] if "max" in p.stdout else ["--rate", str(REPLAY_RATE)]) + (
        ["-q"] if "--quiet" in p.stdout else []
    )


def core_plan(path: Path):
    from hybrid_arm.tools.replay import ReplayOptions, ReplayPlan

    start = end = None
    alive = set()
    for m in read_log(path, ordered=False):
        start = m.log_time_ns if start is None else min(start, m.log_time_ns)
        end = m.log_time_ns if end is None else max(end, m.log_time_ns)
        if m.schema_name == "AliveEvent":
            alive.add(m.topic)
    return ReplayPlan(ReplayOptions(rate=math.inf), start, end, sorted(alive))


def replay_core_alone(out: dict, path: Path) -> None:
    """hybrid_arm.tools.replay.run at rate max into a CountingSink: the core and the reading, no
    network."""
    from hybrid_arm.tools.replay import CountingSink
    from hybrid_arm.tools.replay import run as replay_run
    from hybrid_arm.tools.replay_log import inspect_log, recorded

    info = inspect_log(path)
    stats = replay_run(core_plan(path), lambda: recorded(info, None), CountingSink())
    out["replay_core"] = {
        "published": stats.published,
        "replayed_s": stats.replayed_s,
        "wall_s": stats.wall_s,
    }


def replay(out: dict, path: Path) -> None:
    """The file from 1 replayed at the fastest rate onto a router of its own (`armctl replay` when
    it is implemented, else hybrid_arm.tools.replay.run with a zenoh sink in this process); a
    subscriber on a second session counts what arrives."""
    try:
        replay_core_alone(out, path)
    except ImportError as exc:
        out["replay_note"] = f"hybrid_arm.tools.replay not importable: {exc}"
        return
    cli_args = replay_cli()
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [sys.executable, "-m", "armctl", "router", "--listen", ep],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    res: dict = {
        "via": "armctl replay " + " ".join(cli_args)
        if cli_args
        else "hybrid_arm.tools.replay.run, rate max, in process"
    }
    try:
        for _ in range(50):
            line = router.stdout.readline()
            if not line or "router on" in line:
                break
        if "router on" not in line:
            raise RuntimeError("armctl router did not start")
        with zenoh.open(session_config(connect=[ep], mode="client")) as session:
            sub = session.declare_subscriber(KEYS.everything, zenoh.handlers.FifoChannel(INBOX))
            arrivals: list[int] = []
            stop = threading.Event()

            def drain():
                while True:
                    while sub.try_recv() is not None:
                        arrivals.append(time.perf_counter_ns())
                    if stop.wait(0.002):
                        break

            th = threading.Thread(target=drain, name="replay-arrivals", daemon=True)
            th.start()
            time.sleep(0.5)
            t0 = time.perf_counter_ns()
            if cli_args:
                cmd = [
                    sys.executable,
                    "-m",
                    "armctl",
                    "replay",
                    "--connect",
                    ep,
                    str(path),
                    *cli_args,
                ]
                p = subprocess.run(
                    cmd, cwd=ROOT, capture_output=True, text=True, timeout=REPLAY_TIMEOUT_S
                )
                res.update(returncode=p.returncode, output=(p.stdout + p.stderr)[-2000:])
                said = re.search(
                    r"published (\d+) messages.* in ([\d.]+) s: ([\d.]+) s of log", res["output"]
                )
                if said:  # its own account: the replay loop, without the process's start-up
                    res.update(
                        published=int(said[1]),
                        loop_wall_s=float(said[2]),
                        replayed_s=float(said[3]),
                    )
            else:
                from hybrid_arm.tools.replay import run as replay_run
                from hybrid_arm.tools.replay_log import ZenohSink

                with zenoh.open(session_config(connect=[ep], mode="client")) as pub_session:
                    sink = ZenohSink(pub_session)
                    stats = replay_run(core_plan(path), lambda: read_log(path), sink)
                    sink.close()
                res.update(
                    returncode=0,
                    published=stats.published,
                    core_wall_s=stats.wall_s,
                    replayed_s=stats.replayed_s,
                )
            res["process_s"] = (time.perf_counter_ns() - t0) / 1e9
            deadline = time.monotonic() + 5.0  # the tail in flight
            while time.monotonic() < deadline:
                n = len(arrivals)
                time.sleep(0.3)
                if len(arrivals) == n:
                    break
            stop.set()
            th.join()
            sub.undeclare()
    finally:
        router.terminate()
        try:
            router.wait(10)
        except subprocess.TimeoutExpired:
            router.kill()
    res.update(
        arrived=len(arrivals),
        first_s=(arrivals[0] - t0) / 1e9 if arrivals else float("nan"),
        last_s=(arrivals[-1] - t0) / 1e9 if arrivals else float("nan"),
    )
    out["replay"] = res


# ---------------------------------------------------------------------------- run
def run() -> dict:
    out: dict = {"notes": [], "live_s": LIVE_S}
    with tempfile.TemporaryDirectory(prefix="bench-recorder-") as tmp:
        tmp = Path(tmp)
        path = live(out, tmp / "rec")
        live_rate = (
            out.get("wire_messages_window", 0) / out.get("window_s", 1.0)
            if "window_s" in out
            else 0.0
        )
        out["live_wire_rate"] = live_rate
        writer_ceiling(out, tmp, live_rate)
        if path is not None:
            reading(out, path)
            try:
                replay(out, path)
            except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
                out["replay_note"] = f"replay failed: {type(exc).__name__}: {exc}"
    return out


# ---------------------------------------------------------------------------- table
def _mb(x: float) -> str:
    return f"{x / 1e6:.3g} MB/s"


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _info(metric: str, median: str, notes: str, p99: str = "") -> tuple[str, ...]:
    return metric, median, p99, notes, "(info)", ""


def _live_rows(r: dict) -> list[tuple[str, ...]]:
    if "window_s" not in r:
        return [("live recording", "n/a", "", "; ".join(r["notes"]) or "no file", "", "")]
    w = r["window_s"]
    fm, fp = med_p99(r["file_rate_bins"])
    wm, wp = med_p99(r["wire_rate_bins"])
    ratio = r["file_messages_window"] / max(r["wire_messages_window"], 1)
    bins_ratio = np.asarray(r["file_rate_bins"], float) / np.maximum(
        np.asarray(r["wire_rate_bins"], float), 1
    )
    file_drops = sum(g["dropped"] for g in r["file_gaps"].values())
    file_drops_w = sum(g["dropped"] for g in r["file_gaps_window"].values())
    wire_drops_w = sum(g["dropped"] for g in r["wire_gaps_window"].values())
    stats = r.get("recorder_stats", {})
    lost = sum(r.get("lost_by_recorder", {}).values())
    kept_up = ratio >= KEPT_UP
    mix = ", ".join(
        f"{k.split('/', 1)[1]} {v:.0f}" for k, v in list(r["wire_topic_hz"].items())[:5]
    )
    missing = {
        k: r["file_topic_count_window"].get(k, 0) - r["wire_topic_count_window"][k]
        for k in r["wire_topic_count_window"]
    }
    missing = ", ".join(f"{k.split('/', 1)[1]} {v:+d}" for k, v in missing.items() if v) or "none"
    fb_m, fb_p = med_p99(r["file_bytes_per_s_bins"])
    pb_m, pb_p = med_p99(r["payload_bytes_bins"])
    comp_w = r["file_payload_bytes_window"] / max(r["file_bytes_window"], 1)
    comp_t = r["file_payload_bytes_total"] / max(r["file_bytes_total"], 1)
    cm, cp = med_p99(r["cpu_share_bins recorder"])
    us_per_msg = r["cpu_share recorder"] / max(r["file_messages_window"] / w, 1e-9) * 1e6
    others = ", ".join(
        f"{k[len('cpu_share ') :]} {_pct(v)}"
        for k, v in r.items()
        if k.startswith("cpu_share ") and k != "cpu_share recorder"
    )
    gap_text = lambda g: (
        ", ".join(
            f"{k.split('/', 1)[1]} {v['dropped']} missing / {v['received']} "
            f"({v['restarts']} restarts)"
            for k, v in g.items()
        )
        or "no counted channel"
    )
    lost_client = sum(r.get("lost_by_client", {}).values())
    upstream = (
        f"{'none' if lost == 0 else lost} seen on the wire but missing in the file, {lost_client} "
        "in the "
        "file but missing on the wire (each subscriber's own losses; the rest were lost upstream "
        "of both)"
    )
    return [
        (
            "messages/s recorded (file, 1 s windows by router timestamp)",
            f"{fmt(fm)}/s",
            f"{fmt(fp)}/s",
            f"on the wire [baseline]: {fmt(wm)}/s median, {fmt(wp)}/s p99; file / wire over the "
            f"{w:.1f} s window "
            f"**{ratio:.4f}** ({r['file_messages_window']:,} / {r['wire_messages_window']:,}; 1.0 "
            "= kept up); per 1 s "
            f"window min {bins_ratio.min():.4f}; per topic file - wire: {missing}",
            f"ratio >= {KEPT_UP:g} (kept up)",
            met(kept_up),
        ),
        _info(
            "messages/s on the wire (client subscriber on arm/**) [baseline]",
            f"{fmt(wm)}/s",
            f"{r['wire_messages_window'] / w:,.0f}/s mean; by topic (Hz): {mix}; {r['goals']} "
            "joint goals "
            f"A <-> B at speed_scale {SPEED_SCALE:g}",
            f"{fmt(wp)}/s",
        ),
        _info(
            "file growth (MCAP, zstd chunks)",
            _mb(fb_m),
            f"{_mb(r['file_bytes_window'] / w)} mean over the window; whole file "
            f"{r['file_bytes_total'] / 1e6:.2f} MB, "
            f"{r['file_messages_total']:,} messages",
            _mb(fb_p),
        ),
        _info(
            "payload recorded (msgpack, uncompressed)",
            _mb(pb_m),
            f"{_mb(r['file_payload_bytes_window'] / w)} mean; compression payload / file "
            f"**{comp_w:.2f}x** in the "
            f"window, {comp_t:.2f}x for the whole file (with indexes, schemas, metadata)",
            _mb(pb_p),
        ),
        _info(
            "recorder CPU share (utime + stime / wall, 1 s windows)",
            _pct(cm),
            f"{_pct(r['cpu_share recorder'])} of one core over the window, {us_per_msg:.0f} µs of "
            "CPU per message "
            f"recorded (zenoh's threads included); the others: {others}; {os.cpu_count()} cores "
            "shared, load "
            f"average after {r['loadavg']:.2f}",
            _pct(cp),
        ),
        (
            "drops: gaps in seq / cycle in the file (window)",
            str(file_drops_w),
            "",
            f"{gap_text(r['file_gaps_window'])}; {upstream}; on the wire [baseline]: "
            f"{wire_drops_w} "
            f"({gap_text(r['wire_gaps_window'])}); whole file {file_drops}; arm/recorder/stats at "
            "the end: dropped "
            f"{stats.get('dropped', 'n/a')} (it counts every gap, wherever the message was lost), "
            f"{stats.get('messages', 0):,} messages, {stats.get('reports', 0)} reports",
            "none lost by the recorder",
            met(lost == 0),
        ),
    ]


def _writer_rows(r: dict) -> list[tuple[str, ...]]:
    live = r["live_wire_rate"] or float("nan")
    rows = []
    for key, what in (
        ("writer", "writer ceiling: LogWriter.write, in process"),
        (
            "recorder_path",
            "  the recorder's per-message path (Recorder._write: unpack, count, write)",
        ),
    ):
        x = r[key]
        med = float(np.median(x["slice_rates"])) if x["slice_rates"] else x["rate"]
        extra = (
            (
                f"; payload {_mb(x['payload_bytes'] / x['wall_s'])}, file "
                f"{_mb(x['file_bytes'] / x['wall_s'])} "
                f"(compression {x['payload_bytes'] / x['file_bytes']:.2f}x)"
            )
            if "file_bytes" in x
            else ""
        )
        rows.append(
            _info(
                what,
                f"{fmt(med)}/s",
                f"median of 0.5 s slices; {x['messages']:,} JointState in "
                f"{x['wall_s']:.1f} s, {x['flushes']} flushes ({r['writer_msgs_per_flush']:.0f} "
                "messages "
                f"each: log time at the live rate, a flush every {r['writer_flush_s']:g} "
                f"s){extra}; "
                f"**{med / live:.1f}x** the live wire rate ({fmt(live)}/s)",
            )
        )
    wm, wp = med_p99(np.asarray(r["write_call_ns"], float) / 1e3)
    fm, fp = med_p99(np.asarray(r["flush_call_ns"], float) / 1e3)
    rows.append(
        _info(
            "one LogWriter.write (add_message)",
            f"{fmt(wm)} µs",
            f"{len(r['write_call_ns']):,} calls timed one by one; one flush (a chunk of "
            f"{r['writer_msgs_per_flush']:.0f}: zstd, index, write): median {fmt(fm)} µs, p99 "
            f"{fmt(fp)} µs "
            f"({len(r['flush_call_ns'])} flushes)",
            f"{fmt(wp)} µs",
        )
    )
    return rows


def _replay_rows(r: dict) -> list[tuple[str, ...]]:
    if "log_duration_s" not in r:
        return []
    span, n = r["log_duration_s"], r["log_messages"]
    log_rate = n / span if span else float("nan")
    base = f"the log's own {fmt(log_rate)}/s [baseline]"
    rows = []
    rp = r.get("replay")
    if rp is not None and rp.get("returncode") == 0:
        wall = rp.get("loop_wall_s") or rp.get("core_wall_s") or rp["process_s"]
        sent = rp.get("published", n)
        rows.append(
            _info(
                f"replay onto a router (`{rp['via']}`): x real time",
                f"{span / wall:.1f}x",
                f"log {span:.1f} s ({n:,} messages) replayed in {wall:.2f} s (its replay loop); "
                "the whole "
                f"process, start-up included, {rp['process_s']:.2f} s = "
                f"{span / rp['process_s']:.1f}x; "
                f"{rp['arrived']:,} of {sent:,} puts arrived at a subscriber on the same router",
            )
        )
        rows.append(
            _info(
                "  replay: messages/s published",
                f"{fmt(sent / wall)}/s",
                f"**{sent / wall / log_rate:.1f}x** {base}",
            )
        )
        if rp["arrived"] > 1 and rp["last_s"] > rp["first_s"]:
            rate = rp["arrived"] / (rp["last_s"] - rp["first_s"])
            rows.append(
                _info(
                    "  replay: arrivals/s at the subscriber, first to last",
                    f"{fmt(rate)}/s",
                    f"{rate / log_rate:.1f}x the log's rate; first arrival {rp['first_s']:.2f} s, "
                    "last "
                    f"{rp['last_s']:.2f} s after the process started",
                )
            )
    else:
        note = r.get("replay_note") or (
            f"armctl replay exited {rp.get('returncode')}: {rp.get('output', '')[-300:]}"
            if rp
            else "not run"
        )
        rows.append(
            ("replay onto a router", "n/a", "", note.replace("|", "\\|").replace("\n", " "), "", "")
        )
    core = r.get("replay_core")
    if core:
        rows.append(
            _info(
                "  the replay core alone (hybrid_arm.tools.replay.run, rate max, a counting sink)",
                f"{core['replayed_s'] / core['wall_s']:.1f}x",
                f"{fmt(core['published'] / core['wall_s'])} "
                f"messages/s: reading and planning, no network",
            )
        )
    for key, what in (
        ("read_batch", "mcap_batch.read_ordered, log-time order (what a replay reads)"),
        ("read_ordered", "  read_log, log-time order (mcap's reader: what a replay read before)"),
        ("read_file_order", "  read_log, file order"),
    ):
        x = r.get(key)
        if x is None:
            continue
        rows.append(
            _info(
                what,
                f"{fmt(x['messages'] / x['wall_s'])}/s",
                f"{x['messages']:,} messages in {x['wall_s']:.2f} s: {span / x['wall_s']:.0f}x "
                "real time",
            )
        )
    return rows


def rows(r: dict) -> list[tuple[str, ...]]:
    out = _live_rows(r) + _writer_rows(r) + _replay_rows(r)
    log_lines = r.get("stack_log", [])
    out.append(
        _info(
            "stack WARNING/ERROR lines",
            str(len(log_lines)),
            "<br>".join(log_lines[:6]).replace("|", "\\|") or "none",
        )
    )
    if r["notes"]:
        out.append(
            _info("notes", str(len(r["notes"])), "; ".join(r["notes"][:6]).replace("|", "\\|"))
        )
    return out


if __name__ == "__main__":
    cli(run, "bench.recorder")
