"""Every script in examples/ runs against the simulated stack, as a newcomer would run it."""

from __future__ import annotations

import csv
import os
import subprocess
import sys

import pytest

from tests.conftest import REPO, armctl_stack

pytestmark = pytest.mark.timeout(300)
EXAMPLES = REPO / "examples"


@pytest.fixture(scope="module")
def stack():
    with armctl_stack() as (ep, proc, lines):
        STACK_LINES[:] = [lines]
        yield ep


STACK_LINES: list = []


def _stack_faults() -> str:
    """The stack's warnings and errors so far, for a failure message."""
    lines = (line for line in STACK_LINES[0].all if " WARNING " in line or " ERROR " in line)
    return "".join(lines)[-3000:]


def run(example: str, ep: str, *extra: str) -> str:
    # this tree, installed or not
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / example), "--connect", ep, *extra],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=180,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
    )
    assert done.returncode == 0, done.stdout + done.stderr + "\nthe stack said:\n" + _stack_faults()
    return done.stdout


def test_every_example_is_tested():
    scripts = sorted(p.name for p in EXAMPLES.glob("[0-9]*.py"))
    assert scripts == sorted(EXPECTED), scripts


EXPECTED = {
    "01_ik_from_another_host.py": "solutions for",
    "02_joint_move_then_line.py": "line A -> B: succeeded",
    "04_hold_pose_with_odometry.py": "hold: cancelled",
    "05_fault_and_recover.py": "recovered: READY",
    "06_async_pick.py": "picked; tool at",
    "07_replay_into_a_test_service.py": "joint states replayed",
    "03_pick_sequence.py": "joint states",
}


@pytest.mark.parametrize("example", [e for e in EXPECTED if e != "03_pick_sequence.py"])
def test_example_runs(stack, example):
    assert EXPECTED[example] in run(example, stack)


def test_the_pick_streams_its_joints_to_csv(stack, tmp_path):
    path = tmp_path / "pick.csv"
    out = run("03_pick_sequence.py", stack, "--csv", str(path))
    assert "0 dropped" in out, out
    rows = list(csv.reader(path.open()))
    assert rows[0][0] == "stamp_ns" and len(rows) > 500  # a few seconds at 500 Hz
    stamps = [int(r[0]) for r in rows[1:]]
    assert stamps == sorted(stamps)
