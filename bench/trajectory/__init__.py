"""Benchmarks 6-9 (issue 4): trajectories on the simulated arm, end to end through Zenoh.

Every case starts its own `armctl up --sim` on a free loopback port, as a user would, enables the
simulated drives and talks to the stack from a client-mode session, as armctl does. It records
arm/state/joints (measured, stamped at the bridge's cycle), arm/cmd/joints (the stream's setpoints,
stamped for the time they apply), arm/motion/status, arm/fault and arm/bridge/stats; the 500 Hz
topics are kept raw with their arrival time and decoded after the run.

- tracking: the paper's tracking test. A joint goal to A, then a linear goal A -> B (speed_scale
  1.0, and 0.3 like a careful harvesting move); the end point (FK) against the straight segment.
- target_latency: goal request -> the first setpoint of that goal at this client, from rest, with
  an echo queryable on the same router as the transport's baseline, interleaved.
- peak_speed: a long linear move along the rail; peak commanded and measured end-point speed.
- hold_pose: the end point held in the world while the base moves at 0.2 m/s.

    python -m bench.trajectory --case NAME [--json FILE]      (or: python -m bench --only NAME)

Figures go to docs/figures/ (tracking_path.png, tracking_speeds.png, hold_pose_error.png).

The modules: harness (the stack, the Recorder, goals and runs), series (recorded streams as
arrays), tracking, latency, peak_speed, hold_pose (one case each), plots, report (a case's run
and its table rows).
"""

from bench.trajectory.harness import (
    CASES,
    KEYS,
    ROOT,
    TOOL,
    A,
    B,
    Recorder,
    arm_session,
    enable_drives,
    recover,
    sim_stack,
    stack_warnings,
)
from bench.trajectory.report import rows, run

__all__ = [
    "A",
    "B",
    "CASES",
    "KEYS",
    "ROOT",
    "TOOL",
    "Recorder",
    "arm_session",
    "enable_drives",
    "recover",
    "rows",
    "run",
    "sim_stack",
    "stack_warnings",
]
