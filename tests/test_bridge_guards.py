"""Guards on commanded positions: each violation is reported (never clamped), clean passes."""

import math

import pytest

from common.config import JOINT_NAMES
from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.core.guards import CommandGuard, Violation

# A pose well inside everything: spacing 0.40 m (min 0.10, max ~0.83).
HOME = [0.40, 0.80, 0.0, 0.5, -0.5, 1.0]


@pytest.fixture(scope="module")
def guard(model):
    return CommandGuard.from_config(model, load_bridge_config())


def moved(**changes):
    q = list(HOME)
    for name, value in changes.items():
        q[JOINT_NAMES.index(name)] = value
    return q


def test_clean_pass(guard):
    assert guard.check(HOME) is None
    assert guard.check(HOME, previous=HOME) is None
    assert (
        guard.check(moved(slider1=0.404, joint4=1.024), previous=HOME) is None
    )  # exactly at max_step


def test_joint_limits_with_a_tiny_tolerance(guard, model):
    upper = model.joints["joint2"].max_position
    assert guard.check(moved(joint2=upper)) is None
    assert guard.check(moved(joint2=upper + 1e-12)) is None
    v = guard.check(moved(joint2=upper + 1e-6))
    assert isinstance(v, Violation)
    assert (v.code, v.joint, v.value, v.bound) == ("joint_limit", "joint2", upper + 1e-6, upper)
    assert "joint2" in v.message and "above the maximum" in v.message and "rad" in v.message
    low = model.joints["slider1"].min_position
    v = guard.check(moved(slider1=low - 0.001))
    assert (v.code, v.joint, v.bound) == ("joint_limit", "slider1", low)
    assert "below the minimum" in v.message and " m" in v.message


def test_carriage_gap_and_order(guard, model):
    minimum = model.min_carriage_spacing_m
    assert guard.check(moved(slider1=0.40, slider2=0.40 + minimum)) is None
    v = guard.check(moved(slider1=0.40, slider2=0.40 + minimum - 0.001))
    assert (v.code, v.joint, v.bound) == ("carriage_gap", "slider2", minimum)
    assert v.value == pytest.approx(minimum - 0.001)
    assert "slider2 - slider1" in v.message and "minimum carriage spacing" in v.message
    crossed = guard.check(moved(slider1=0.60, slider2=0.50))
    assert crossed.code == "carriage_gap" and crossed.value == pytest.approx(-0.10)
    assert "behind" in crossed.message


def test_linkage_flat(guard, model):
    maximum = model.max_carriage_spacing_m
    assert guard.check(moved(slider1=0.10, slider2=0.10 + maximum)) is None
    v = guard.check(moved(slider1=0.10, slider2=0.10 + maximum + 0.001))
    assert (v.code, v.joint, v.bound) == ("linkage_flat", "slider2", maximum)
    assert "maximum carriage spacing" in v.message


@pytest.mark.parametrize(
    "name, step",
    [
        ("slider1", 0.0041),
        ("slider2", -0.0041),
        ("joint1", 0.0121),
        ("joint3", -0.0161),
        ("joint4", 0.0241),
    ],
)
def test_step_bound(guard, name, step):
    axis = load_bridge_config().axes[name]
    previous = HOME
    q = moved(**{name: HOME[JOINT_NAMES.index(name)] + step})
    v = guard.check(q, previous=previous)
    assert (v.code, v.joint, v.bound) == ("step_bound", name, axis.max_step)
    assert v.value == pytest.approx(step)
    assert name in v.message and "max_step" in v.message
    assert guard.check(q) is None  # no previous command: no step bound


def test_not_finite_is_a_violation(guard):
    v = guard.check(moved(joint3=math.nan))
    assert (v.code, v.joint) == ("not_finite", "joint3")


def test_not_clamped_first_violation_wins(guard, model):
    q = moved(slider1=0.0, joint1=10.0)
    v = guard.check(q, previous=HOME)
    assert v.joint == "slider1"
    assert q == moved(slider1=0.0, joint1=10.0)  # the command is left as it was
    with pytest.raises(ValueError, match="6 values"):
        guard.check(HOME[:5])


def test_outside_a_limit_holding_or_returning_is_allowed_but_not_going_further():
    from common.config import load_arm_model
    from services.motor_bridge.config import load_bridge_config
    from services.motor_bridge.core.guards import CommandGuard

    guard = CommandGuard.from_config(load_arm_model(), load_bridge_config())
    past = [0.3, 0.8, 2.975, 0, 0, 0]  # joint1 coasted past 170 deg in a quick stop
    assert guard.check(past, past) is None  # hold there
    assert guard.check([0.3, 0.8, 2.970, 0, 0, 0], past) is None  # come back
    v = guard.check([0.3, 0.8, 2.980, 0, 0, 0], past)
    assert v is not None and v.code == "joint_limit"  # not further out


