"""python -m bench.replay: `armctl replay --rate max` on the session log, counted at a subscriber
(issue 18 item 4: >= 50x real time, with today's ordering and filtering).

An `armctl router` of its own on loopback; a subscriber in this process counts what arrives under
`arm/**` (first and last arrival). Interleaved in each round, two publishers in their own
processes send the same messages onto the same router:
- the baseline: a bare Zenoh put loop (`--bare`): the log's puts read into memory first, one
  declared publisher per key with the replay's settings (BLOCK, not express, msgpack encoding);
- `armctl replay tests/data/session.mcap --rate max -q`.
Speed = the log's span / the subscriber's first-to-last arrival, at the median and the p99 of
that duration over the rounds; the replay's own account (its loop, without the process's
start-up) is reported beside it.
"""

from __future__ import annotations

import json
import logging
import re
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from common.mcaplog import read_log
from common.messages import ENCODING
from common.session import session_config
from hybrid_arm.testing import free_port

ROOT = Path(__file__).resolve().parent.parent
LOG = ROOT / "tests" / "data" / "session.mcap"
ROUNDS = 7
QUIET_S = 2.0  # no arrival for this long: the run's tail is in (or lost)
RUN_TIMEOUT_S = 120.0
TARGET_X = 50.0
log = logging.getLogger("bench.replay")


class Arrivals:
    """Counts samples under `arm/**`, with the first and last arrival (perf_counter ns)."""

    def __init__(self, session: zenoh.Session):
        self.lock = threading.Lock()
        self.reset()
        self.sub = session.declare_subscriber("arm/**", self._on_sample)

    def reset(self) -> None:
        with self.lock:
            self.count, self.first_ns, self.last_ns = 0, None, None

    def _on_sample(self, _sample) -> None:
        now = time.perf_counter_ns()
        with self.lock:
            self.count += 1
            self.last_ns = now
            if self.first_ns is None:
                self.first_ns = now

    def settle(self, expected: int) -> dict:
        """Wait for the tail in flight (all `expected`, or nothing new for QUIET_S), then the
        count and the first-to-last window."""
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while self.count < expected and time.monotonic() < deadline:
            n = self.count
            time.sleep(QUIET_S)
            if self.count == n:
                break
        with self.lock:
            window = (self.last_ns - self.first_ns) / 1e9 if self.count > 1 else float("nan")
            return {"arrived": self.count, "window_s": window}


def log_span_s(path: Path) -> tuple[float, int]:
    times = [m.log_time_ns for m in read_log(path)]
    puts = sum(1 for m in read_log(path) if m.schema_name != "AliveEvent")
    return (max(times) - min(times)) / 1e9, puts


def bare_loop(ep: str, path: Path) -> None:
    """The baseline, in its own process: the log's puts from memory through declared publishers."""
    messages = [(m.topic, m.data) for m in read_log(path) if m.schema_name != "AliveEvent"]
    with zenoh.open(session_config(connect=[ep], mode="client")) as session:
        pubs = {
            key: session.declare_publisher(
                key,
                encoding=ENCODING,
                express=False,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            for key in dict.fromkeys(k for k, _ in messages)
        }
        t0 = time.perf_counter()
        for key, payload in messages:
            pubs[key].put(payload)
        loop_s = time.perf_counter() - t0
        for pub in pubs.values():
            pub.undeclare()
    print(json.dumps({"published": len(messages), "loop_s": loop_s}), flush=True)


def _timed(
    cmd: list[str], arrivals: Arrivals, expected: int
) -> tuple[subprocess.CompletedProcess, float, dict]:
    arrivals.reset()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    process_s = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[2:4])} exited {proc.returncode}: {proc.stderr[-1500:]}")
    return proc, process_s, arrivals.settle(expected)


def one_round(ep: str, arrivals: Arrivals, span_s: float, puts: int) -> dict:
    proc, process_s, got = _timed(
        [sys.executable, "-m", "bench.replay", "--bare", ep], arrivals, puts
    )
    bare = json.loads(proc.stdout.strip().splitlines()[-1])
    bare.update(
        got, process_s=process_s, speed_x=span_s / got["window_s"], loop_x=span_s / bare["loop_s"]
    )
    cmd = [
        sys.executable,
        "-m",
        "armctl",
        "replay",
        "--connect",
        ep,
        str(LOG),
        "--rate",
        "max",
        "-q",
    ]
    proc, process_s, got = _timed(cmd, arrivals, puts)
    said = re.search(r"published (\d+) messages.* in ([\d.]+) s: ([\d.]+) s of log", proc.stdout)
    replay = {"published": int(said[1]), "loop_s": float(said[2])} if said else {}
    replay.update(
        got,
        process_s=process_s,
        speed_x=span_s / got["window_s"],
        loop_x=span_s / replay["loop_s"] if said and replay["loop_s"] > 0 else float("nan"),
    )
    return {"bare": bare, "replay": replay}


def _p99(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(0.99 * (len(ordered) - 1)))]


