"""Benchmark 4: 10k-pose arm/ik batches over Zenoh, end to end, and where the time goes.

End to end = pack the request, query through a declared querier, unpack the reply; median
over REPEATS, alternating with an echo of the IK reply's bytes (the transport baseline).
The client's pack / query / unpack are timed separately. Then, in this process, the same
payload through `KinematicsHandlers.ik` stage by stage (unpack, per-pose validation, solve,
reply building, pack; the garbage collector off), under cProfile, and in fresh processes with
the garbage collector set up four ways (bench.gc_probe).
"""

from __future__ import annotations

import gc
import json
import logging
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench._util import (
    cli,
    fmt,
    full_poses,
    kinematics,
    met,
    profile_entries,
    profile_top,
    progress,
)
from bench.echo import ECHO_KEY
from bench.stack import KEYS, ROOT, call, cpu_seconds, running_stack
from common.config import load_arm_model
from common.messages import pack, unpack
from hybrid_arm.kinematics.rotations import matrix_to_quat, quat_to_matrix
from services.kinematics.handlers import KinematicsHandlers, _replies
from services.kinematics.ik_requests import parse_poses

log = logging.getLogger(__name__)

N_BATCH = 10_000
REPEATS = 10
TARGET_POSES_PER_S = 100_000
PROFILE_TOP = 10
PROFILE_TITLE = "cProfile of `KinematicsHandlers.ik` on the 10k-pose payload (ms per call)"


def _batch_request(n: int) -> dict:
    kin = kinematics()
    _, p, r = full_poses(kin, n, seed=11)
    return {
        "poses": [
            {"position": a, "orientation": b}
            for a, b in zip(p.tolist(), matrix_to_quat(r).tolist())
        ]
    }


def _median_ms(fns: dict, repeats: int = 9) -> dict[str, float]:
    """Median ms of each fn(), timed round-robin (so machine noise hits all alike) after a
    warm-up round, with the garbage collector off: the compute alone. (This process holds more
    objects than the service, so its GC would cost more; the service's GC share is its CPU
    time minus the handler's time here.)"""
    times: dict[str, list[int]] = {name: [] for name in fns}
    for rep in range(repeats + 1):
        for name, fn in fns.items():
            gc.collect()
            gc.disable()
            try:
                t0 = time.perf_counter_ns()
                fn()
                dt = time.perf_counter_ns() - t0
            finally:
                gc.enable()
            if rep:
                times[name].append(dt)
    return {f"{name}_ms": float(np.median(t)) / 1e6 for name, t in times.items()}


def stages(handlers: KinematicsHandlers, request: dict) -> dict:
    """Median ms of each step `KinematicsHandlers.ik` takes on the request, in its order."""
    payload = pack(request)
    poses = unpack(payload)["poses"]
    batch = parse_poses(poses, handlers.model)
    pos, rot, steps = batch.position, quat_to_matrix(batch.orientation), batch.step
    result = handlers.kin.ik_pose(pos, rot, step=steps)
    replies = {"results": _replies(result)}
    out = _median_ms(
        {
            "handler_total": lambda: handlers.ik(payload),
            "unpack": lambda: unpack(payload),
            "validate": lambda: parse_poses(poses, handlers.model),
            "solve_gather": lambda: quat_to_matrix(batch.orientation),
            "solve_ik_pose": lambda: handlers.kin.ik_pose(pos, rot, step=steps),
            "solve_replies": lambda: _replies(result),
            "pack_reply": lambda: pack(replies),
        }
    )
    out.update(request_bytes=float(len(payload)), reply_bytes=float(len(pack(replies))))
    return out


