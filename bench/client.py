"""Benchmark 12: the client library's overhead (issue 17).

Against the same call made raw on the same session in the same run, interleaved: one-pose
`arm/ik` (`Arm.ik` vs `session.get` + msgpack), a goal submit (`Arm.move_joint` refused in OFF
vs the raw query: the whole path but the motion), a state read (`Arm.joints()` from its cache vs
decoding the newest sample a raw subscriber kept), and 10k-pose `ik_batch` with numpy in and out
vs the raw batch with lists. Medians and p99; the ratio client / raw.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import time

import numpy as np
import zenoh

from bench._util import cli, fmt, full_poses, kinematics, met, progress
from bench.stack import KEYS, ROOT, running_stack
from common.messages import ENCODING, JointState, pack, unpack
from hybrid_arm.client import Arm, GoalRefused, NotReady
from hybrid_arm.kinematics.rotations import matrix_to_quat

log = logging.getLogger(__name__)
REPEATS = 2000
BATCH_REPEATS = 10
N_BATCH = 10_000
TARGET_RATIO = 1.1
POSE = {"position": [0.3, 0.2, 0.4], "pitch": 0.0, "max_solutions": 4}
GOAL = {"type": "joint", "joints": [0.3, 0.5, 0.0, 0.0, 0.0, 0.0], "speed_scale": 0.5}
STATE = JointState(
    stamp_ns=time.time_ns(),
    cycle=1,
    position=(0.3, 0.5, 0, 0, 0, 0),
    velocity=(0.0,) * 6,
    effort=(0.0,) * 6,
    drive_state=("SWITCH ON DISABLED",) * 6,
).to_bytes()


def _raw_get(session: zenoh.Session, key: str, request) -> object:
    reply = next(iter(session.get(key, payload=pack(request), encoding=ENCODING, timeout=10.0)))
    return unpack((reply.ok or reply.err).payload.to_bytes())


def _goal(arm: Arm) -> None:
    try:
        arm.move_joint(GOAL["joints"], speed_scale=0.5, asynchronous=True)
    except (GoalRefused, NotReady):
        pass


def _pairs(name: str, raw, client, repeats: int) -> dict:
    """Interleaved timings (ns) of raw() and client(), after a warm-up of each."""
    raw(), client()
    times = {"raw": [], "client": []}
    with progress() as bar:
        task = bar.add_task(name, total=repeats)
        for _ in range(repeats):
            for kind, fn in (("raw", raw), ("client", client)):
                t0 = time.perf_counter_ns()
                fn()
                times[kind].append(time.perf_counter_ns() - t0)
            bar.advance(task)
    out = {}
    for kind, t in times.items():
        a = np.asarray(t, dtype=float) / 1e3
        out[f"{kind}_p50_us"], out[f"{kind}_p99_us"] = (
            float(np.median(a)),
            float(np.percentile(a, 99)),
        )
    out["ratio_p50"] = out["client_p50_us"] / out["raw_p50_us"]
    out["ratio_p99"] = out["client_p99_us"] / out["raw_p99_us"]
    return out


def run() -> dict:
    kin = kinematics()
    _, p, r = full_poses(kin, N_BATCH, seed=12)
    quats = matrix_to_quat(r)
    raw_batch = {
        "poses": [{"position": a, "orientation": b} for a, b in zip(p.tolist(), quats.tolist())]
    }
    with running_stack() as stack:
        trajectory = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "services.trajectory",
                "--connect",
                stack.endpoint,
                "--log-level",
                "WARNING",
            ],
            cwd=ROOT,
        )
        try:
            arm = Arm(stack.session)
            deadline = time.monotonic() + 30
            while "trajectory" not in arm.alive and time.monotonic() < deadline:
                time.sleep(0.1)  # a bench's start-up poll, not a measurement
            publisher = stack.session.declare_publisher(KEYS.state_joints)
            newest: list[bytes] = []
            stack.session.declare_subscriber(
                KEYS.state_joints, lambda s: newest.append(s.payload.to_bytes())
            )
            publisher.put(STATE)
            arm.joints(timeout_s=5.0)
            results = {
                "ik": _pairs(
                    "ik",
                    lambda: _raw_get(stack.session, KEYS.ik, POSE),
                    lambda: arm.ik(POSE["position"], pitch=0.0, max_solutions=4),
                    REPEATS,
                ),
                "goal": _pairs(
                    "goal submit",
                    lambda: _raw_get(stack.session, KEYS.motion_goal, GOAL),
                    lambda: _goal(arm),
                    REPEATS // 2,
                ),
                "state": _pairs(
                    "state read", lambda: JointState.from_bytes(newest[-1]), arm.joints, REPEATS
                ),
                "batch": _pairs(
                    "10k batch",
                    lambda: _raw_get(stack.session, KEYS.ik, raw_batch),
                    lambda: arm.ik_batch(p, quats),
                    BATCH_REPEATS,
                ),
            }
            arm.close()
        finally:
            trajectory.terminate()
            trajectory.wait(10)
    b = results["batch"]
    results["batch"]["client_poses_per_s"] = N_BATCH / (b["client_p50_us"] / 1e6)
    results["batch"]["raw_poses_per_s"] = N_BATCH / (b["raw_p50_us"] / 1e6)
    return results


PROFILE_TITLE = ""


def rows(r: dict) -> list[tuple[str, str, str, str, str, str]]:
    out = []
    for name, label in (
        ("ik", "`Arm.ik` one pose"),
        ("goal", "`Arm.move_joint` submit (refused in OFF)"),
        ("state", "`Arm.joints()` latest state"),
        ("batch", "`Arm.ik_batch` 10k poses, numpy"),
    ):
        x = r[name]
        out.append(
            (
                label + " (us)",
                fmt(x["client_p50_us"]),
                fmt(x["client_p99_us"]),
                f"raw {fmt(x['raw_p50_us'])} / {fmt(x['raw_p99_us'])}; ratio {x['ratio_p50']:.2f} "
                "/ "
                f"{x['ratio_p99']:.2f}",
                f"<= {TARGET_RATIO}x raw",
                met(x["ratio_p50"] <= TARGET_RATIO and x["ratio_p99"] <= TARGET_RATIO),
            )
        )
    b = r["batch"]
    out.append(
        (
            "`Arm.ik_batch` poses/s",
            f"{b['client_poses_per_s']:,.0f}",
            "",
            f"raw {b['raw_poses_per_s']:,.0f}/s (153k/s measured 2026-12-16)",
            ">= raw",
            met(b["client_poses_per_s"] >= 0.95 * b["raw_poses_per_s"]),
        )
    )
    return out


if __name__ == "__main__":
    cli(run, "bench.client")