def run() -> dict:
    span_s, puts = log_span_s(LOG)
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [sys.executable, "-m", "armctl", "router", "--listen", ep],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    rounds = []
    try:
        if "router on" not in router.stdout.readline():
            raise RuntimeError("armctl router did not start")
        with zenoh.open(session_config(connect=[ep], mode="client")) as session:
            arrivals = Arrivals(session)
            for i in range(ROUNDS):
                rounds.append(one_round(ep, arrivals, span_s, puts))
                log.info(
                    "round %d: bare %.0fx, replay %.0fx at the subscriber (%d/%d arrived)",
                    i + 1,
                    rounds[-1]["bare"]["speed_x"],
                    rounds[-1]["replay"]["speed_x"],
                    rounds[-1]["replay"]["arrived"],
                    puts,
                )
    finally:
        router.terminate()
        router.wait(10)
    return summarize(rounds, span_s, puts)


def summarize(rounds: list[dict], span_s: float, puts: int) -> dict:
    out: dict = {
        "log": str(LOG.relative_to(ROOT)),
        "log_span_s": span_s,
        "puts": puts,
        "rounds": rounds,
    }
    for who in ("bare", "replay"):
        # speeds at the median and the p99 duration (the slow end): span / duration
        for speed, duration in (("speed_x", "window_s"), ("loop_x", "loop_s")):
            durations = [r[who].get(duration, float("nan")) for r in rounds]
            out[f"{who}_{speed}_median"] = span_s / statistics.median(durations)
            out[f"{who}_{speed}_p99"] = span_s / _p99(durations)
        values = [r[who]["process_s"] for r in rounds]
        out[f"{who}_process_s_median"], out[f"{who}_process_s_p99"] = (
            statistics.median(values),
            _p99(values),
        )
    ratios = [r["replay"]["speed_x"] / r["bare"]["speed_x"] for r in rounds]
    out["replay_over_bare_median"] = statistics.median(ratios)
    out["all_arrived"] = all(
        r["replay"]["arrived"] == puts and r["bare"]["arrived"] == puts for r in rounds
    )
    out["target_met"] = out["replay_speed_x_median"] >= TARGET_X
    return out


def rows(out: dict) -> list[tuple[str, ...]]:
    """bench/__main__'s table: metric, median, p99, baseline / ratio / notes, target, status."""
    arrived = "every put arrived" if out["all_arrived"] else "**puts lost**"
    return [
        (
            "bare Zenoh put loop of the log's messages [baseline], x real time at a subscriber",
            f"{out['bare_speed_x_median']:.0f}x",
            f"{out['bare_speed_x_p99']:.0f}x",
            f"{out['puts']:,} puts, {out['log_span_s']:.2f} s of log, {len(out['rounds'])} rounds",
            "",
            "",
        ),
        (
            "`armctl replay --rate max -q` on the session log, x real time at a subscriber",
            f"{out['replay_speed_x_median']:.0f}x",
            f"{out['replay_speed_x_p99']:.0f}x",
            f"ratio to the bare loop {out['replay_over_bare_median']:.2f} (same round, median); "
            f"{arrived}",
            f">= {TARGET_X:g}x",
            "met" if out["target_met"] and out["all_arrived"] else "**not met**",
        ),
        (
            "`armctl replay`, the whole process (start-up included) (s)",
            f"{out['replay_process_s_median']:.2f}",
            f"{out['replay_process_s_p99']:.2f}",
            f"its own loop: {out['replay_loop_x_median']:.0f}x real time",
            "",
            "",
        ),
    ]


def report(out: dict) -> str:
    """The rows for bench/RESULTS.md."""
    return "\n".join(
        [
            f"log {out['log']}: {out['puts']:,} puts over {out['log_span_s']:.2f} s; "
            f"{len(out['rounds'])} rounds, "
            f"interleaved; every put arrived: {'yes' if out['all_arrived'] else 'NO'}",
            "| what | median | p99 (the slow end) |",
            "|---|---|---|",
            *(
                f"| {label} | {out[key + '_median']:.1f}{unit} | {out[key + '_p99']:.1f}{unit} |"
                for label, key, unit in (
                    (
                        "bare put loop [baseline], x real time at the subscriber",
                        "bare_speed_x",
                        "x",
                    ),
                    (
                        "`armctl replay --rate max -q`, x real time at the subscriber",
                        "replay_speed_x",
                        "x",
                    ),
                    ("`armctl replay`, its own loop, x real time", "replay_loop_x", "x"),
                    (
                        "`armctl replay`, whole process (start-up included), s",
                        "replay_process_s",
                        " s",
                    ),
                )
            ),
            f"replay / bare put loop (same round, median): {out['replay_over_bare_median']:.2f}; "
            f"target {TARGET_X:g}x: {'met' if out['target_met'] else 'NOT met'}",
        ]
    )


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--bare":
        bare_loop(sys.argv[2], LOG)
    else:
        import argparse

        parser = argparse.ArgumentParser(prog="python -m bench.replay")
        parser.add_argument("--json", metavar="FILE")
        parser.add_argument("--rounds", type=int, default=ROUNDS)
        args = parser.parse_args()
        logging.basicConfig(level=logging.INFO, format="%(message)s")
        ROUNDS = args.rounds
        result = run()
        if args.json:
            Path(args.json).write_text(json.dumps(result))
        print(report(result))
