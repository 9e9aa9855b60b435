"""Benchmark: `arm/ik` in the full stack against an echo, interleaved (issue 18 item 3).

`armctl up --sim` on a free loopback port, the drives enabled through the supervisor (READY:
the bridge streams `arm/state/joints` at 500 Hz and the trajectory its setpoints), and beside
it, on the same router, two more processes: the echo queryable (`bench/echo`, the transport
baseline) and a second kinematics service under another root, which no joint state reaches
(the same code without the stream: where the stack's tail comes from). From a client-mode
session in this process, rounds of three calls in a random order each (the echo, the stack's
`arm/ik`, the quiet one's), one full pose each, GAP_S apart: every call sees the same load.
Reported: median and p99 of each, and the ratios to the echo (targets: p50 <= 1.2x,
p99 <= 1.5x for the stack's arm/ik).
"""

from __future__ import annotations

import logging
import os
import random
import time
from contextlib import ExitStack

import numpy as np
import zenoh

from bench._util import cli, fmt, full_poses, kinematics, met
from bench.echo import ECHO_ALIVE, ECHO_KEY
from common.keys import Keys
from common.messages import ENCODING, BridgeStats, IKReply, pack
from hybrid_arm.kinematics.rotations import matrix_to_quat
from hybrid_arm.testing import (
    armctl_stack,
    client_session,
    mode_request,
    start_module,
    stop_process,
    wait_alive,
)

log = logging.getLogger(__name__)

KEYS = Keys()
QUIET = Keys("benchquiet/arm")  # the second kinematics: no joint states under this root
ROUNDS = int(os.environ.get("BENCH_KIN_STACK_ROUNDS", "1500"))
WARMUP = 50
GAP_S = 0.004  # between calls: a client's pace, not a synchronization
TARGET_P50, TARGET_P99 = 1.2, 1.5
CALLS = ("echo", "ik", "ik_quiet")
QUERY_TIMEOUT_S = 2.0  # a reply lost to congestion (dropped) is counted, not waited for long


def _call(querier: zenoh.Querier, payload: bytes) -> tuple[float, bytes | None]:
    """(seconds, reply bytes); None for a reply that never came (replies drop under congestion,
    docs/kinematics.md: the get ends at the querier's timeout)."""
    t0 = time.perf_counter()
    try:
        reply = querier.get(payload=payload, encoding=ENCODING).recv()
    except zenoh.ZError:
        return time.perf_counter() - t0, None
    elapsed = time.perf_counter() - t0
    if reply.ok is None:
        raise RuntimeError(f"error reply: {reply.err.payload.to_bytes()[:200]!r}")
    return elapsed, reply.ok.payload.to_bytes()


def _bridge_rate(session: zenoh.Session) -> float:
    """The bridge's own rate from one arm/bridge/stats (1 Hz)."""
    sub = session.declare_subscriber(KEYS.bridge_stats, zenoh.handlers.FifoChannel(4))
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is not None:
                return BridgeStats.from_bytes(sample.payload.to_bytes()).rate_hz
            time.sleep(0.05)
    finally:
        sub.undeclare()
    raise RuntimeError("no arm/bridge/stats within 10 s: is the bridge streaming?")


def _rounds(
    queriers: dict, payloads: dict, n: int, rng: random.Random, lost: dict[str, int]
) -> dict[str, list[float]]:
    times: dict[str, list[float]] = {name: [] for name in CALLS}
    for _ in range(n):
        order = list(CALLS)
        rng.shuffle(order)
        for name in order:
            elapsed, body = _call(queriers[name], payloads[name])
            if body is None:
                lost[name] += 1
                log.warning("%s: no reply within %.1f s", name, elapsed)
                continue
            if name != "echo" and not IKReply.from_bytes(body).solutions:
                raise RuntimeError(f"{name}: no solution for a reachable pose")
            times[name].append(elapsed * 1e3)
            time.sleep(GAP_S)
    return times