def test_the_step_bound_widens_after_a_late_cycle():
    from common.config import load_arm_model
    from services.motor_bridge.config import load_bridge_config
    from services.motor_bridge.core.guards import CommandGuard

    guard = CommandGuard.from_config(load_arm_model(), load_bridge_config())
    before, after = [0.3, 0.8, 0.0, 0, 0, 0], [0.3, 0.8, 0.02, 0, 0, 0]  # joint1 bound 0.012 rad
    assert guard.check(after, before).code == "step_bound"
    assert guard.check(after, before, step_scale=2.0) is None


def _closing_stream(guard, v_m_s, start_spacing=0.40, slider2=0.80):
    """slider1 towards slider2 at v (m/s), one command per cycle: (the violation, the spacing
    at the last command sent)."""
    dt = guard.period_s
    previous = [slider2 - start_spacing, slider2, 0.0, 0.0, 0.0, 0.0]
    while True:
        q = list(previous)
        q[0] += v_m_s * dt
        violation = guard.check(q, previous)
        if violation is not None:
            return violation, previous[1] - previous[0]
        previous = q


@pytest.mark.parametrize("v", [0.5, 1.5, 2.0])
def test_carriage_gap_trips_early_enough_for_a_quick_stop(guard, model, v):
    """Item 1 (issue 19): a quick stop from the commanded speed, after the trip reaches the
    drive, must end at or above the minimum spacing; it used to trip only at the minimum."""
    from services.motor_bridge.core.guards import REACTION_CYCLES, quick_stop_decelerations

    violation, last_sent = _closing_stream(guard, v)
    assert violation.code == "carriage_gap" and "braking margin" in violation.message, violation
    decel = quick_stop_decelerations(load_bridge_config())[0]
    stop_m = v * REACTION_CYCLES * guard.period_s + v * v / (2 * decel)
    assert last_sent - stop_m >= model.min_carriage_spacing_m - 1e-6
    assert (
        last_sent - stop_m < model.min_carriage_spacing_m + v * guard.period_s + 1e-6
    )  # not far too early


def test_a_jerk_limited_stop_exactly_at_the_minimum_spacing_never_trips(guard, model):
    """The trajectory plans to the minimum spacing within the carriage's limits (5 m/s^2,
    50 m/s^3): the braking margin must not refuse a plan that brakes in time."""
    from services.motor_bridge.core.setpoints import JerkLimitedHold

    joint = model.joints["slider1"]
    for v in (1.5, 0.3, 0.02):
        stop = JerkLimitedHold([0.0], [v], [0.0], joint.max_acceleration, joint.max_jerk)
        end = stop.at(stop.duration).position[0]
        slider2 = 0.9
        offset = slider2 - model.min_carriage_spacing_m - end  # slider1 ends exactly at the minimum
        previous = None
        for k in range(int(stop.duration / guard.period_s) + 3):
            q = [offset + stop.at(k * guard.period_s).position[0], slider2, 0.0, 0.0, 0.0, 0.0]
            assert guard.check(q, previous) is None, (v, k, guard.check(q, previous))
            previous = q


def test_the_braking_margin_looks_at_both_carriages_and_the_flat_linkage(guard, model):
    dt = guard.period_s
    previous = [0.50, 0.66, 0, 0, 0, 0]  # 160 mm apart
    one = [0.50 + 1.2 * dt, 0.66, 0, 0, 0, 0]  # one at 1.2 m/s: stops 34 mm later
    assert guard.check(one, previous) is None
    both = [0.50 + 1.2 * dt, 0.66 - 1.2 * dt, 0, 0, 0, 0]  # each at 1.2 m/s towards the other
    v = guard.check(both, previous)
    assert v is not None and v.code == "carriage_gap" and v.value < model.min_carriage_spacing_m
    same_way = [0.50 + 1.2 * dt, 0.66 + 1.2 * dt, 0, 0, 0, 0]  # moving together: the gap holds
    assert guard.check(same_way, previous) is None
    wide = model.max_carriage_spacing_m - 0.02
    previous = [0.30, 0.30 + wide, 0, 0, 0, 0]
    opening = [0.30 - 1.0 * dt, 0.30 + wide + 1.0 * dt, 0, 0, 0, 0]
    v = guard.check(opening, previous)
    assert v is not None and v.code == "linkage_flat" and "braking margin" in v.message


def test_bounds_on_arrival_allow_a_way_back(guard):
    past = [0.3, 0.8, 2.975, 0, 0, 0]
    assert guard.check_bounds([0.3, 0.8, 2.97, 0, 0, 0], past) is None
    assert guard.check_bounds([0.3, 0.8, 3.1, 0, 0, 0], HOME).code == "joint_limit"
    assert guard.check_bounds([0.3, 0.35, 0, 0, 0, 0], HOME).code == "carriage_gap"
