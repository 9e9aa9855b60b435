"""The segmented PID: gains per range, bumpless switching, anti-windup, closed loop."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.core.pid import SegmentedPid

DT = 0.002  # 500 Hz


@pytest.fixture(scope="module")
def slider():
    return load_bridge_config().axes["slider1"]


def make(slider, max_velocity=1.5, **kw):
    return SegmentedPid.from_axis(slider, max_velocity, **kw)


@pytest.mark.parametrize(
    "error, k",
    [
        (0.004, 0),
        (0.010, 0),
        (-0.010, 0),
        (0.0101, 1),
        (-0.3, 1),
        (0.5, 1),
        (0.7, 2),
        (-1.2, 2),
        (1.5, 2),
    ],
)
def test_each_range_picks_its_gains(slider, error, k):
    pid = make(slider, max_velocity=100.0)
    out = pid.update(error, 0.0, 0.0, 0.2, DT)
    t = pid.last
    assert t.range_index == k
    assert t.p == pytest.approx(slider.pid_kp[k] * error)
    assert t.d == pytest.approx(-slider.pid_kd[k] * 0.2)
    assert t.i == pytest.approx(slider.pid_ki[k] * error * DT)
    assert out == pytest.approx(t.p + t.i + t.d)


def test_feed_forward_passes_through_and_output_saturates(slider):
    pid = make(slider)
    assert pid.update(0.5, 0.7, 0.5, 0.7, DT) == pytest.approx(0.7 - slider.pid_kd[0] * 0.7)
    assert make(slider).update(1.1, 0.0, 0.1, 0.0, DT) == 1.5
    assert make(slider).update(0.1, -1.0, 1.1, 0.0, DT) == -1.5


def test_no_derivative_kick_on_a_target_step(slider):
    pid = make(slider, max_velocity=100.0)
    pid.update(0.300, 0.0, 0.300, 0.0, DT)
    before = pid.last
    pid.update(0.305, 0.0, 0.300, 0.0, DT)  # target jumps 5 mm, the carriage has not moved
    assert pid.last.d == before.d == 0.0
    assert pid.last.output == pytest.approx(slider.pid_kp[0] * 0.005 + pid.last.i)


def test_velocity_from_positions_without_tpdo2(slider):
    pid = make(slider, max_velocity=100.0)
    pid.update(0.3, 0.0, 0.3, None, DT)
    pid.update(0.3, 0.0, 0.3 + 0.1 * DT, None, DT)  # moving at 0.1 m/s
    assert pid.last.d == pytest.approx(-slider.pid_kd[0] * 0.1)


@pytest.mark.parametrize("boundary", [0, 1])
def test_range_switch_is_bumpless(slider, boundary):
    """The carriage closes in at 0.1 m/s through a range bound. At the switch the output
    changes by less than 0.002 m/s (a normal cycle's change is kp v dt <= 0.0016 m/s), far
    below the step the new gains alone would cause; afterwards the handed-over step fades
    gradually, by at most naive * dt / blend_s per cycle."""
    r = slider.pid_ranges[boundary]
    pid = make(slider, max_velocity=100.0)
    v, target = 0.1, 1.0
    x = target - r - 50 * v * DT
    outputs, ranges = [], []
    for _ in range(100):
        outputs.append(pid.update(target, 0.0, x, v, DT))
        ranges.append(pid.last.range_index)
        x += v * DT
    switch = ranges.index(boundary)
    assert switch > 0 and ranges[switch - 1] == boundary + 1
    jumps = [abs(b - a) for a, b in zip(outputs, outputs[1:])]
    naive = abs(slider.pid_kp[boundary + 1] - slider.pid_kp[boundary]) * r
    assert naive >= 0.02
    assert jumps[switch - 1] < 0.002
    assert max(jumps) < naive * DT / pid.blend_s + 0.002


def test_bump_fades_to_the_new_gains(slider):
    pid = make(slider, max_velocity=100.0, blend_s=0.05)
    pid.update(1.0, 0.0, 1.0 - 0.6, 0.0, DT)  # range 2
    pid.update(1.0, 0.0, 1.0 - 0.4, 0.0, DT)  # range 1: bump takes the P step
    assert abs(pid.last.bump) == pytest.approx(
        abs(slider.pid_kp[2] - slider.pid_kp[1]) * 0.4, rel=0.05
    )
    for _ in range(round(0.5 / DT)):  # ten time constants
        pid.update(1.0, 0.0, 1.0 - 0.4, 0.0, DT)
    assert abs(pid.last.bump) < 1e-4 * 0.8


def simulate(
    pid, target, x, seconds, bias=0.0, tau=1 / (2 * math.pi * 30), max_plant_velocity=math.inf
):
    """A carriage under a CSV drive: the velocity loop follows the command with a first-order
    lag (30 Hz) and a constant velocity error `bias` (friction droop)."""
    v, xs = 0.0, []
    for _ in range(round(seconds / DT)):
        u = pid.update(target, 0.0, x, v, DT)
        v += (u - v) * DT / tau
        v_out = max(-max_plant_velocity, min(max_plant_velocity, v + bias))
        x += v_out * DT
        xs.append(x)
    return xs, v


def test_closed_loop_converges_without_steady_state_error(slider):
    pid = make(slider)
    bias = -0.005  # P alone would leave 0.005 / kp = 0.6 mm
    xs, v = simulate(pid, 0.8, 0.1, 30.0, bias=bias)
    assert abs(xs[-1] - 0.8) < 1e-5
    assert abs(xs[-1] - 0.8) < 0.02 * abs(bias) / slider.pid_kp[0]
    assert max(xs) < 0.8 + 0.002  # a 0.7 m move, at most 2 mm overshoot
    assert abs(v + bias) < 1e-4  # standing still


def test_anti_windup_bounds_the_overshoot():
    """One range with a strong integrator and a 1 m step: the output saturates at 0.5 m/s
    for about 2 s. The integrator freezes meanwhile, so the overshoot stays below 1 % (the
    same loop without anti-windup overshoots by about 0.5 m)."""
    pid = SegmentedPid([2.0], [6.0], [4.0], [0.0], max_velocity=0.5)
    xs, _ = simulate(pid, 1.0, 0.0, 12.0)
    assert abs(pid.last.i) <= pid.max_integral
    assert max(xs) - 1.0 < 0.01
    assert abs(xs[-1] - 1.0) < 1e-4


@given(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-3.0, 3.0))
def test_output_never_exceeds_max_velocity(target, actual, ff, v):
    pid = SegmentedPid(
        [0.01, 0.5, 1.212], [8, 6, 4], [2, 0.5, 0], [0.05, 0.02, 0], max_velocity=1.5
    )
    for _ in range(3):
        assert abs(pid.update(target, ff, actual, v, DT)) <= 1.5
    assert abs(pid.last.i) <= 1.5


def test_reset_and_bad_arguments(slider):
    pid = make(slider)
    simulate(pid, 0.5, 0.49, 1.0, bias=-0.01)
    assert pid.last.i != 0.0
    pid.reset()
    assert pid.last is None
    assert pid.update(0.5, 0.0, 0.5, 0.0, DT) == 0.0
    with pytest.raises(ValueError, match="ranges"):
        SegmentedPid([0.5, 0.1], [1, 1], [0, 0], [0, 0], 1.0)
    with pytest.raises(ValueError, match="lengths"):
        SegmentedPid([0.5], [1, 1], [0], [0], 1.0)
    with pytest.raises(ValueError, match="dt"):
        pid.update(0.5, 0.0, 0.5, 0.0, 0.0)