def _measure(ep: str) -> dict:
    with ExitStack() as stack:
        procs = [
            start_module("bench.echo", ep),
            start_module("services.kinematics", ep, "--root", QUIET.root, "--log-level", "WARNING"),
        ]
        for proc in procs:
            stack.callback(stop_process, proc)
        session = client_session(ep)
        stack.callback(session.close)
        wait_alive(session, ECHO_ALIVE, proc=procs[0])
        wait_alive(session, QUIET.alive("kinematics"), proc=procs[1])
        wait_alive(session, KEYS.alive("kinematics"))
        if mode_request(session, KEYS, "enable") != "READY":
            raise RuntimeError("the supervisor did not enable the drives")
        rate = _bridge_rate(session)
        _, p, r = full_poses(kinematics(), 1, seed=3)
        pose = pack({"position": p[0].tolist(), "orientation": matrix_to_quat(r)[0].tolist()})
        payloads = {"echo": pose, "ik": pose, "ik_quiet": pose}
        queriers = {
            name: session.declare_querier(key, timeout=QUERY_TIMEOUT_S)
            for name, key in (("echo", ECHO_KEY), ("ik", KEYS.ik), ("ik_quiet", QUIET.ik))
        }
        rng, lost = random.Random(18), {name: 0 for name in CALLS}
        _rounds(queriers, payloads, WARMUP, rng, dict(lost))
        load_before = os.getloadavg()[0]
        times = _rounds(queriers, payloads, ROUNDS, rng, lost)
        mode_request(session, KEYS, "disable")
        return {
            "times": times,
            "lost": lost,
            "bridge_rate_hz": rate,
            "load_before": load_before,
            "load_after": os.getloadavg()[0],
        }


def run() -> dict:
    with armctl_stack() as (ep, _proc, _lines):
        got = _measure(ep)
    out: dict[str, float] = {
        "rounds": ROUNDS,
        "bridge_rate_hz": got["bridge_rate_hz"],
        "load_before": got["load_before"],
        "load_after": got["load_after"],
    }
    for name, samples in got["times"].items():
        out[f"{name}_p50_ms"] = float(np.median(samples))
        out[f"{name}_p99_ms"] = float(np.percentile(samples, 99))
        out[f"{name}_max_ms"] = float(np.max(samples))
        out[f"{name}_lost"] = got["lost"][name]
    for name in ("ik", "ik_quiet"):
        out[f"{name}_p50_ratio"] = out[f"{name}_p50_ms"] / out["echo_p50_ms"]
        out[f"{name}_p99_ratio"] = out[f"{name}_p99_ms"] / out["echo_p99_ms"]
    print(
        f"[kinematics_stack] echo p50 {out['echo_p50_ms']:.3f} p99 {out['echo_p99_ms']:.3f} ms; "
        f"arm/ik p50 {out['ik_p50_ms']:.3f} ({out['ik_p50_ratio']:.2f}x) "
        f"p99 {out['ik_p99_ms']:.3f} ms "
        f"({out['ik_p99_ratio']:.2f}x); quiet arm/ik {out['ik_quiet_p50_ratio']:.2f}x / "
        f"{out['ik_quiet_p99_ratio']:.2f}x; bridge {out['bridge_rate_hz']:.0f} Hz; "
        f"load {out['load_before']:.1f} -> {out['load_after']:.1f}"
    )
    return out


def rows(r: dict) -> list[tuple[str, ...]]:
    def row(name: str, label: str, target: str = "", ok: bool | None = None):
        ratio = (
            ""
            if name == "echo"
            else f"{r[f'{name}_p50_ratio']:.2f}x echo p50, {r[f'{name}_p99_ratio']:.2f}x p99; "
        )
        return (
            label,
            fmt(r[f"{name}_p50_ms"]) + " ms",
            fmt(r[f"{name}_p99_ms"]) + " ms",
            f"{ratio}max {fmt(r[f'{name}_max_ms'])} ms; {r['rounds']} calls, "
            f"{r[f'{name}_lost']} replies lost",
            target,
            "" if ok is None else met(ok),
        )

    ok = r["ik_p50_ratio"] <= TARGET_P50 and r["ik_p99_ratio"] <= TARGET_P99
    return [
        row("echo", "echo queryable, same router [baseline]"),
        row(
            "ik",
            "arm/ik one full pose, the stack's kinematics",
            f"<= {TARGET_P50:g}x p50, <= {TARGET_P99:g}x p99",
            ok,
        ),
        row("ik_quiet", "arm/ik, a second kinematics without joint states", "(info)"),
        (
            "the stack",
            f"{r['bridge_rate_hz']:.0f} Hz",
            "",
            f"armctl up --sim, READY; load average {r['load_before']:.1f} -> {r['load_after']:.1f}",
            "(info)",
            "",
        ),
    ]


if __name__ == "__main__":
    cli(run, "bench.kinematics_stack")
