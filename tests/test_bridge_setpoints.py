"""The setpoint buffer (cubic Hermite, ahead, stale) and the jerk-limited hold."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.motor_bridge.core.setpoints import AHEAD, OK, STALE, JerkLimitedHold, SetpointBuffer

MS = 1_000_000
T0 = 1_700_000_000_000_000_000  # wall-clock ns, as time.time_ns() gives
finite = st.floats(-10.0, 10.0, allow_nan=False)


def vec(x):
    return np.full(6, float(x))


def test_buffer_interpolates_a_cubic_trajectory_between_stamps():
    coeffs = np.array(
        [
            [0.1, 0.2, -0.3, 0.05, 1.0, 0.0],
            [1.0, -0.5, 0.2, 0.0, 0.3, 2.0],
            [0.0, 3.0, 1.0, -2.0, 0.0, 0.5],
            [4.0, 0.0, -1.0, 1.0, 0.0, -3.0],
        ]
    )
    p = lambda t: coeffs[0] + coeffs[1] * t + coeffs[2] * t**2 + coeffs[3] * t**3
    v = lambda t: coeffs[1] + 2 * coeffs[2] * t + 3 * coeffs[3] * t**2
    buf = SetpointBuffer(capacity=8)
    for k in range(5):  # setpoints every 10 ms
        t = k * 0.010
        assert buf.push(T0 + k * 10 * MS, k, p(t), v(t))
    for now in (T0 + 3 * MS, T0 + 10 * MS, T0 + 27 * MS + 500_000, T0 + 40 * MS):
        s = buf.sample(now)
        t = (now - T0) * 1e-9
        assert s.status == OK and s.stale_ns == 0
        np.testing.assert_allclose(s.position, p(t), atol=1e-12)
        np.testing.assert_allclose(s.velocity, v(t), atol=1e-9)


def test_ahead_holds_the_first_and_stale_reports_the_age():
    buf = SetpointBuffer()
    assert buf.sample(T0) is None
    buf.push(T0 + 10 * MS, 1, vec(0.5), vec(0.1))
    buf.push(T0 + 12 * MS, 2, vec(0.6), vec(0.1))
    ahead = buf.sample(T0)
    assert (
        ahead.status == AHEAD
        and np.array_equal(ahead.position, vec(0.5))
        and not ahead.velocity.any()
    )
    assert buf.sample(T0 + 12 * MS).status == OK
    stale = buf.sample(T0 + 12 * MS + 1)
    assert stale.status == STALE and stale.stale_ns == 1
    assert np.array_equal(stale.position, vec(0.6)) and not stale.velocity.any()
    assert buf.sample(T0 + 32 * MS).stale_ns == 20 * MS


def test_out_of_order_and_duplicate_pushes_are_dropped():
    buf = SetpointBuffer()
    assert buf.push(T0 + 10 * MS, 5, vec(1.0), vec(0.0))
    assert not buf.push(T0 + 12 * MS, 5, vec(9.0), vec(0.0))  # duplicate seq
    assert not buf.push(T0 + 14 * MS, 4, vec(9.0), vec(0.0))  # older seq
    assert not buf.push(T0 + 8 * MS, 6, vec(9.0), vec(0.0))  # older stamp
    assert not buf.push(T0 + 10 * MS, 7, vec(9.0), vec(0.0))  # same stamp
    assert buf.push(T0 + 20 * MS, 9, vec(2.0), vec(0.0))  # seq gaps are fine (lost messages)
    assert len(buf) == 2 and buf.newest_stamp_ns == T0 + 20 * MS
    mid = buf.sample(T0 + 15 * MS)
    np.testing.assert_allclose(mid.position, vec(1.5))  # symmetric Hermite, zero tangents
    buf.clear()
    assert buf.push(T0, 0, vec(0.0), vec(0.0))  # a restarted stream after clear()


def test_buffer_keeps_only_the_newest():
    buf = SetpointBuffer(capacity=3)
    for k in range(10):
        buf.push(T0 + k * MS, k, vec(k), vec(0.0))
    assert len(buf) == 3
    assert buf.sample(T0).status == AHEAD
    np.testing.assert_allclose(buf.sample(T0).position, vec(7.0))
    with pytest.raises(ValueError, match="6 values"):
        buf.push(T0 + 20 * MS, 20, [0.0] * 5, vec(0.0))


A_MAX = np.array([5.0, 5.0, 10.0, 10.0, 15.0, 20.0])
J_MAX = np.array([50.0, 50.0, 100.0, 100.0, 150.0, 200.0])
DT = 0.002


@settings(max_examples=150)
@given(st.lists(st.tuples(st.floats(-6.0, 6.0), st.floats(-1.0, 1.0)), min_size=6, max_size=6))
def test_hold_stays_within_limits_and_stops(state):
    v0 = np.array([v for v, _ in state])
    a0 = np.array([f for _, f in state]) * A_MAX
    hold = JerkLimitedHold(np.zeros(6), v0, a0, A_MAX, J_MAX)
    # Time-optimal bound: ramp |a| to the limit, hold, ramp down, with the overshoot case.
    assert (
        hold.duration <= np.max((np.abs(v0) + A_MAX**2 / J_MAX) / A_MAX + 2 * A_MAX / J_MAX) + 1e-9
    )
    previous_a, previous_v = a0, v0
    for _ in range(int(np.ceil(hold.duration / DT)) + 2):
        s = hold.step(DT)
        assert np.all(np.abs(s.acceleration) <= A_MAX * (1 + 1e-9))
        assert np.all(np.abs(s.acceleration - previous_a) <= J_MAX * DT * (1 + 1e-9) + 1e-12)
        # velocity changes no faster than the acceleration limit allows
        assert np.all(np.abs(s.velocity - previous_v) <= A_MAX * DT * (1 + 1e-9) + 1e-12)
        previous_a, previous_v = s.acceleration, s.velocity
    assert s.done
    assert np.all(s.velocity == 0.0) and np.all(s.acceleration == 0.0)
    # after the end it stands still
    assert np.array_equal(hold.step(DT).position, s.position)


def test_hold_reaches_zero_velocity_continuously():
    """The last sample before the end is already nearly still: no velocity step at the end."""
    hold = JerkLimitedHold(np.zeros(6), vec(1.0), vec(0.0), A_MAX, J_MAX)
    before = hold.at(hold.duration - 1e-6)
    assert np.all(np.abs(before.velocity) < 1e-6) and np.all(np.abs(before.acceleration) < 1e-3)


def test_hold_profile_of_one_carriage():
    """1 m/s, a = 0, a_max 5, j_max 50: ramp 0.1 s to -5, hold 0.1 s, ramp 0.1 s back:
    0.3 s, and it travels v t / 2 = 0.15 m (the profile is symmetric)."""
    hold = JerkLimitedHold([0.3], [1.0], [0.0], [5.0], [50.0])
    assert hold.duration == pytest.approx(0.3)
    mid = hold.at(0.15)
    assert mid.acceleration[0] == pytest.approx(-5.0) and mid.velocity[0] == pytest.approx(0.5)
    end = hold.at(hold.duration)
    assert end.done and end.position[0] == pytest.approx(0.45) and end.velocity[0] == 0.0


def test_hold_from_rest_is_done_at_once():
    hold = JerkLimitedHold(vec(0.2), vec(0.0), vec(0.0), A_MAX, J_MAX)
    assert hold.duration == 0.0
    s = hold.step(DT)
    assert s.done and np.array_equal(s.position, vec(0.2))


# ---------------------------------------------------------------- on arrival (issue 19: 7, 10, 19)
class _NoBus:
    """The loop's checks on arrival touch neither the bus nor the cycle thread."""


