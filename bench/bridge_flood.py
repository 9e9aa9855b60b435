"""Benchmark (issue 19): the motor bridge's 500 Hz cycle during floods of malformed setpoints.

A router in this process, the bridge (`python -m services.motor_bridge --sim`) as a subprocess,
drives enabled, a valid setpoint stream at 100 Hz holding the arm where it is. Then `--rounds`
(default 6) times: `QUIET_S` without a flood, a flood of 5,000 malformed setpoints on
`arm/cmd/joints` as fast as one publisher sends them (a mix: bytes that are not msgpack,
wrong types, truncated, stamped an hour ahead, past a joint limit), `QUIET_S` again. The cycle
periods come from the bridge's own `arm/state/joints` stamps (consecutive `cycle` numbers
only, so a state message the client lost is no long period); a cycle belongs to a flood from
the flood's first put to FLOOD_TAIL_S after its last. Also the bridge's own `arm/bridge/stats`.
Targets: period p99 during floods within 1.2x of the quiet one, max under two periods.
"""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from bench._util import cli, fmt, free_port, met
from bench.stack import ROOT, _stop, _wait_alive
from common.keys import Keys
from common.messages import ENCODING, JointCommand, pack, unpack
from common.session import session_config

log = logging.getLogger(__name__)
KEYS = Keys()
FLOOD_N, QUIET_S, FLOOD_TAIL_S, STREAM_HZ, LEAD_S = 5000, 1.5, 0.3, 100.0, 0.1
PERIOD_US = 2000.0
TARGET_P99_RATIO, TARGET_MAX_PERIODS = 1.2, 2.0


def malformed(q: list[float]) -> list[bytes]:
    """The flood's payloads, one of each kind (sent in turn)."""
    now = time.time_ns()
    past_limit = list(q)
    past_limit[2] = 3.1
    return [
        b"\xc1" * 40,
        msgpack.packb({"stamp_ns": now, "seq": "x", "position": q, "velocity": [0.0] * 6}),
        JointCommand(stamp_ns=now, seq=1, position=q, velocity=[0.0] * 6).to_bytes()[:-7],
        JointCommand(
            stamp_ns=now + 3600 * 10**9, seq=2**40, position=q, velocity=[0.0] * 6
        ).to_bytes(),
        JointCommand(
            stamp_ns=now + 50_000_000, seq=2**40, position=past_limit, velocity=[0.0] * 6
        ).to_bytes(),
        msgpack.packb(5),
    ]


class Recorder:
    """(cycle, stamp_ns) of every arm/state/joints; the bridge's stats messages."""

    def __init__(self, session: zenoh.Session):
        self.cycles: list[tuple[int, int]] = []
        self.stats: list[dict] = []
        self.position: list[float] | None = None
        self.subs = [
            session.declare_subscriber(KEYS.state_joints, self._on_state),
            session.declare_subscriber(KEYS.bridge_stats, self._on_stats),
        ]

    def _on_stats(self, sample) -> None:
        self.stats.append(unpack(sample.payload.to_bytes()))

    def _on_state(self, sample) -> None:
        m = unpack(sample.payload.to_bytes())
        self.cycles.append((m["cycle"], m["stamp_ns"]))
        self.position = m["position"]

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def _stream(session: zenoh.Session, q: list[float], stop: threading.Event) -> None:
    pub, seq, next_t = (
        session.declare_publisher(KEYS.cmd_joints, encoding=ENCODING),
        0,
        time.monotonic(),
    )
    while not stop.is_set():
        seq += 1
        pub.put(
            JointCommand(
                stamp_ns=time.time_ns() + int(LEAD_S * 1e9), seq=seq, position=q, velocity=[0.0] * 6
            ).to_bytes(),
            encoding=ENCODING,
        )
        next_t += 1 / STREAM_HZ
        stop.wait(max(0.0, next_t - time.monotonic()))
    pub.undeclare()


def _query(session: zenoh.Session, key: str) -> dict:
    for reply in session.get(key, payload=pack({}), encoding=ENCODING, timeout=10.0):
        if reply.ok is None:
            raise RuntimeError(f"{key}: {unpack(reply.err.payload.to_bytes())}")
        return unpack(reply.ok.payload.to_bytes())
    raise RuntimeError(f"{key}: no reply")


def _floods(session: zenoh.Session, rec: Recorder, rounds: int) -> list[tuple[int, int, float]]:
    """(first put ns, last put ns, seconds) of each flood."""
    pub, out = session.declare_publisher(KEYS.cmd_joints, encoding=ENCODING), []
    for _ in range(rounds):
        time.sleep(QUIET_S)
        payloads = malformed(list(rec.position))
        t0, c0 = time.time_ns(), time.perf_counter()
        for k in range(FLOOD_N):
            pub.put(payloads[k % len(payloads)], encoding=ENCODING)
        out.append((t0, time.time_ns(), time.perf_counter() - c0))
    time.sleep(QUIET_S)
    pub.undeclare()
    return out


def _periods(
    cycles: list[tuple[int, int]], floods: list[tuple[int, int, float]]
) -> tuple[np.ndarray, np.ndarray]:
    """(quiet, flood) cycle periods in us, from consecutive cycles' stamps."""
    a = np.array(sorted(set(cycles)), dtype=np.int64)
    keep = np.diff(a[:, 0]) == 1
    periods, at = np.diff(a[:, 1])[keep] / 1e3, a[1:, 1][keep]
    in_flood = np.zeros(len(at), dtype=bool)
    for t0, t1, _ in floods:
        in_flood |= (at >= t0) & (at <= t1 + FLOOD_TAIL_S * 1e9)
    return periods[~in_flood], periods[in_flood]


