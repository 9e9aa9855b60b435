"""Benchmark 12: the kinematics service under a maximal allowed request (issue 19 item 4).

The service (a subprocess on a loopback router, as in bench/stack.py) answers single full-pose
`arm/ik` requests, one every 5 ms, for PHASE_S each: alone, while another process sends
maximal allowed requests back to back (the paper's mode at the finest step, as many poses as
the caps allow; then a 100,000-pose full-pose batch, `ik.max_batch`), and alone again, so all
phases share the machine's load. The load runs in its own process so its 20 MB replies do not
take this process's GIL. Measured: the small request's round trip (median, p99, max), the
service's RSS (sampled every 20 ms from /proc) and peak (VmHWM), how long a maximal request
takes, and whether the service's liveliness token ever went.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import threading
import time

import numpy as np
import zenoh

from bench._util import cli, fmt, full_poses, kinematics, met
from bench.echo import ECHO_ALIVE
from bench.stack import KEYS, call, running_stack
from common.config import load_arm_model
from common.messages import ENCODING, pack, unpack
from common.session import session_config
from hybrid_arm.kinematics.rotations import matrix_to_quat
from services.kinematics.budget import RequestCaps

log = logging.getLogger(__name__)

PHASE_S = 6.0
GAP_S = 0.005  # between small requests: the pace of a client, not a synchronization
RSS_PERIOD_S = 0.02
A = [0.300, 0.200, 0.400]
TARGET_P99_MS = 50.0  # a small request under a maximal one: well under the 400 ms lease


def _paper_request() -> dict:
    model = load_arm_model()
    kin = kinematics()
    per_pose = int(
        kin.candidate_counts(
            np.array([A]),
            np.array([False]),
            np.full((1, 4), np.nan),
            np.array([0.0]),
            model.min_step_m,
        )[0]
    )
    caps = RequestCaps()
    n = min(caps.max_candidates, caps.max_solutions) // per_pose
    return {"poses": [{"position": A, "pitch": 0.0, "step": model.min_step_m}] * n}


def _full_request() -> dict:
    model = load_arm_model()
    _, p, r = full_poses(kinematics(), model.max_batch, seed=11)
    return {
        "poses": [
            {"position": a, "orientation": b}
            for a, b in zip(p.tolist(), matrix_to_quat(r).tolist())
        ]
    }


def _load(endpoint: str, payload: bytes, stop, durations, failures, ready) -> None:
    """In its own process: maximal requests back to back until `stop`; a refusal or a missing
    reply is counted in `failures` (there should be none)."""
    with zenoh.open(session_config(connect=[endpoint], mode="client")) as session:
        querier = session.declare_querier(KEYS.ik, timeout=60.0)
        ready.set()
        while not stop.is_set():
            t0 = time.perf_counter()
            try:
                reply = querier.get(payload=payload, encoding=ENCODING).recv()
            except zenoh.ZError as exc:
                failures.append(f"no reply: {exc} after {time.perf_counter() - t0:.2f} s")
                continue
            if reply.ok is None:  # ours (msgpack) or Zenoh's own ("Timeout")
                failures.append(repr(reply.err.payload.to_bytes()[:200]))
                continue
            durations.append(time.perf_counter() - t0)


class _Rss:
    """The service's VmRSS every RSS_PERIOD_S, by phase."""

    def __init__(self, pid: int):
        self.pid, self.phase, self.samples = pid, "", {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def field_mb(self, name: str) -> float:
        with open(f"/proc/{self.pid}/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith(name)) / 1024

    def _run(self) -> None:
        while not self._stop.wait(RSS_PERIOD_S):
            self.samples.setdefault(self.phase, []).append(self.field_mb("VmRSS"))

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


def _small_phase(querier, request: bytes, failures: list) -> list[float]:
    """Round trips in ms; a refusal or a missing reply goes to `failures` (there should be none)."""
    out = []
    end = time.monotonic() + PHASE_S
    while time.monotonic() < end:
        t0 = time.perf_counter()
        try:
            unpack(call(querier, request))
            out.append((time.perf_counter() - t0) * 1e3)
        except (RuntimeError, zenoh.ZError) as exc:
            failures.append(f"{exc} after {time.perf_counter() - t0:.2f} s")
        time.sleep(GAP_S)
    return out


def _loaded_phase(stack, querier, small: bytes, big: dict, small_failures: list):
    ctx = mp.get_context("spawn")
    manager = ctx.Manager()
    stop, ready, durations, failures = ctx.Event(), ctx.Event(), manager.list(), manager.list()
    proc = ctx.Process(
        target=_load, args=(stack.endpoint, pack(big), stop, durations, failures, ready)
    )
    proc.start()
    if not ready.wait(60):
        raise RuntimeError("the load process did not start")
    while not durations:  # one maximal request done: the load is on
        if not proc.is_alive():
            raise RuntimeError("the load process died")
        time.sleep(0.05)
    times = _small_phase(querier, small, small_failures)
    stop.set()
    proc.join(120)
    if proc.is_alive():
        proc.terminate()
        proc.join()
    done, failed = list(durations), list(failures)
    manager.shutdown()
    return times, done, failed


def run() -> dict:
    _, p, r = full_poses(kinematics(), 1, seed=3)
    small = pack({"position": p[0].tolist(), "orientation": matrix_to_quat(r)[0].tolist()})
    bigs = {"paper": _paper_request(), "full": _full_request()}
    out: dict[str, float] = {}
    with running_stack() as stack:
        pid = stack.pids["kinematics"]
        lost, gone = threading.Event(), []  # the echo's token too: whose session went?
        watched = (KEYS.alive("kinematics"), ECHO_ALIVE)

        echo_gone = threading.Event()

        def on_token(sample):
            if sample.kind == zenoh.SampleKind.DELETE:
                gone.append(f"{sample.key_expr} at {time.monotonic() - started:.1f} s")
                (lost if str(sample.key_expr) == watched[0] else echo_gone).set()

        started = time.monotonic()
        token = stack.session.liveliness().declare_subscriber("**", on_token)
        querier = stack.querier(KEYS.ik)
        rss = _Rss(pid)
        phases: dict[str, list[float]] = {"alone": []}
        small_failures: dict[str, list] = {name: [] for name in ("alone", *bigs)}
        try:
            rss.phase = "alone"
            phases["alone"] += _small_phase(querier, small, small_failures["alone"])
            for name, big in bigs.items():
                rss.phase = name
                phases[name], durations, failures = _loaded_phase(
                    stack, querier, small, big, small_failures[name]
                )
                out[f"{name}_big_failed"] = len(failures)
                if failures:
                    log.warning(
                        "%s: %d maximal requests failed, e.g. %s", name, len(failures), failures[0]
                    )
                out[f"{name}_big_s"] = float(np.median(durations))
                out[f"{name}_big_n"] = len(durations)
                out[f"{name}_poses"] = len(big["poses"])
                out[f"{name}_bytes"] = len(pack(big))
            rss.phase = "alone"
            phases["alone"] += _small_phase(querier, small, small_failures["alone"])
            out["peak_rss_mb"] = rss.field_mb("VmHWM")
        finally:
            rss.close()
            token.undeclare()
        # Both tokens at once: this process's own link (its router and client) went, not the
        # service's.
        out["session_lost"] = float(lost.is_set() and not echo_gone.is_set())
        if gone:
            log.warning("liveliness tokens gone: %s", "; ".join(gone))
        out["tokens_gone"] = "; ".join(gone)
    for name, failed in small_failures.items():
        out[f"{name}_failed"] = len(failed)
        if failed:
            log.warning("small requests (%s): %d failed, e.g. %s", name, len(failed), failed[0])
    out["load_avg"] = os.getloadavg()[0]
    for name, times in phases.items():
        out[f"{name}_ms_p50"], out[f"{name}_ms_p99"] = (
            float(np.median(times)),
            float(np.percentile(times, 99)),
        )
        out[f"{name}_ms_max"], out[f"{name}_n"] = float(np.max(times)), len(times)
        mem = rss.samples.get(name, [0.0])
        out[f"{name}_rss_p50"], out[f"{name}_rss_max"] = float(np.median(mem)), float(np.max(mem))
    print(
        f"[kinematics_load] small arm/ik alone p50 {out['alone_ms_p50']:.2f} ms p99 "
        f"{out['alone_ms_p99']:.2f} ms; "
        f"under paper-mode maximal p50 {out['paper_ms_p50']:.2f} p99 {out['paper_ms_p99']:.2f} ms; "
        f"under 100k full p50 {out['full_ms_p50']:.2f} p99 {out['full_ms_p99']:.2f} ms; "
        f"peak RSS {out['peak_rss_mb']:.0f} MB; session lost: {bool(out['session_lost'])}"
    )
    return out


def rows(r: dict) -> list[tuple[str, ...]]:
    def lat(name, label, note, target=""):
        ok = r[f"{name}_ms_p99"] < TARGET_P99_MS
        return (
            label,
            fmt(r[f"{name}_ms_p50"]) + " ms",
            fmt(r[f"{name}_ms_p99"]) + " ms",
            f"max {fmt(r[f'{name}_ms_max'])} ms, {r[f'{name}_n']} answered, "
            f"{r.get(f'{name}_failed', 0)} failed; "
            f"{note}; service RSS median "
            f"{r[f'{name}_rss_p50']:.0f} MB, max {r[f'{name}_rss_max']:.0f} MB",
            target,
            met(ok) if target else "",
        )

    def big(name, label):
        return (
            f"  {label}",
            fmt(r[f"{name}_big_s"]) + " s",
            "",
            f"{r[f'{name}_poses']:,} poses, {r[f'{name}_bytes'] / 1e3:,.0f} kB request; "
            f"{r[f'{name}_big_n']} done during the phase, {r.get(f'{name}_big_failed', 0)} failed",
            "(info)",
            "",
        )

    return [
        lat(
            "alone",
            "small arm/ik (one full pose) alone [baseline]",
            "before and after the loaded phases",
        ),
        lat(
            "paper",
            "small arm/ik while maximal paper-mode requests run",
            f"{r['paper_ms_p50'] / r['alone_ms_p50']:.1f}x alone p50, "
            f"{r['paper_ms_p99'] / r['alone_ms_p99']:.1f}x p99",
            f"p99 < {TARGET_P99_MS:g} ms",
        ),
        big("paper", "a maximal paper-mode request (finest step), back to back"),
        lat(
            "full",
            "small arm/ik while 100k-pose full batches run",
            f"{r['full_ms_p50'] / r['alone_ms_p50']:.1f}x alone p50, "
            f"{r['full_ms_p99'] / r['alone_ms_p99']:.1f}x p99",
            f"p99 < {TARGET_P99_MS:g} ms",
        ),
        big("full", "a 100k-pose full-pose batch (ik.max_batch), back to back"),
        (
            "service peak RSS (VmHWM)",
            f"{r['peak_rss_mb']:.0f} MB",
            "",
            "the whole run",
            "(info)",
            "",
        ),
        (
            "service lost its session",
            "yes" if r["session_lost"] else "no",
            "",
            "its liveliness token, watched throughout; tokens gone: "
            f"{r.get('tokens_gone') or 'none'}; "
            f"load average at the end {r.get('load_avg', 0):.1f}",
            "no",
            met(not r["session_lost"]),
        ),
    ]


if __name__ == "__main__":
    cli(run, __spec__.name)