@pytest.fixture
def arrival():
    """(loop, the dropped_inputs warnings it published) with the controller at rest at START."""
    from common.config import load_arm_model
    from common.inputs import DropCounter
    from services.motor_bridge.config import load_bridge_config
    from services.motor_bridge.core.controller import BridgeController
    from services.motor_bridge.io.loop import ControlLoop

    config = load_bridge_config()
    ctl = BridgeController(config, load_arm_model(), [0] * 6)
    ctl.follower.command = np.array(START)
    published = []
    loop = ControlLoop(
        _NoBus(),
        ctl,
        None,
        None,
        None,
        drops=DropCounter("motor_bridge", published.append),
        setpoints_key="arm/cmd/joints",
    )
    return loop, published


START = [0.40, 0.80, 0.0, 0.0, 0.0, 0.0]


def _now_ns():
    import time

    return time.time_ns()


def test_a_stamp_outside_the_window_is_dropped_and_the_stream_goes_on(arrival):
    """Item 7: a setpoint an hour ahead stayed in the buffer and every later one was 'not later'."""
    from services.motor_bridge.core.follower import SETPOINT_MAX_AGE_S, SETPOINT_MAX_LEAD_S

    loop, published = arrival
    now = _now_ns()
    assert not loop.push_setpoint(now + 3600 * 10**9, 10**12, START, [0] * 6)
    assert not loop.push_setpoint(now + int((SETPOINT_MAX_LEAD_S + 0.05) * 1e9), 1, START, [0] * 6)
    assert not loop.push_setpoint(now - int((SETPOINT_MAX_AGE_S + 0.05) * 1e9), 2, START, [0] * 6)
    assert len(loop.setpoints) == 0 and loop.dropped["stamp"] == 3
    for k in range(5):  # the stream after them is taken
        assert loop.push_setpoint(now + (50 + 2 * k) * MS, 3 + k, START, [0] * 6)
    assert len(loop.setpoints) == 5
    assert [f.code for f in published] == ["dropped_inputs"]  # rate-limited: one for the burst
    assert published[0].message.startswith("arm/cmd/joints:") and "future" in published[0].message