def gc_modes(payload: bytes) -> dict[str, float]:
    """The handler's median ms per garbage-collector setup, in a fresh process (bench.gc_probe)."""
    with tempfile.TemporaryDirectory(prefix="bench-") as tmp:
        path = Path(tmp) / "payload.msgpack"
        path.write_bytes(payload)
        proc = subprocess.run(
            [sys.executable, "-m", "bench.gc_probe", str(path)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        )
    return {f"gc_{mode}_ms": ms for mode, ms in json.loads(proc.stdout).items()}


def run() -> dict:
    request = _batch_request(N_BATCH)
    handlers = KinematicsHandlers(load_arm_model())
    echo_payload = handlers.ik(pack(request))  # the reply's bytes, for the echo baseline
    out: dict[str, float] = {}
    with running_stack() as stack, progress() as bar:
        ik, echo = stack.querier(KEYS.ik), stack.querier(ECHO_KEY)
        laps = {"e2e": [], "pack": [], "query": [], "unpack": [], "echo": []}
        service_cpu = []
        task = bar.add_task("10k batches: arm/ik vs echo", total=REPEATS + 1)
        for rep in range(REPEATS + 1):  # the first round is a warm-up
            t0 = time.perf_counter_ns()
            payload = pack(request)
            cpu0 = cpu_seconds(stack.pids["kinematics"])
            t1 = time.perf_counter_ns()
            raw = call(ik, payload)
            t2 = time.perf_counter_ns()
            service_cpu.append(cpu_seconds(stack.pids["kinematics"]) - cpu0)
            reply = unpack(raw)
            t3 = time.perf_counter_ns()
            call(echo, echo_payload)
            t4 = time.perf_counter_ns()
            if len(reply["results"]) != N_BATCH or any(
                not r["solutions"] for r in reply["results"]
            ):
                raise RuntimeError("a batch reply is missing solutions")
            if rep:
                for key, dt in (
                    ("e2e", t3 - t0),
                    ("pack", t1 - t0),
                    ("query", t2 - t1),
                    ("unpack", t3 - t2),
                    ("echo", t4 - t3),
                ):
                    laps[key].append(dt / 1e6)
            del reply, raw
            bar.advance(task)
    out["service_cpu_ms"] = float(np.median(service_cpu[1:])) * 1e3
    for key, ms in laps.items():
        out[f"{key}_ms_p50"], out[f"{key}_ms_p99"] = (
            float(np.median(ms)),
            float(np.percentile(ms, 99)),
        )
    out["poses_per_s"] = N_BATCH / out["e2e_ms_p50"] * 1e3
    out["poses_per_s_p99"] = N_BATCH / out["e2e_ms_p99"] * 1e3
    out["ratio_echo"] = out["e2e_ms_p50"] / out["echo_ms_p50"]
    out.update(stages(handlers, request))
    out.update(gc_modes(payload))
    out["ik_pose_poses_per_s"] = N_BATCH / out["solve_ik_pose_ms"] * 1e3
    out["handler_poses_per_s"] = N_BATCH / out["handler_total_ms"] * 1e3
    top = profile_top(lambda: handlers.ik(payload), PROFILE_TOP)
    out.update(profile_entries(top))
    print(
        f"[zenoh_batch] {out['poses_per_s']:,.0f} poses/s end to end ({out['e2e_ms_p50']:.0f} ms "
        "per 10k, "
        f"query {out['query_ms_p50']:.0f} ms, echo of the reply bytes {out['echo_ms_p50']:.1f} "
        "ms); "
        f"handler alone {out['handler_total_ms']:.0f} ms "
        f"of which validation {out['validate_ms']:.0f} ms, ik_pose {out['solve_ik_pose_ms']:.0f} ms"
    )
    print("[zenoh_batch] cProfile of KinematicsHandlers.ik on the 10k payload, top by own time:")
    for name, own, cum, calls in top:
        print(f"    {own:7.1f} ms own {cum:7.1f} ms cum {calls:7d} calls  {name}")
    return out


def rows(r: dict) -> list[tuple[str, ...]]:
    ms = lambda k: fmt(r[k]) + " ms"
    p99 = lambda k: fmt(r[k.replace("_p50", "_p99")]) + " ms"
    share = lambda k: f"{100 * r[k] / r['e2e_ms_p50']:.0f}% of end to end"
    beyond = r["service_cpu_ms"] - r["handler_total_ms"]
    return [
        (
            "echo of the reply bytes, round trip [baseline]",
            ms("echo_ms_p50"),
            p99("echo_ms_p50"),
            f"{r['reply_bytes'] / 1e6:.2f} MB each way",
            "",
            "",
        ),
        (
            "arm/ik 10k full poses, end to end",
            ms("e2e_ms_p50"),
            p99("e2e_ms_p50"),
            f"{fmt(r['ratio_echo'])}x echo",
            "",
            "",
        ),
        (
            "arm/ik 10k full poses: poses/s",
            fmt(r["poses_per_s"]),
            fmt(r["poses_per_s_p99"]),
            f"handler alone (GC off) {fmt(r['handler_poses_per_s'])}/s, ik_pose alone "
            f"{fmt(r['ik_pose_poses_per_s'])}/s",
            f">= {TARGET_POSES_PER_S:,}/s",
            met(r["poses_per_s"] >= TARGET_POSES_PER_S),
        ),
        (
            "  client: pack request",
            ms("pack_ms_p50"),
            p99("pack_ms_p50"),
            share("pack_ms_p50"),
            "",
            "",
        ),
        (
            "  query: send, service, reply",
            ms("query_ms_p50"),
            p99("query_ms_p50"),
            share("query_ms_p50"),
            "",
            "",
        ),
        (
            "    kinematics service CPU time during the query",
            ms("service_cpu_ms"),
            "",
            f"{100 * r['service_cpu_ms'] / r['query_ms_p50']:.0f}% of the query (/proc, 10 ms "
            "ticks)",
            "",
            "",
        ),
        (
            "  client: unpack reply",
            ms("unpack_ms_p50"),
            p99("unpack_ms_p50"),
            share("unpack_ms_p50"),
            "",
            "",
        ),
        (
            "service side, in process, GC off: KinematicsHandlers.ik",
            ms("handler_total_ms"),
            "",
            f"{100 * r['handler_total_ms'] / r['service_cpu_ms']:.0f}% of the service's CPU time; "
            f"{r['request_bytes'] / 1e6:.2f} MB in, {r['reply_bytes'] / 1e6:.2f} MB out",
            "",
            "",
        ),
        ("  unpack payload", ms("unpack_ms"), "", share("unpack_ms"), "", ""),
        (
            "  parse_poses: structure per pose, ranges vectorized",
            ms("validate_ms"),
            "",
            share("validate_ms"),
            "",
            "",
        ),
        ("  solve: quat_to_matrix", ms("solve_gather_ms"), "", share("solve_gather_ms"), "", ""),
        (
            "  solve: ArmKinematics.ik_pose",
            ms("solve_ik_pose_ms"),
            "",
            share("solve_ik_pose_ms"),
            "",
            "",
        ),
        (
            "  solve: `_replies` (tolist, a dict per pose)",
            ms("solve_replies_ms"),
            "",
            share("solve_replies_ms"),
            "",
            "",
        ),
        ("  pack reply", ms("pack_reply_ms"), "", share("pack_reply_ms"), "", ""),
        (
            "  service CPU time beyond that: GC, Zenoh, payload copies",
            fmt(beyond) + " ms",
            "",
            f"{100 * beyond / r['e2e_ms_p50']:.0f}% of end to end (CPU time has 10 ms ticks)",
            "",
            "",
        ),
        (
            "KinematicsHandlers.ik in a fresh process, GC as is",
            ms("gc_default_ms"),
            "",
            "python's default thresholds",
            "",
            "",
        ),
        (
            "  ... with gc.freeze() after start-up",
            ms("gc_freeze_ms"),
            "",
            f"{fmt(r['gc_default_ms'] - r['gc_freeze_ms'])} ms saved",
            "",
            "",
        ),
        (
            "  ... with gc.set_threshold(50_000, 20, 20)",
            ms("gc_threshold_ms"),
            "",
            f"{fmt(r['gc_default_ms'] - r['gc_threshold_ms'])} ms saved",
            "",
            "",
        ),
        (
            "  ... with the GC off",
            ms("gc_off_ms"),
            "",
            f"{fmt(r['gc_default_ms'] - r['gc_off_ms'])} ms saved",
            "",
            "",
        ),
    ]


if __name__ == "__main__":
    cli(run, __spec__.name)
