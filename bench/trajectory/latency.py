"""Benchmark 7: goal request -> first setpoint at this client, against an echo on the same "
"router."""

from __future__ import annotations

import logging
import time

import numpy as np
import zenoh

from armctl.client import query
from bench._util import kinematics, progress
from bench.trajectory.harness import (
    ECHO_KEY,
    ECHO_PER_GOAL,
    END_MARGIN_S,
    IDLE_S,
    KEYS,
    LATENCY_SPEED,
    LATENCY_STEP_RAD,
    N_LATENCY,
    REPLY_TIMEOUT_S,
    TOOL,
    A,
    Recorder,
    Run,
    arm_session,
    faulted,
    giving_up,
    go_to,
    recover,
    stack_summary,
    wait_until,
)
from common.messages import ENCODING, JointCommand
from common.session import session_config

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------- 7. target latency
def echo_round_trips(session: zenoh.Session, request: dict, n: int) -> list[int]:
    """ns of n round trips to the echo queryable, through the same `query` as the goals."""
    out = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        query(session, ECHO_KEY, request, REPLY_TIMEOUT_S)
        out.append(time.perf_counter_ns() - t0)
    return out


def wait_idle(rec: Recorder) -> None:
    """Until no setpoint has arrived for IDLE_S (the stream's tail is over: the arm at rest)."""
    wait_until(
        lambda: not rec.setpoints or time.perf_counter_ns() - rec.setpoints[-1][0] > IDLE_S * 1e9,
        5.0,
        "the setpoint stream to go idle",
    )


def one_latency(
    session: zenoh.Session, rec: Recorder, request: dict
) -> tuple[int, int, Run | None]:
    """(request -> first new setpoint at this client, request -> reply) in ns, and the goal."""
    last_seq = JointCommand.from_bytes(rec.setpoints[-1][1]).seq if rec.setpoints else -1
    i_cmd, i_state, i_fault, sent = (
        len(rec.setpoints),
        len(rec.states),
        len(rec.faults),
        time.time_ns(),
    )
    t0 = time.perf_counter_ns()
    reply = query(session, KEYS.motion_goal, request, REPLY_TIMEOUT_S)
    t_reply = time.perf_counter_ns()
    if not reply.get("goal_id"):
        return -1, t_reply - t0, Run(request, reply, None, sent, slice(0), slice(0), [])
    status = rec.final(reply["goal_id"], reply["duration"] + END_MARGIN_S)
    first = next(
        (a for a, p in rec.setpoints[i_cmd:] if JointCommand.from_bytes(p).seq > last_seq), None
    )
    run = Run(
        request,
        reply,
        status,
        sent,
        slice(i_state, len(rec.states)),
        slice(i_cmd, len(rec.setpoints)),
        rec.faults[i_fault:],
    )
    return (first - t0 if first is not None else -1), t_reply - t0, run


def _echo_responder(ep: str):
    """A second client session on the same router with a trivial echo queryable."""
    session = zenoh.open(session_config(connect=[ep], mode="client"))
    queryable = session.declare_queryable(
        ECHO_KEY,
        lambda q: q.reply(
            q.key_expr, q.payload.to_bytes() if q.payload is not None else b"", encoding=ENCODING
        ),
    )
    return session, queryable


def _latency_loop(
    session: zenoh.Session,
    rec: Recorder,
    poses: list[np.ndarray],
    n: int,
    notes: list[str],
    samples: dict[str, list[int]],
) -> None:
    """n joint goals from rest, alternating between the poses, each after ECHO_PER_GOAL echoes;
    appends to samples["latency"], ["reply"], ["echo"] (ns)."""
    with progress() as bar:
        task = bar.add_task(f"goal -> first setpoint, {n} goals", total=n)
        for k in range(n):
            request = {
                "type": "joint",
                "joints": poses[(k + 1) % 2].tolist(),
                "speed_scale": LATENCY_SPEED,
            }
            wait_idle(rec)
            samples["echo"] += echo_round_trips(session, request, ECHO_PER_GOAL)
            first, reply_ns, run = one_latency(session, rec, request)
            samples["latency"].append(first)
            samples["reply"].append(reply_ns)
            if not run.ok:
                notes.append(f"goal {k}: {run.outcome()}")
                if faulted(run):
                    recover(session, rec, notes)
            bar.advance(task)


def target_latency(n: int = N_LATENCY) -> dict:
    kin = kinematics()
    qa = kin.ik_pose(A, TOOL).joints[0]
    poses = [qa, qa + np.array([0, 0, LATENCY_STEP_RAD, 0, 0, 0])]
    out: dict = {"case": "target_latency", "notes": [], "n": float(n)}
    samples: dict[str, list[int]] = {"latency": [], "reply": [], "echo": []}
    with giving_up(out), arm_session(out["notes"]) as (session, rec, lines, ep):
        echo_session, queryable = _echo_responder(ep)
        try:
            with giving_up(out):
                if not go_to(session, rec, qa, out["notes"]):
                    out["notes"].append("latency goals sent from wherever the arm stood")
                _latency_loop(session, rec, poses, n, out["notes"], samples)
        finally:
            queryable.undeclare()
            echo_session.close()
            out.update(stack_summary(rec, lines))
    return _latency_numbers(out, samples)


def _latency_numbers(out: dict, samples: dict[str, list[int]]) -> dict:
    latency = samples["latency"]
    seen = np.array([x for x in latency if x >= 0], float) / 1e6
    e, r = np.array(samples["echo"], float) / 1e6, np.array(samples["reply"], float) / 1e6
    for name, x in (("latency", seen), ("echo", e), ("reply", r)):
        if not len(x):
            out.update(
                {f"{name}_ms_{k}": float("nan") for k in ("p50", "p99", "max", "min")},
                **{f"{name}_n": 0.0},
            )
            continue
        out.update(
            {
                f"{name}_ms_p50": float(np.median(x)),
                f"{name}_ms_p99": float(np.percentile(x, 99)),
                f"{name}_ms_max": float(x.max()),
                f"{name}_ms_min": float(x.min()),
                f"{name}_n": float(len(x)),
            }
        )
    out["missed"] = float(sum(x < 0 for x in latency))
    out["ratio_p50"] = out["latency_ms_p50"] / out["echo_ms_p50"]
    out["ratio_p99"] = out["latency_ms_p99"] / out["echo_ms_p99"]
    return out