def test_endpoints_past_a_limit_or_too_far_a_step_are_dropped_on_arrival(arrival):
    """Item 19: the interpolation moved joint1 towards an out-of-limit setpoint."""
    loop, _ = arrival
    now = _now_ns() + 50 * MS
    assert loop.push_setpoint(now, 1, START, [0] * 6)
    beyond = list(START)
    beyond[2] = 3.1
    assert not loop.push_setpoint(now + 100 * MS, 2, beyond, [0] * 6)
    squeezed = [0.40, 0.49, 0, 0, 0, 0]  # 90 mm apart, minimum 100 mm
    assert not loop.push_setpoint(now + 100 * MS, 3, squeezed, [0] * 6)
    jump = list(START)
    jump[2] = 0.5  # 0.5 rad in 5 cycles: max_step 0.012
    assert not loop.push_setpoint(now + 10 * MS, 4, jump, [0] * 6)
    assert loop.dropped["limits"] == 2 and loop.dropped["step"] == 1
    assert not loop.push_setpoint(now, 5, START, [0] * 6)  # not later than the newest
    assert loop.dropped["order"] == 1 and len(loop.setpoints) == 1


def test_payloads_are_refused_by_size_and_shape_before_they_are_decoded(arrival):
    """Item 10: a 10 MB list on arm/cmd/joints was decoded in the cycle."""
    import msgpack

    loop, published = arrival
    assert not loop.take_setpoint(msgpack.packb([0.0] * (10 * 2**20 // 9)))
    assert not loop.take_setpoint(b"\xc1garbage")
    assert not loop.take_setpoint(
        msgpack.packb({"stamp_ns": 1, "seq": "x", "position": [0] * 6, "velocity": [0] * 6})
    )
    assert not loop.take_setpoint(b"")
    assert loop.dropped["too_large"] == 1 and loop.dropped["malformed"] == 3
    good = {"stamp_ns": _now_ns() + 50 * MS, "seq": 1, "position": START, "velocity": [0] * 6}
    assert loop.take_setpoint(msgpack.packb(good)) and len(loop.setpoints) == 1
    assert len(published) == 1 and "too_large" in published[0].message
