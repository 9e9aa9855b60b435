"""Regenerate the logs in tests/data/ from the simulated arm:

    .venv/bin/python -m tests.data.record_logs

`armctl up --sim --record`, then a scripted session from a client: enable, a joint move, the
paper's linear move A->B with a cancel in the middle, a move back, an emergency stop during
motion, release, reset and enable again. The replay tests (tests/test_replay_regression.py)
feed this log's inputs to the trajectory's and the supervisor's pure cores.
"""

from __future__ import annotations

import logging
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import zenoh

from armctl.client import query
from common.keys import Keys
from common.messages import ModeState, MotionStatus, SupervisorLog
from common.session import session_config
from tests.conftest import ARMCTL, REPO, Lines, endpoint, free_port, stop_process
from tests.test_trajectory_service import A, B, pose_joints

OUT = Path(__file__).resolve().parent / "session.mcap"
KEYS = Keys("arm")
log = logging.getLogger("record_logs")


class Follow:
    def __init__(self, session):
        self.cond, self.statuses, self.mode, self.finished = threading.Condition(), [], None, []
        self.subs = [
            session.declare_subscriber(KEYS.motion_status, self._status),
            session.declare_subscriber(KEYS.mode, self._mode),
            session.declare_subscriber(KEYS.log_supervisor, self._supervisor),
        ]

    def _supervisor(self, s):
        with self.cond:
            entry = SupervisorLog.from_bytes(s.payload.to_bytes())
            if entry.event == "finish":
                self.finished.append(entry.request)
                self.cond.notify_all()

    def _status(self, s):
        with self.cond:
            self.statuses.append(MotionStatus.from_bytes(s.payload.to_bytes()))
            self.cond.notify_all()

    def _mode(self, s):
        with self.cond:
            self.mode = ModeState.from_bytes(s.payload.to_bytes()).mode
            self.cond.notify_all()

    def wait(self, predicate, timeout_s=30.0, what=""):
        with self.cond:
            if not self.cond.wait_for(predicate, timeout_s):
                raise TimeoutError(f"timed out waiting for {what}")

    def progress(self, goal_id, at_least):
        self.wait(
            lambda: any(s.goal_id == goal_id and s.progress >= at_least for s in self.statuses),
            what=f"{goal_id} at {at_least:.0%}",
        )

    def end(self, goal_id):
        ends = ("succeeded", "aborted", "cancelled")
        self.wait(
            lambda: any(s.goal_id == goal_id and s.state in ends for s in self.statuses),
            what=f"end of {goal_id}",
        )


def scenario(session) -> None:
    follow = Follow(session)
    mode = lambda request: query(session, KEYS.mode_request, {"request": request}, 15.0)["mode"]  # noqa: E731
    goal = lambda request: query(session, KEYS.motion_goal, request, 10.0)["goal_id"]  # noqa: E731
    assert mode("enable") == "READY"
    follow.end(goal({"type": "joint", "joints": pose_joints(A).tolist(), "speed_scale": 0.5}))
    line = goal({"type": "linear", "position": B.tolist(), "speed_scale": 0.3})
    follow.progress(line, 0.4)
    query(session, KEYS.motion_cancel, {"goal_id": line}, 10.0)
    follow.end(line)
    back = goal({"type": "linear", "position": A.tolist(), "speed_scale": 0.3})
    follow.progress(back, 0.3)
    assert mode("estop") == "ESTOP"
    follow.wait(lambda: "estop" in follow.finished, what="the emergency stop's actions")
    assert mode("release") == "FAULT"
    assert mode("reset") == "OFF"
    assert mode("enable") == "READY"
    follow.end(goal({"type": "joint", "joints": pose_joints(A).tolist(), "speed_scale": 0.5}))


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    ep = endpoint(free_port())
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.Popen(
            [*ARMCTL, "up", "--sim", "--listen", ep, "--record", tmp],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        lines = Lines(proc)
        try:
            lines.wait_for("stack up", 60)
            with zenoh.open(session_config(connect=[ep], mode="client")) as session:
                scenario(session)
        finally:
            stop_process(proc, 30.0)
        files = sorted(Path(tmp).glob("*.mcap"))
        if len(files) != 1:
            log.error("expected one recorded file, got %s", files)
            return 1
        shutil.copy(files[0], OUT)
    log.info("wrote %s (%d kB)", OUT.relative_to(REPO), OUT.stat().st_size // 1000)
    return 0


if __name__ == "__main__":
    sys.exit(main())
