"""Leg certification (hybrid_arm.collision.certify): a certified straight joint leg keeps the
margins everywhere (checked at dense samples), a thin wire between the first pass's samples is
found, and the screen refuses only real collisions."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from common.config import load_arm_model
from hybrid_arm.collision.certify import COARSE_STEP_M, LegCertifier
from hybrid_arm.collision.checker import ArmChecker, as_arrays
from hybrid_arm.collision.messages import obstacle_from_dict

MODEL = load_arm_model()
CHECKER = ArmChecker(MODEL)
MARGIN = CHECKER.geometry.margin_m
UPRIGHT = np.array([0.05, 0.15, 0.0, 0.0, np.pi / 2, 0.0])


def wire(x: float, z: float, radius: float = 0.001):
    return obstacle_from_dict(
        {
            "id": "wire",
            "shape": "cylinder",
            "center": [x, 0.0, z],
            "axis": [0.0, 1.0, 0.0],
            "radius": radius,
            "length": 2.0,
        }
    )


def dense_min(qa, qb, obstacles, n=4000) -> float:
    q = qa + np.linspace(0, 1, n)[:, None] * (qb - qa)
    return float(CHECKER.obstacle_distances(q, obstacles).min())


def test_a_thin_wire_between_first_pass_samples_is_found():
    end = UPRIGHT + [0.6, 0.6, 0, 0, 0, 0]
    # the platform's top passes the wire's height; the wire sits between two coarse samples
    z = float(MODEL.h_m + MODEL.e1_m + np.sqrt(MODEL.d1_m**2 - 0.02**2)) + 0.03
    x = 0.85 + COARSE_STEP_M / 2  # ahead of the arm (its tip at x = 0.52 at the start)
    obstacles = (wire(x, z),)
    assert dense_min(UPRIGHT, end, obstacles) < MARGIN
    check = LegCertifier(CHECKER, as_arrays(obstacles)).joint_leg(UPRIGHT, end)
    assert not check.ok and check.other == "wire" and 0 < check.t < 1


@settings(max_examples=25, deadline=None)
@given(
    st.floats(0.3, 1.0),
    st.floats(0.15, 0.7),
    st.floats(0.002, 0.05),
    st.floats(0.0, 0.6),
    st.floats(-1.5, 1.5),
)
def test_a_certified_leg_keeps_the_margin_at_dense_samples(x, z, radius, travel, turn):
    obstacles = (wire(x, z, radius),)
    end = UPRIGHT + np.array([travel, travel + 0.2, turn, 0.0, 0.0, 0.0])
    cert = LegCertifier(CHECKER, as_arrays(obstacles))
    check = cert.joint_leg(UPRIGHT, end)
    dense = dense_min(UPRIGHT, end, obstacles)
    if check.ok:
        assert dense >= MARGIN - 1e-12
        assert check.clearance_m >= MARGIN
    screened = cert.screen(UPRIGHT[None], end[None])[0]
    if screened is not None:  # a screen refusal is a real collision
        assert not check.ok and screened.clearance_m < MARGIN
