"""Benchmark 3: single-pose arm/ik round trips over Zenoh, against an echo queryable.

Client-mode session -> router (this process) -> kinematics service / echo (subprocesses), all
on loopback. N full-pose IK queries through a declared querier, N through `session.get` and N
echo queries alternate one by one, so all see the same machine load. The echo payload is the
msgpack IK reply of the same pose, so both carry similar bytes. A round trip is pack, query,
first reply, unpack, as armctl.client.query does. For reference: the service's handler alone
in this process (back to back, after 1 ms idle as between queries, and under cProfile), and
the paper's mode (a ~60 kB reply).
"""

from __future__ import annotations

import gc
import logging
import time

import numpy as np

from bench._util import (
    cli,
    fmt,
    full_poses,
    kinematics,
    met,
    paper_targets,
    profile_entries,
    profile_top,
    progress,
    stats_us,
)
from bench.echo import ECHO_KEY
from bench.stack import KEYS, call, running_stack
from common.config import load_arm_model
from common.messages import ENCODING, pack, unpack
from hybrid_arm.kinematics.rotations import matrix_to_quat
from services.kinematics.handlers import KinematicsHandlers

log = logging.getLogger(__name__)

N = 2000
N_WARMUP = 200
N_HANDLER = 500  # the handler alone, in process
N_PAPER = 200
IDLE_GAP_S = 0.001
PROFILE_TOP = 10
PROFILE_TITLE = (
    f"cProfile of `KinematicsHandlers.ik` on single full poses (ms per call, mean of {N_HANDLER})"
)
TARGET_RATIO = 1.5
TARGET_P99_US = 1000.0


def _requests(n: int) -> tuple[list[dict], list[dict]]:
    """IK requests for n reachable full poses, and echo messages the size of their replies."""
    kin = kinematics()
    _, p, r = full_poses(kin, n, seed=3)
    requests = [
        {"position": a, "orientation": b} for a, b in zip(p.tolist(), matrix_to_quat(r).tolist())
    ]
    res = kin.ik_pose(p, r)
    echoes = [
        {"solutions": s.tolist(), "reason": ""} for s in np.split(res.joints, res.bounds()[1:-1])
    ]
    return requests, echoes


def _round_trip(querier, message) -> int:
    t0 = time.perf_counter_ns()
    unpack(call(querier, pack(message)))
    return time.perf_counter_ns() - t0


def _round_trip_get(session, message) -> int:
    """The same through `session.get`, as armctl.client.query does it."""
    t0 = time.perf_counter_ns()
    replies = session.get(KEYS.ik, payload=pack(message), encoding=ENCODING, timeout=30)
    unpack(next(iter(replies)).ok.payload.to_bytes())
    return time.perf_counter_ns() - t0


def _each(fn, args, idle_s: float = 0.0) -> list[int]:
    """ns of fn(a) for each a; with idle_s of idle CPU before each call (the sleep only makes
    the gap the service sees between queries; it synchronizes nothing)."""
    out = []
    for a in args:
        if idle_s:
            time.sleep(idle_s)
        t0 = time.perf_counter_ns()
        fn(a)
        out.append(time.perf_counter_ns() - t0)
    return out


