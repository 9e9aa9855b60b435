"""python -m bench.death_to_stop: a service's death -> drives quick-stopped by the bridge itself.

A router in this process, the bridge (`python -m services.motor_bridge --sim`) as a process,
and the service the arm needs as a stand-in process holding its liveliness token (the bridge
watches tokens, core/watch.py):
- KILLS times at rest: a supervisor stand-in (its token), the drives enabled, SIGKILL;
- KILLS times mid-move: a trajectory stand-in (its token, and a joint1 move at 0.1 rad/s
  streamed at 100 Hz, setpoints 0.3 s ahead), SIGKILL while the bridge follows it.
Each kill is timed in this process (perf_counter_ns) to the first `arm/state/joints` with a
drive no longer OPERATION ENABLED. The baseline is measured on the same kills: Zenoh's own
liveliness DELETE of the killed token at a subscriber in this process, which the bridge cannot
beat; the bridge's share is the difference. Target: p99 <= 20 ms (issue 18).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from bench._util import cli, fmt, met, progress
from common.keys import Keys
from common.messages import JointState
from hybrid_arm.testing import recover_bridge
from hybrid_arm.testing.stack import (
    REPO,
    client_session,
    router_session,
    start_module,
    stop_process,
    wait_alive,
)

log = logging.getLogger("bench.death_to_stop")
KEYS = Keys()
KILLS = 20
TARGET_MS = 20.0
OE = "OPERATION ENABLED"
LEAD_S = 0.3
SPEED = 0.1  # rad/s of joint1 while a stand-in trajectory streams
WAIT_S = 10.0

TOKEN_HOLDER = """
import sys, threading
from common.keys import Keys
from hybrid_arm.testing.stack import client_session
session = client_session(sys.argv[1])
token = session.liveliness().declare_token(Keys().alive(sys.argv[2]))
print("ready", flush=True)
threading.Event().wait()
"""
STREAMER = """
import json, sys, time
from common.keys import Keys
from common.messages import ENCODING, JointCommand
from hybrid_arm.testing.stack import client_session
endpoint, start = sys.argv[1], json.loads(sys.argv[2])
speed, lead_s = float(sys.argv[3]), float(sys.argv[4])
keys = Keys()
session = client_session(endpoint)
token = session.liveliness().declare_token(keys.alive("trajectory"))
pub = session.declare_publisher(keys.cmd_joints, encoding=ENCODING)
seq, first, next_send = 0, None, time.monotonic()
print("ready", flush=True)
while True:
    stamp_s = time.time() + lead_s
    first = stamp_s if first is None else first
    position = list(start)
    position[2] += speed * (stamp_s - first)
    seq += 1
    pub.put(JointCommand(stamp_ns=int(stamp_s * 1e9), seq=seq, position=position,
                         velocity=[0.0, 0.0, speed, 0.0, 0.0, 0.0]).to_bytes(), encoding=ENCODING)
    next_send += 0.01
    time.sleep(max(0.0, next_send - time.monotonic()))