def _stat_max(stats: list[dict], key: str) -> float:
    """The largest `key` over the bridge's stats messages (nan where it has none)."""
    return float(max((s.get(key, float("nan")) for s in stats), default=float("nan")))


def run(rounds: int = 6) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        tempfile.TemporaryDirectory(prefix="bench-flood-") as tmp,
        zenoh.open(session_config(listen=[endpoint], mode="router")),
        zenoh.open(session_config(connect=[endpoint], mode="client")) as session,
    ):
        logfile = Path(tmp) / "bridge.log"
        with open(logfile, "w") as out:
            proc = subprocess.Popen(
                [sys.executable, "-m", "services.motor_bridge", "--sim", "--connect", endpoint],
                cwd=ROOT,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        stop = threading.Event()
        try:
            _wait_alive(
                session, {"motor_bridge": proc}, {"motor_bridge": KEYS.alive("motor_bridge")}
            )
            rec = Recorder(session)
            _query(session, KEYS.cmd("enable"))
            time.sleep(0.5)
            threading.Thread(
                target=_stream, args=(session, list(rec.position), stop), daemon=True
            ).start()
            time.sleep(1.0)
            rec.stats.clear()
            floods = _floods(session, rec, rounds)
            stop.set()
            rec.close()
            lines = logfile.read_text().splitlines()
        finally:
            stop.set()
            _stop("motor_bridge", proc, logfile)
    quiet, flood = _periods(rec.cycles, floods)
    last = rec.stats[-1] if rec.stats else {}
    out = {
        "rounds": float(rounds),
        "flood_n": float(FLOOD_N),
        "flood_s_median": float(np.median([f[2] for f in floods])),
        "quiet_cycles": float(len(quiet)),
        "flood_cycles": float(len(flood)),
        "quiet_p50_us": float(np.median(quiet)),
        "quiet_p99_us": float(np.percentile(quiet, 99)),
        "quiet_max_us": float(quiet.max()),
        "flood_p50_us": float(np.median(flood)),
        "flood_p99_us": float(np.percentile(flood, 99)),
        "flood_max_us": float(flood.max()),
        "stats_max_us": float(max((s["period_max_us"] for s in rec.stats), default=float("nan"))),
        "dropped": float(last.get("dropped_setpoints", float("nan"))),
        "intake_max_us": _stat_max(rec.stats, "setpoint_intake_cpu_max_us"),
        "per_cycle_max": _stat_max(rec.stats, "setpoints_per_cycle_max"),
        "log_lines_dropped": float(
            sum("dropped" in line or "bad setpoint" in line for line in lines)
        ),
        "faults_in_log": float(sum(" fault " in line for line in lines)),
    }
    out["p99_ratio"] = out["flood_p99_us"] / out["quiet_p99_us"]
    log.info(
        "bridge flood: quiet p99 %.0f us max %.0f us; flood p99 %.0f us max %.0f us (ratio %.2f); "
        "%.0f dropped, %.0f log lines",
        out["quiet_p99_us"],
        out["quiet_max_us"],
        out["flood_p99_us"],
        out["flood_max_us"],
        out["p99_ratio"],
        out["dropped"],
        out["log_lines_dropped"],
    )
    return out


def _ms(us: float) -> str:
    return fmt(us / 1e3) + " ms"


def rows(r: dict) -> list[tuple[str, ...]]:
    return [
        (
            "cycle period, no flood [baseline]",
            _ms(r["quiet_p50_us"]),
            _ms(r["quiet_p99_us"]),
            f"max {_ms(r['quiet_max_us'])}; {r['quiet_cycles']:,.0f} cycles",
            "",
            "",
        ),
        (
            f"cycle period during {r['rounds']:.0f} floods of {r['flood_n']:,.0f} malformed "
            "setpoints",
            _ms(r["flood_p50_us"]),
            _ms(r["flood_p99_us"]),
            f"p99 / baseline **{r['p99_ratio']:.2f}**; {r['flood_cycles']:,.0f} cycles; a flood "
            "took "
            f"{r['flood_s_median'] * 1e3:.0f} ms to send",
            f"p99 <= {TARGET_P99_RATIO:g}x baseline",
            met(r["p99_ratio"] <= TARGET_P99_RATIO),
        ),
        (
            "max cycle period during the floods",
            _ms(r["flood_max_us"]),
            "",
            f"the bridge's own stats: max {_ms(r['stats_max_us'])} over the whole run",
            f"< {TARGET_MAX_PERIODS:g} periods ({_ms(TARGET_MAX_PERIODS * PERIOD_US)})",
            met(r["flood_max_us"] < TARGET_MAX_PERIODS * PERIOD_US),
        ),
        (
            "inbox intake per cycle, worst CPU time (the bridge's stats)",
            _ms(r["intake_max_us"]),
            "",
            f"at most {r['per_cycle_max']:.0f} setpoints in one cycle",
            "",
            "",
        ),
        (
            "setpoints dropped (counted), log lines about them",
            f"{r['dropped']:,.0f}",
            "",
            f"{r['log_lines_dropped']:.0f} log lines; faults logged {r['faults_in_log']:.0f} "
            "(Zenoh's ring of 512 "
            f"drops the rest of each flood before the bridge sees it)",
            "a line a second, no fault",
            met(r["faults_in_log"] == 0),
        ),
    ]


if __name__ == "__main__":
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--rounds", type=int, default=6, help="floods (default 6)")
    known, sys.argv[1:] = pre.parse_known_args()
    cli(lambda: run(known.rounds), __spec__.name)