def run() -> dict:
    requests, echoes = _requests(N + N_WARMUP)
    kin = kinematics()
    p, pitch, roll = paper_targets(kin, N_PAPER, seed=5)
    paper = [
        {"position": a, "pitch": b, "roll": c}
        for a, b, c in zip(p.tolist(), pitch.tolist(), roll.tolist())
    ]
    out: dict[str, float] = {}
    with running_stack() as stack, progress() as bar:
        ik, echo = stack.querier(KEYS.ik), stack.querier(ECHO_KEY)
        if not unpack(call(ik, pack(requests[0])))["solutions"]:
            raise RuntimeError("a reachable pose got no solutions")
        for i in range(N_WARMUP):
            _round_trip(ik, requests[i])
            _round_trip_get(stack.session, requests[i])
            _round_trip(echo, echoes[i])
        gc.collect()
        t_ik, t_get, t_echo = [], [], []
        task = bar.add_task("arm/ik (querier, session.get) vs echo", total=N)
        for i in range(N_WARMUP, N_WARMUP + N):
            t_ik.append(_round_trip(ik, requests[i]))
            t_get.append(_round_trip_get(stack.session, requests[i]))
            t_echo.append(_round_trip(echo, echoes[i]))
            bar.advance(task)
        out["ik_us_p50"], out["ik_us_p99"] = stats_us(t_ik)
        out["get_us_p50"], out["get_us_p99"] = stats_us(t_get)
        out["echo_us_p50"], out["echo_us_p99"] = stats_us(t_echo)

        task = bar.add_task("paper mode", total=N_PAPER)
        t_paper, sizes = [], []
        for msg in paper:
            t0 = time.perf_counter_ns()
            reply = call(ik, pack(msg))
            unpack(reply)
            t_paper.append(time.perf_counter_ns() - t0)
            sizes.append(len(reply))
            bar.advance(task)
        out["paper_us_p50"], out["paper_us_p99"] = stats_us(t_paper)
        out["paper_reply_bytes"] = float(np.median(sizes))

    handlers = KinematicsHandlers(load_arm_model())
    payloads = [pack(m) for m in requests[N_WARMUP : N_WARMUP + N_HANDLER]]
    out["handler_us_p50"], out["handler_us_p99"] = stats_us(_each(handlers.ik, payloads))
    out["handler_idle_us_p50"], out["handler_idle_us_p99"] = stats_us(
        _each(handlers.ik, payloads, IDLE_GAP_S)
    )
    _, p1, r1 = full_poses(kin, N_HANDLER, seed=3)
    poses = [(p1[i : i + 1], r1[i : i + 1]) for i in range(N_HANDLER)]
    out["ik_pose_us_p50"], out["ik_pose_us_p99"] = stats_us(_each(lambda a: kin.ik_pose(*a), poses))
    todo = iter(payloads)
    out.update(
        profile_entries(profile_top(lambda: handlers.ik(next(todo)), PROFILE_TOP, calls=N_HANDLER))
    )
    out["ratio_p50"] = out["ik_us_p50"] / out["echo_us_p50"]
    out["ratio_p99"] = out["ik_us_p99"] / out["echo_us_p99"]
    out["get_ratio_p50"] = out["get_us_p50"] / out["echo_us_p50"]
    out["request_bytes"] = float(np.median([len(pack(m)) for m in requests]))
    out["echo_bytes"] = float(np.median([len(pack(m)) for m in echoes]))
    print(
        f"[zenoh_latency] arm/ik p50 {out['ik_us_p50']:.0f} µs p99 {out['ik_us_p99']:.0f} µs; "
        f"echo p50 {out['echo_us_p50']:.0f} µs p99 {out['echo_us_p99']:.0f} µs; ratio "
        f"{out['ratio_p50']:.2f}; "
        f"handler alone p50 {out['handler_us_p50']:.0f} µs; paper mode p50 "
        f"{out['paper_us_p50']:.0f} µs"
    )
    return out


def rows(r: dict) -> list[tuple[str, ...]]:
    return [
        (
            "echo round trip [baseline]",
            fmt(r["echo_us_p50"]) + " µs",
            fmt(r["echo_us_p99"]) + " µs",
            f"{r['echo_bytes']:.0f} B each way",
            "",
            "",
        ),
        (
            "arm/ik full pose, declared querier",
            fmt(r["ik_us_p50"]) + " µs",
            fmt(r["ik_us_p99"]) + " µs",
            f"**{r['ratio_p50']:.2f}x** echo p50, {r['ratio_p99']:.2f}x echo p99; "
            f"{r['request_bytes']:.0f} B request",
            f"p50 <= {TARGET_RATIO}x echo",
            met(r["ratio_p50"] <= TARGET_RATIO),
        ),
        (
            "arm/ik full pose p99",
            fmt(r["ik_us_p99"]) + " µs",
            "",
            "",
            f"< {TARGET_P99_US:.0f} µs",
            met(r["ik_us_p99"] < TARGET_P99_US),
        ),
        (
            "arm/ik full pose, `session.get`",
            fmt(r["get_us_p50"]) + " µs",
            fmt(r["get_us_p99"]) + " µs",
            f"{r['get_ratio_p50']:.2f}x echo p50; {r['get_us_p50'] / r['ik_us_p50']:.2f}x the "
            "querier",
            "(info)",
            "",
        ),
        (
            "KinematicsHandlers.ik alone, in process",
            fmt(r["handler_us_p50"]) + " µs",
            fmt(r["handler_us_p99"]) + " µs",
            f"{r['handler_us_p50'] / r['echo_us_p50']:.2f}x echo p50",
            "(info)",
            "",
        ),
        (
            "  of which ArmKinematics.ik_pose, one pose",
            fmt(r["ik_pose_us_p50"]) + " µs",
            fmt(r["ik_pose_us_p99"]) + " µs",
            "numpy call overhead on 1-row arrays",
            "(info)",
            "",
        ),
        (
            "KinematicsHandlers.ik alone, 1 ms idle before each call",
            fmt(r["handler_idle_us_p50"]) + " µs",
            fmt(r["handler_idle_us_p99"]) + " µs",
            "cold caches, as between queries",
            "(info)",
            "",
        ),
        (
            "arm/ik paper mode (1 mm), one pose",
            fmt(r["paper_us_p50"]) + " µs",
            fmt(r["paper_us_p99"]) + " µs",
            f"reply {r['paper_reply_bytes'] / 1000:.0f} kB",
            "(info)",
            "",
        ),
    ]


if __name__ == "__main__":
    cli(run, __spec__.name)