"""


class Arrivals:
    """arm/state/joints and the watched tokens' DELETEs, with their arrival times."""

    def __init__(self, session: zenoh.Session):
        self.cond = threading.Condition()
        self.states: list[tuple[int, JointState]] = []
        self.deletes: list[tuple[int, str]] = []
        self.subs = [
            session.declare_subscriber(KEYS.state_joints, self._on_state),
            session.liveliness().declare_subscriber(KEYS.alive("*"), self._on_token),
        ]

    def _on_state(self, sample: zenoh.Sample) -> None:
        t = time.perf_counter_ns()
        with self.cond:
            self.states.append((t, JointState.from_bytes(sample.payload.to_bytes())))
            del self.states[:-2000]
            self.cond.notify_all()

    def _on_token(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            t = time.perf_counter_ns()
            with self.cond:
                self.deletes.append((t, str(sample.key_expr)))
                self.cond.notify_all()

    def wait(self, first, what: str):
        """The first non-None `first()` (called under the lock), or RuntimeError naming `what`."""
        with self.cond:
            if not self.cond.wait_for(first, WAIT_S):
                raise RuntimeError(f"no {what} within {WAIT_S:g} s")
            return first()

    def first_stopped(self, since: int):
        return next((t for t, s in self.states if t >= since and OE not in s.drive_state), None)

    def first_delete(self, since: int, service: str):
        return next((t for t, k in self.deletes if t >= since and k.endswith(f"/{service}")), None)

    def latest(self) -> JointState:
        with self.cond:
            return self.states[-1][1]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


def _stand_in(ep: str, code: str, *args: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", code, ep, *args], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    if proc.stdout.readline().strip() != "ready":
        raise RuntimeError(f"the stand-in {args} did not start")
    return proc


def _kill_and_time(proc: subprocess.Popen, arrivals: Arrivals, service: str) -> tuple[float, float]:
    """SIGKILL; (kill -> the token's DELETE here, kill -> first quick-stopped state) in ms."""
    t_kill = time.perf_counter_ns()
    os.kill(proc.pid, signal.SIGKILL)
    t_stop = arrivals.wait(lambda: arrivals.first_stopped(t_kill), "quick-stopped state")
    t_delete = arrivals.wait(
        lambda: arrivals.first_delete(t_kill, service), f"DELETE of {service}'s token"
    )
    proc.wait()
    return (t_delete - t_kill) / 1e6, (t_stop - t_kill) / 1e6


def _at_rest(session, ep: str, arrivals: Arrivals) -> tuple[float, float]:
    recover_bridge(session, KEYS)
    proc = _stand_in(ep, TOKEN_HOLDER, "supervisor")
    wait_alive(session, KEYS.alive("supervisor"))
    return _kill_and_time(proc, arrivals, "supervisor")


def _mid_move(session, ep: str, arrivals: Arrivals, direction: float) -> tuple[float, float]:
    recover_bridge(session, KEYS)
    start = arrivals.latest().position
    proc = _stand_in(ep, STREAMER, json.dumps(list(start)), str(direction * SPEED), str(LEAD_S))
    arrivals.wait(
        lambda: next(
            (t for t, s in arrivals.states[-5:] if abs(s.velocity[2] - direction * SPEED) < 0.02),
            None,
        ),
        "joint1 following",
    )
    return _kill_and_time(proc, arrivals, "trajectory")


def _summary(values: list[float]) -> dict:
    a = np.asarray(values)
    return {
        "median_ms": float(np.median(a)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "n": len(values),
    }


def run() -> dict:
    out: dict = {}
    logdir = Path(tempfile.mkdtemp(prefix="death_to_stop-"))
    with router_session() as (ep, _router), client_session(ep) as session:
        bridge = start_module("services.motor_bridge", ep, "--sim", log_path=logdir / "bridge.log")
        arrivals = None
        try:
            wait_alive(session, KEYS.alive("motor_bridge"), proc=bridge)
            arrivals = Arrivals(session)
            arrivals.wait(lambda: len(arrivals.states) > 100 or None, "bridge states")
            with progress() as bar:
                for case, one in (
                    ("at_rest", lambda k: _at_rest(session, ep, arrivals)),
                    (
                        "mid_move",
                        lambda k: _mid_move(session, ep, arrivals, 1.0 if k % 2 else -1.0),
                    ),
                ):
                    task = bar.add_task(f"kills {case.replace('_', ' ')}", total=KILLS)
                    pairs = []
                    for k in range(KILLS):
                        pairs.append(one(k))
                        bar.advance(task)
                    deletes, stops = zip(*pairs)
                    out[case] = {
                        "delete": _summary(deletes),
                        "stop": _summary(stops),
                        "bridge_share": _summary([s - d for d, s in pairs]),
                    }
        finally:
            if arrivals is not None:
                arrivals.close()
            stop_process(bridge)
    _report(out)
    return out


def _report(out: dict) -> None:
    for case, r in out.items():
        d, s, b = r["delete"], r["stop"], r["bridge_share"]
        log.info(
            "%s (%d kills): kill -> quick-stopped state median %.1f ms, p99 %.1f ms, max %.1f ms "
            "(target p99 <= %g ms: %s); kill -> Zenoh's DELETE (baseline) median %.1f, p99 %.1f, "
            "max %.1f ms; "
            "the bridge's share median %.1f, p99 %.1f ms",
            case,
            s["n"],
            s["median_ms"],
            s["p99_ms"],
            s["max_ms"],
            TARGET_MS,
            "met" if s["p99_ms"] <= TARGET_MS else "NOT met",
            d["median_ms"],
            d["p99_ms"],
            d["max_ms"],
            b["median_ms"],
            b["p99_ms"],
        )


def rows(r: dict) -> list[tuple[str, ...]]:
    out = []
    cases = (
        ("at_rest", "at rest (the supervisor killed)"),
        ("mid_move", "mid-move (the trajectory killed)"),
    )
    for case, what in cases:
        d, s, b = r[case]["delete"], r[case]["stop"], r[case]["bridge_share"]
        out += [
            (
                f"kill -> Zenoh's liveliness DELETE, {what} [baseline]",
                f"{fmt(d['median_ms'])} ms",
                f"{fmt(d['p99_ms'])} ms",
                f"max {fmt(d['max_ms'])} ms; {d['n']} kills",
                "",
                "",
            ),
            (
                f"kill -> first state with a quick-stopped drive, {what}",
                f"{fmt(s['median_ms'])} ms",
                f"{fmt(s['p99_ms'])} ms",
                f"max {fmt(s['max_ms'])} ms; the bridge's share (minus the DELETE) "
                f"median {fmt(b['median_ms'])} ms, p99 {fmt(b['p99_ms'])} ms",
                f"p99 <= {TARGET_MS:g} ms",
                met(s["p99_ms"] <= TARGET_MS),
            ),
        ]
    return out


if __name__ == "__main__":
    cli(run, "bench.death_to_stop")
