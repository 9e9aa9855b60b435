"""`armctl move reach X Y Z [--pitch DEG [--roll DEG] | --rpy R P Y | --quat X Y Z W]
[--approach MM]` (issue 16 item 6): the goal request it builds (SI), and bad input refused
with the flag named before anything is sent. Pure: no router, no stack."""

from __future__ import annotations

import math

import pytest

import armctl.cli as cli
from armctl.motion_cmd import goal_request
from common.errors import ArmError
from common.messages import MotionGoal


def parse(*line: str):
    return cli.build_parser().parse_args(["move", "reach", *line])


def test_position_and_pitch_in_human_units_become_the_contracts_goal():
    goal = goal_request(parse("900", "250", "300", "--pitch", "30", "--approach", "80"))
    assert goal["type"] == "reach"
    assert goal["position"] == pytest.approx([0.9, 0.25, 0.3])
    assert goal["pitch"] == pytest.approx(math.radians(30))
    assert goal["approach"] == pytest.approx(0.08)
    assert "orientation" not in goal and "roll" not in goal
    MotionGoal.from_dict(goal)  # what the service takes


def test_roll_goes_with_pitch_and_rpy_or_quat_give_an_orientation():
    goal = goal_request(parse("900", "250", "300", "--pitch", "0", "--roll", "-90"))
    assert goal["roll"] == pytest.approx(-math.pi / 2)
    for flags in (["--rpy", "0", "90", "0"], ["--quat", "0", "0", "0", "2"]):
        goal = goal_request(parse("900", "250", "300", *flags))
        assert "pitch" not in goal and len(goal["orientation"]) == 4
        assert math.fsum(v * v for v in goal["orientation"]) == pytest.approx(1.0)
        assert goal["approach"] == 0.0
        MotionGoal.from_dict(goal)


@pytest.mark.parametrize(
    "line, flag",
    [
        (["900", "250", "300", "--rpy", "0", "0", "0", "--roll", "10"], "--roll"),
        (["900", "250", "300", "--pitch", "95"], "--pitch"),
        (["900", "250", "300", "--pitch", "nan"], "--pitch"),
        (["900", "250", "300", "--pitch", "0", "--roll", "200"], "--roll"),
        (["900", "250", "300", "--pitch", "0", "--approach", "-5"], "--approach"),
        (["900", "250", "300", "--pitch", "0", "--approach", "inf"], "--approach"),
        (["900", "250", "300", "--pitch", "0", "--speed-scale", "0"], "--speed-scale"),
    ],
)
def test_bad_input_names_the_flag(line, flag):
    with pytest.raises(ArmError, match=f"^{flag}: "):
        goal_request(parse(*line))


@pytest.mark.parametrize(
    "line",
    [
        ["900", "250", "300"],  # no orientation at all
        ["900", "250", "300", "--pitch", "0", "--rpy", "0", "0", "0"],  # two of them
        ["900", "250", "--pitch", "0"],  # a coordinate missing
    ],
)
def test_a_command_line_argparse_refuses_exits_2(line, capsys):
    with pytest.raises(SystemExit) as exit_:
        parse(*line)
    assert exit_.value.code == 2


def test_the_plan_is_printed_in_mm_and_degrees():
    from armctl.motion_cmd import _describe_plan
    from common.messages import ReachPlanInfo

    solution = (0.25, 0.5, 0.1, -0.2, math.pi / 2, 0.0)
    ducked = ReachPlanInfo(solution=solution, ducked=True, clearance=0.0312, duration=3.1)
    text = _describe_plan(ducked)
    assert text.startswith("plan: ducks under an obstacle (the split), clearance 31.2 mm, 3.10 s")
    assert "slider1 250.00 mm" in text and "joint3 90.000 deg" in text
    free = ReachPlanInfo(solution=solution, ducked=False, clearance=None, duration=1.0)
    assert "no duck, no obstacle, 1.00 s" in _describe_plan(free)
