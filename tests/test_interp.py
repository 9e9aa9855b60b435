"""common/interp.py: the one cubic Hermite (the trajectory's IK table, the bridge's setpoints)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from common.interp import hermite, hermite_uniform

finite = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False)
interval = st.floats(1e-4, 10.0, allow_nan=False)
joints = st.lists(finite, min_size=6, max_size=6).map(np.array)


@given(joints, joints, joints, joints, interval)
def test_ends_and_their_slopes_are_reproduced_exactly(p0, v0, p1, v1, h):
    start, end = hermite(p0, v0, p1, v1, h, 0.0), hermite(p0, v0, p1, v1, h, 1.0)
    assert np.array_equal(start[0], p0) and np.array_equal(start[1], v0)
    assert np.array_equal(end[0], p1) and np.array_equal(end[1], v1)


@given(finite, finite, finite, finite, st.floats(-5.0, 5.0), interval, st.floats(0.0, 1.0))
def test_a_cubic_is_reproduced(a, b, c, d, t0, h, s):
    p = lambda t: a + b * t + c * t**2 + d * t**3
    v = lambda t: b + 2 * c * t + 3 * d * t**2
    t1, t = t0 + h, t0 + s * h
    position, velocity = hermite(p(t0), v(t0), p(t1), v(t1), h, s)
    # Rounding grows with the size of the terms (|d| t^3 up to ~1e5 here) and, for the
    # velocity, with the division of a position difference by a short interval.
    scale = 1 + abs(a) + abs(b) * 15 + abs(c) * 15**2 + abs(d) * 15**3
    assert position == pytest.approx(p(t), abs=1e-12 * scale)
    assert velocity == pytest.approx(v(t), abs=1e-12 * scale * (1 + 1 / h))


@given(
    st.lists(finite, min_size=4, max_size=4),
    st.floats(1e-3, 0.1),
    st.integers(2, 20),
    st.floats(0.0, 1.0),
)
def test_a_uniform_table_of_a_cubic_is_the_cubic_between_its_samples(coeffs, dt, n, frac):
    a, b, c, d = coeffs
    times = np.arange(n) * dt
    q = np.stack([a + b * times + c * times**2 + d * times**3] * 2, axis=1)
    qd = np.stack([b + 2 * c * times + 3 * d * times**2] * 2, axis=1)
    t = frac * times[-1]
    position, velocity = hermite_uniform(dt, q, qd, t)
    scale = 1 + abs(a) + abs(b) + abs(c) + abs(d)
    np.testing.assert_allclose(position, a + b * t + c * t**2 + d * t**3, atol=1e-9 * scale)
    np.testing.assert_allclose(velocity, b + 2 * c * t + 3 * d * t**2, atol=1e-6 * scale)


def test_a_uniform_table_hits_its_samples():
    q = np.array([[0.0, 1.0], [0.5, 2.0], [1.5, -1.0]])
    qd = np.array([[1.0, 0.0], [2.0, -3.0], [0.0, 0.0]])
    for k in range(3):
        position, velocity = hermite_uniform(0.002, q, qd, k * 0.002)
        np.testing.assert_allclose(position, q[k], atol=1e-15)
        np.testing.assert_allclose(velocity, qd[k], atol=1e-12)
