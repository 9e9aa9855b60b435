"""python -m bench.supervisor: how fast a lost service stops the drives, and a lost link is seen.

On `armctl up --sim`, with the drives enabled (READY):
- KILLS times, SIGKILL the kinematics service (armctl up restarts it) and time from the kill
  to the first arm/state/joints with a drive no longer OPERATION ENABLED (the quick stop has
  reached the drives), and to the supervisor's FAULT on arm/mode. Baseline in the same run:
  an echo queryable's round trip through the same router (the supervisor's quick stop is one
  query to the bridge), and the bridge's cycle (2 ms: a command waits for the next cycle).
- MOVING_KILLS times, the same in the middle of a joint move at speed_scale 0.3: the end
  point's travel from the kill to standstill.
- FREEZES times, SIGSTOP the kinematics service (its TCP link stays open but silent, as with
  a cut cable or a frozen host) and time to the supervisor's FAULT; against the lease
  configured in common/session.py and Zenoh's default 10 s.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from armctl.client import query
from bench._util import cli, kinematics, progress
from bench.trajectory import KEYS, Recorder, enable_drives, recover, sim_stack, stack_warnings
from common.messages import ENCODING, JointState, ModeState
from common.session import LEASE_MS, ZENOH_DEFAULT_LEASE_MS, session_config

log = logging.getLogger("bench.supervisor")
KILLS, MOVING_KILLS, FREEZES, ECHOES = 20, 5, 5, 200
TARGET_STOP_MS, TARGET_LINK_MS = 20.0, 500.0
ENABLED = "OPERATION ENABLED"
PROFILE_TITLE = "supervisor"


class Modes:
    """arm/mode with its arrival time."""

    def __init__(self, session):
        self.cond = threading.Condition()
        self.seen: list[tuple[int, ModeState]] = []
        self.sub = session.declare_subscriber(KEYS.mode, self._on)

    def _on(self, sample):
        with self.cond:
            self.seen.append(
                (time.perf_counter_ns(), ModeState.from_bytes(sample.payload.to_bytes()))
            )
            self.cond.notify_all()

    def wait(self, predicate, since: int, timeout_s: float) -> int | None:
        """perf_counter_ns of the first mode after `since` matching predicate."""

        def first():
            return next((t for t, m in self.seen if t >= since and predicate(m)), None)

        with self.cond:
            self.cond.wait_for(lambda: first() is not None, timeout_s)
            return first()


def armctl_up_pid(ep: str) -> int:
    """The `armctl up` listening on `ep` (sim_stack does not hand out its process)."""
    for p in Path("/proc").iterdir():
        try:
            cmdline = (p / "cmdline").read_bytes().split(b"\0") if p.name.isdigit() else []
        except OSError:
            continue
        if b"up" in cmdline and ep.encode() in cmdline and any(b"armctl" in c for c in cmdline):
            return int(p.name)
    raise RuntimeError(f"no armctl up on {ep}")


def child_pid(up_pid: int, module: str) -> int:
    for pid in Path(f"/proc/{up_pid}/task/{up_pid}/children").read_text().split():
        if module.encode() in Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0"):
            return int(pid)
    raise RuntimeError(f"no child of armctl up runs {module}")


def first_stopped_state(rec: Recorder, since: int, timeout_s: float = 5.0) -> int | None:
    deadline = time.monotonic() + timeout_s
    i = next((k for k in range(len(rec.states) - 1, -1, -1) if rec.states[k][0] < since), -1) + 1
    while time.monotonic() < deadline:
        while i < len(rec.states):
            t, raw = rec.states[i]
            if t >= since and ENABLED not in JointState.from_bytes(raw).drive_state:
                return t
            i += 1
        time.sleep(0.005)
    return None


def standstill(rec: Recorder, timeout_s: float = 3.0) -> tuple:
    """The joint positions once every axis reports under 1 mm/s (or rad/s)."""
    deadline = time.monotonic() + timeout_s
    while True:
        state = JointState.from_bytes(rec.states[-1][1])
        if max(map(abs, state.velocity)) < 1e-3 or time.monotonic() > deadline:
            return state.position
        time.sleep(0.01)


def echo_round_trips(session, ep: str) -> list[int]:
    with zenoh.open(session_config(connect=[ep], mode="client")) as server:
        q = server.declare_queryable(
            "bench/echo", lambda query_: query_.reply(query_.key_expr, b"x")
        )
        out = []
        try:
            for _ in range(ECHOES):
                t0 = time.perf_counter_ns()
                list(session.get("bench/echo", payload=b"x", encoding=ENCODING, timeout=2.0))
                out.append(time.perf_counter_ns() - t0)
        finally:
            q.undeclare()
    return out


def run() -> dict:
    os.environ["ARM_UP_RESTART_LIMIT"] = str(
        10 * (KILLS + MOVING_KILLS + FREEZES)
    )  # armctl up gives up at 5
    kin = kinematics()
    out: dict = {
        "notes": [],
        "stop_ms": [],
        "fault_ms": [],
        "moving_stop_ms": [],
        "travel_mm": [],
        "freeze_ms": [],
    }
    with (
        sim_stack() as (ep, lines),
        zenoh.open(session_config(connect=[ep], mode="client")) as session,
    ):
        up_pid = armctl_up_pid(ep)
        rec, modes = Recorder(session), Modes(session)
        try:
            out["echo_ns"] = echo_round_trips(session, ep)
            enable_drives(session, rec, out["notes"])
            with progress() as bar:
                task = bar.add_task("kills at rest", total=KILLS)
                for _ in range(KILLS):
                    since = time.perf_counter_ns()
                    os.kill(child_pid(up_pid, "services.kinematics"), signal.SIGKILL)
                    stopped = first_stopped_state(rec, since)
                    fault = modes.wait(lambda m: m.mode == "FAULT", since, 5.0)
                    if stopped is not None:
                        out["stop_ms"].append((stopped - since) / 1e6)
                    if fault is not None:
                        out["fault_ms"].append((fault - since) / 1e6)
                    recover(session, rec, out["notes"], wait_services=True)
                    bar.advance(task)
                task = bar.add_task("kills mid-move", total=MOVING_KILLS)
                for k in range(MOVING_KILLS):
                    q0 = JointState.from_bytes(rec.states[-1][1]).position
                    target = np.array(q0) + (1 if k % 2 == 0 else -1) * np.array(
                        [0.2, 0.2, 0.3, -0.2, 0.2, 0.0]
                    )
                    query(
                        session,
                        KEYS.motion_goal,
                        {"type": "joint", "joints": target.tolist(), "speed_scale": 0.3},
                        10,
                    )
                    time.sleep(0.6)  # into the move: about half way at this speed
                    since = time.perf_counter_ns()
                    at_kill = JointState.from_bytes(rec.states[-1][1]).position
                    os.kill(child_pid(up_pid, "services.kinematics"), signal.SIGKILL)
                    stopped = first_stopped_state(rec, since)
                    if stopped is not None:
                        out["moving_stop_ms"].append((stopped - since) / 1e6)
                    at_rest = standstill(rec)
                    out["travel_mm"].append(
                        float(
                            np.linalg.norm(
                                kin.fk(np.array(at_rest))[0][0] - kin.fk(np.array(at_kill))[0][0]
                            )
                            * 1000
                        )
                    )
                    recover(session, rec, out["notes"], wait_services=True)
                    bar.advance(task)
                task = bar.add_task("frozen links", total=FREEZES)
                for _ in range(FREEZES):
                    pid = child_pid(up_pid, "services.kinematics")
                    since = time.perf_counter_ns()
                    os.kill(pid, signal.SIGSTOP)
                    fault = modes.wait(
                        lambda m: m.mode == "FAULT" and "kinematics" in m.reason, since, 15.0
                    )
                    os.kill(pid, signal.SIGKILL)
                    os.kill(pid, signal.SIGCONT)
                    if fault is not None:
                        out["freeze_ms"].append((fault - since) / 1e6)
                    recover(session, rec, out["notes"], wait_services=True)
                    bar.advance(task)
        except (TimeoutError, RuntimeError) as exc:
            out["gave_up"] = f"{type(exc).__name__}: {exc}"
            out["notes"].append(out["gave_up"])
        finally:
            rec.close()
        out["stack_log"] = stack_warnings(lines)
    out["lease_ms"] = LEASE_MS
    return out


def _stat(values, unit: str = "ms") -> tuple[str, str]:
    if not values:
        return "-", "-"
    a = np.asarray(values, float)
    return f"{np.median(a):.1f} {unit}", f"{np.max(a):.1f} {unit} (max, n={len(a)})"


def rows(r: dict) -> list[tuple[str, ...]]:
    echo = np.asarray(r.get("echo_ns") or [0], float) / 1e6
    echo_note = (
        f"echo query p50 {np.median(echo):.2f} / p99 {np.percentile(echo, 99):.2f} ms; "
        "bridge cycle 2 ms"
    )
    stop_med = np.median(r["stop_ms"]) if r["stop_ms"] else float("nan")
    out = [
        (
            "kill -> drives quick-stopped (at rest)",
            *_stat(r["stop_ms"]),
            f"{echo_note}; ratio to echo p50 {stop_med / max(np.median(echo), 1e-9):.1f}x",
            f"<= {TARGET_STOP_MS:g} ms",
            "met" if r["stop_ms"] and max(r["stop_ms"]) <= TARGET_STOP_MS else "not met",
        ),
        ("kill -> FAULT on arm/mode", *_stat(r["fault_ms"]), "", "", ""),
        (
            "kill -> drives quick-stopped (mid-move)",
            *_stat(r["moving_stop_ms"]),
            "speed_scale 0.3",
            "",
            "",
        ),
        (
            "end-point travel after the kill (mid-move)",
            *_stat(r["travel_mm"], "mm"),
            "to standstill",
            "",
            "",
        ),
        (
            "frozen link (SIGSTOP) -> FAULT",
            *_stat(r["freeze_ms"]),
            f"lease {r['lease_ms']} ms; Zenoh's default {ZENOH_DEFAULT_LEASE_MS} ms",
            f"<= {TARGET_LINK_MS:g} ms",
            "met" if r["freeze_ms"] and max(r["freeze_ms"]) <= TARGET_LINK_MS else "not met",
        ),
    ]
    if r.get("gave_up"):
        out.append(("gave up", r["gave_up"], "", "", "", ""))
    return out


if __name__ == "__main__":
    cli(run, "bench.supervisor")
