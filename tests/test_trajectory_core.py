"""The trajectory core (services/trajectory/executor.py and what it drives) in simulated time.

No network, no clock, no sleeps: a `Sim` ticks the Executor at exactly 500 Hz from a fixed
epoch and feeds every setpoint's position back as the measured joints (a perfect arm with
all drives enabled), so goals settle and succeed. Properties are checked on the streamed
setpoints: finite-difference velocity, acceleration and jerk within the (scaled) limits,
Cartesian paths on their segment, continuity under preemption, duck heights, world-fixed
hold_pose, gating and teleop.

Tests named "Regression:" pin defects these properties found (and that were fixed).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import Phase, assume, event, given, settings
from hypothesis import strategies as st

from common.config import JOINT_NAMES, load_arm_model
from common.errors import MessageError, NotReadyError
from common.messages import BaseOdom, JointState, ModeState, MotionCancel, MotionGoal, TeleopJog
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.rotations import matrix_to_quat, rotation_angle
from services.trajectory.config import load_trajectory_config
from services.trajectory.executor import Executor
from services.trajectory.profiles import Limits

MODEL = load_arm_model()
KIN = ArmKinematics(MODEL)
CONFIG = dataclasses.replace(load_trajectory_config(), supervisor_required=False)  # most cases
LIMITS = Limits.of_model(MODEL)
LOWER, UPPER = KIN.lower, KIN.upper

T0_NS = 1_700_000_000_000_000_000  # the simulated epoch
DT_NS = 2_000_000  # the 500 Hz period, exactly
DT = DT_NS / 1e9
ENABLED = "OPERATION ENABLED"

# Tolerances.
#: Relative slack on every limit: ruckig's own rounding of a profile that touches a limit.
REL_TOL = 1e-6
#: Rounding of one position value (m or rad; IK and FK included). An n-th finite difference
#: of values each off by this much is off by up to 2^n times this, divided by dt^n, which is
#: the absolute slack on the n-th derivative (1e-10 on the velocity, 1e-4 on the jerk).
POS_ROUND = 1e-13
END_TOL = 1e-9  # the last setpoint equals the target (m or rad)
#: ... when the profile starts in motion (a preemption): ruckig then meets the target
#: position only to its own precision (seen: 2e-9 rad), not to the last bits.
MOVING_END_TOL = 1e-7
PATH_TOL = 1e-6  # m: Cartesian setpoints on their segment, reorient keeps the end point
ROT_TOL = 1e-6  # rad: orientation at the end of a reorient / along a linear path
VEL_TOL = 1e-9  # m/s or rad/s: "at rest", "at the commanded jog velocity"

#: A regular, well-inside pose: slider 0.3 / 0.6, joint1 0.3, joint3 1.2 rad.
Q_MID = np.array([0.3, 0.6, 0.3, -0.5, 1.2, 0.1])
ORDER_NAMES = {1: "velocity", 2: "acceleration", 3: "jerk"}
CARTESIAN_REFUSALS = {"unreachable", "joint_limits", "carriage_constraints", "singularity"}


# ---------------------------------------------------------------------------- the simulation
def joint_state(q, now_ns: int, drive: str | list[str] = ENABLED) -> JointState:
    drives = [drive] * 6 if isinstance(drive, str) else list(drive)
    return JointState(
        stamp_ns=now_ns,
        cycle=0,
        position=list(q),
        velocity=[0.0] * 6,
        effort=[0.0] * 6,
        drive_state=drives,
    )


def mode(name: str, now_ns: int) -> ModeState:
    return ModeState(stamp_ns=now_ns, mode=name, since_ns=now_ns)


class Sim:
    """An Executor ticked in simulated time with a perfect arm (measured = last setpoint).

    `before_tick(sim, i)` hooks feed other inputs (odometry, mode, jogs) before tick i."""

    def __init__(self, q0, config=CONFIG):
        self.ex = Executor(KIN, config)
        self.now = T0_NS
        self.q = np.array(q0, float)
        self.setpoints = []
        self.statuses = []
        self.ticks = 0
        self.feed()

    def feed(self, drive=ENABLED) -> None:
        self.ex.on_joint_state(joint_state(self.q, self.now, drive), self.now)

    def submit(self, **goal):
        reply = self.ex.submit(MotionGoal(**goal), self.now)
        self.statuses += self.ex.drain_statuses()
        return reply

    def step(self):
        sp = self.ex.tick(self.now)
        if sp is not None:
            self.setpoints.append(sp)
            self.q = np.array(sp.position)
        self.feed()
        self.statuses += self.ex.drain_statuses()
        self.now += DT_NS
        self.ticks += 1
        return sp

    def run(self, max_ticks: int, before_tick=None) -> None:
        """Tick until the executor is idle (or max_ticks)."""
        for i in range(max_ticks):
            if before_tick is not None:
                before_tick(self, i)
            self.step()
            if self.ex.motion is None:
                return

    def final(self, goal_id: str):
        """The last status of a goal."""
        mine = [s for s in self.statuses if s.goal_id == goal_id]
        assert mine, f"no status for goal {goal_id}"
        return mine[-1]

    def positions(self, since: int = 0) -> np.ndarray:
        return np.array([sp.position for sp in self.setpoints[since:]]).reshape(-1, 6)

    def velocities(self, since: int = 0) -> np.ndarray:
        return np.array([sp.velocity for sp in self.setpoints[since:]]).reshape(-1, 6)


def at_rest_before(q0, positions: np.ndarray) -> np.ndarray:
    """The stream with the arm at rest at q0 before it (three cycles: enough for the jerk)."""
    return np.vstack([np.tile(q0, (3, 1)), positions])


def assert_within_limits(
    positions: np.ndarray, limits: Limits, orders=(1, 2, 3), what: str = ""
) -> None:
    """Finite differences at the 2 ms period within the limits, with REL_TOL and the
    POS_ROUND term."""
    for n, lim in zip((1, 2, 3), (limits.velocity, limits.acceleration, limits.jerk)):
        if n not in orders or len(positions) <= n:
            continue
        d = np.abs(np.diff(positions, n=n, axis=0)) / DT**n
        allowed = lim * (1 + REL_TOL) + 2**n * POS_ROUND / DT**n
        bad = d > allowed
        if bad.any():
            k, j = np.argwhere(bad)[0]
            raise AssertionError(
                f"{what}: finite-difference {ORDER_NAMES[n]} of {JOINT_NAMES[j]} at row {k} is "
                f"{d[k, j]:.9g}, limit {lim[j]:.9g} (worst {np.max(d / lim):.9g} x the limit)"
            )


def assert_velocity_field_within(velocities: np.ndarray, limits: Limits, what: str = "") -> None:
    ratio = np.abs(velocities) / limits.velocity
    assert ratio.max(initial=0.0) <= 1 + REL_TOL, (
        f"{what}: a setpoint velocity is {ratio.max():.9g} x the limit"
    )


def submit_or_reject(sim, **goal):
    """sim.submit for the properties (a RuckigError escaping submit fails the property)."""
    return sim.submit(**goal)


def constraints_ok(q) -> bool:
    limits, carriage = KIN.constraint_masks(np.asarray(q, float))
    return bool(limits[0] and carriage[0])


def regular(q) -> bool:
    """Well away from the wrist (sin joint3 = 0) and elbow (cos joint1 = 0) singularities."""
    return abs(math.sin(q[4])) > 0.3 and abs(math.cos(q[2])) > 0.3


def segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of each point to the closed segment a-b."""
    d = b - a
    length2 = float(d @ d)
    u = np.zeros(len(points)) if length2 == 0 else np.clip((points - a) @ d / length2, 0.0, 1.0)
    return np.linalg.norm(points - (a + np.multiply.outer(u, d)), axis=1)


def fk(q):
    p, r = KIN.fk(np.atleast_2d(q))
    return p, r


# ---------------------------------------------------------------------------- strategies
def _joint_floats(lo, hi):
    return st.floats(float(lo), float(hi), allow_nan=False, allow_infinity=False)


#: Joint vectors drawn within the limits, kept when the carriage constraints hold.
valid_joints = (
    st.tuples(*(_joint_floats(lo, hi) for lo, hi in zip(LOWER, UPPER)))
    .map(np.array)
    .filter(constraints_ok)
)
regular_joints = valid_joints.filter(regular)
#: How far a joint target may lie from its start (m, rad): bounds the trajectories' length.
MAX_STEP = np.array([0.2, 0.2, 1.0, 1.0, 1.0, 1.0])


@st.composite
def target_near(draw, start):
    """A valid joint target within MAX_STEP of start (clipped to the limits)."""
    delta = np.array([draw(st.floats(-m, m)) for m in MAX_STEP])
    q = np.clip(start + delta, LOWER, UPPER)
    assume(constraints_ok(q))
    return q


@st.composite
def offset_within(draw, radius, minimum=0.0):
    """A 3-vector of length in [minimum, radius] in a random direction."""
    direction = np.array([draw(st.floats(-1, 1)) for _ in range(3)])
    norm = np.linalg.norm(direction)
    assume(norm > 0.1)
    return direction / norm * draw(st.floats(minimum, radius))


def axis_angle(axis, angle) -> np.ndarray:
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


# ---------------------------------------------------------------------------- 1. joint goals
def run_joint_goal(start, target, speed_scale):
    sim = Sim(start)
    reply = submit_or_reject(sim, type="joint", joints=list(target), speed_scale=speed_scale)
    assert reply.accepted, f"{reply.reason}: {reply.message}"
    sim.run(int((reply.duration + 1.0) / DT))
    return sim, reply


@settings(max_examples=40)
@given(data=st.data(), start=valid_joints, speed_scale=st.floats(0.1, 1.0))
def test_joint_goal_streams_within_scaled_limits_and_ends_at_target(data, start, speed_scale):
    target = data.draw(target_near(start))
    sim, reply = run_joint_goal(start, target, speed_scale)
    assert sim.ex.motion is None, "the goal did not end"
    limits = LIMITS.scaled(speed_scale)
    assert_within_limits(at_rest_before(start, sim.positions()), limits, what="joint goal")
    assert_velocity_field_within(sim.velocities(), limits, "joint goal")
    np.testing.assert_allclose(sim.positions()[0], start, atol=END_TOL, rtol=0)
    np.testing.assert_allclose(sim.positions()[-1], target, atol=END_TOL, rtol=0)
    assert np.all(np.abs(sim.velocities()[-1]) <= VEL_TOL)
    assert sim.final(reply.goal_id).state == "succeeded"
    assert sim.statuses[-1].goal_id == reply.goal_id and sim.statuses[-1].progress == 1.0


def test_the_limit_check_catches_an_excess():
    """The checker is not vacuous: a full-speed stream fails against limits 5 % lower, and a
    one-cycle position step fails the acceleration check."""
    target = Q_MID.copy()
    target[2] += 2.5  # long enough for joint1 to reach its velocity limit
    sim, _ = run_joint_goal(Q_MID, target, 1.0)
    stream = at_rest_before(Q_MID, sim.positions())
    assert_within_limits(stream, LIMITS, what="full speed")
    for order, lower in (
        (1, Limits(LIMITS.velocity * 0.95, LIMITS.acceleration, LIMITS.jerk)),
        (2, Limits(LIMITS.velocity, LIMITS.acceleration * 0.95, LIMITS.jerk)),
        (3, Limits(LIMITS.velocity, LIMITS.acceleration, LIMITS.jerk * 0.95)),
    ):
        with pytest.raises(AssertionError, match=ORDER_NAMES[order]):
            assert_within_limits(stream, lower, orders=(order,))
    stepped = stream.copy()
    stepped[10:, 0] += 1e-4
    with pytest.raises(AssertionError, match="acceleration"):
        assert_within_limits(stepped, LIMITS, orders=(2,))


def test_joint_goal_speed_scale_stretches_time():
    """The same joint goal at half speed takes twice as long (v x s, a x s^2, j x s^3)."""
    target = Q_MID + np.array([0.1, 0.1, 0.5, -0.3, 0.4, 1.0])
    durations = [
        Sim(Q_MID).submit(type="joint", joints=list(target), speed_scale=s).duration
        for s in (1.0, 0.5)
    ]
    assert durations[1] == pytest.approx(2 * durations[0], rel=1e-6)


def test_a_joint_goal_on_a_profile_boundary_is_planned():
    """Regression: ruckig 0.19 raises RuckigError ("error in step 1") for some valid inputs that sit
    exactly on a boundary between profile shapes (here joint2 -0.5 -> -0.3 rad at speed_scale 0.8);
    profiles._calculate retries with a jerk limit lower by 1e-7. Expected: accepted, 0.5 s."""
    target = Q_MID.copy()
    target[3] = -0.3
    reply = Sim(Q_MID).submit(type="joint", joints=list(target), speed_scale=0.8)
    assert reply.accepted
    assert reply.duration == pytest.approx(0.5, rel=1e-6)


def test_joint_goal_outside_limits_is_refused():
    sim = Sim(Q_MID)
    bad = Q_MID.copy()
    bad[3] = UPPER[3] + 0.1
    reply = sim.submit(type="joint", joints=list(bad))
    assert not reply.accepted and reply.reason == "joint_limits" and "joint2" in reply.message
    squeezed = Q_MID.copy()
    squeezed[1] = squeezed[0] + MODEL.min_carriage_spacing_m - 0.01
    reply = sim.submit(type="joint", joints=list(squeezed))
    assert not reply.accepted and reply.reason == "carriage_constraints"
    assert sim.ex.motion is None and sim.step() is None


# ---------------------------------------------------------------------------- 2. linear goals
def check_cartesian_stream(sim, start, speed_scale, what):
    assert sim.ex.motion is None, f"{what} did not end"
    assert_within_limits(
        at_rest_before(start, sim.positions()), LIMITS.scaled(speed_scale), what=what
    )
    assert_velocity_field_within(sim.velocities(), LIMITS.scaled(speed_scale), what)


@settings(max_examples=30)
@given(
    start=regular_joints, offset=offset_within(0.15, minimum=1e-3), speed_scale=st.floats(0.5, 1.0)
)
def test_linear_goal_stays_on_the_segment_within_joint_limits(start, offset, speed_scale):
    p0, r0 = fk(start)
    target = p0[0] + offset
    sim = Sim(start)
    reply = sim.submit(type="linear", position=list(target), speed_scale=speed_scale)
    event("accepted" if reply.accepted else f"refused: {reply.reason}")
    if not reply.accepted:
        assert reply.reason in CARTESIAN_REFUSALS, reply
        assert reply.message
        assert sim.ex.motion is None
        return
    sim.run(int((reply.duration + 1.0) / DT))
    check_cartesian_stream(sim, start, speed_scale, "linear goal")
    p, r = fk(sim.positions())
    dist = segment_distance(p, p0[0], target)
    assert dist.max() <= PATH_TOL, f"a setpoint is {dist.max():.3g} m off the segment"
    assert rotation_angle(r, r0[0]).max() <= ROT_TOL, (
        "the orientation turned on a linear path without one"
    )
    assert np.linalg.norm(p[-1] - target) <= PATH_TOL
    assert sim.final(reply.goal_id).state == "succeeded"


def test_linear_goals_are_mostly_accepted():
    """The property above is not vacuous: with the same kind of draws (seeded), a good share
    of linear goals is accepted (about half were when this was written)."""
    rng = np.random.default_rng(7)
    accepted = tried = 0
    while tried < 60:
        q = rng.uniform(LOWER, UPPER)
        if not (constraints_ok(q) and regular(q)):
            continue
        tried += 1
        d = rng.normal(size=3)
        target = fk(q)[0][0] + d / np.linalg.norm(d) * rng.uniform(0.001, 0.15)
        reply = Sim(q).submit(type="linear", position=list(target))
        accepted += reply.accepted
        assert reply.accepted or reply.reason in CARTESIAN_REFUSALS
    assert accepted >= 0.3 * tried, f"only {accepted} of {tried} linear goals accepted"


def paper_pose():
    """The paper's tracking point A with the approach axis along +x (joint3 at 90 deg)."""
    rot = np.column_stack([[0, 0, 1], [1, 0, 0], [0, 1, 0]]).astype(float)
    q = KIN.ik_pose([0.30, 0.20, 0.40], rot).joints[0]
    return q, rot


def test_linear_goal_from_a_to_b_of_the_paper():
    q, rot = paper_pose()
    sim = Sim(q)
    reply = sim.submit(type="linear", position=[0.58, 0.20, 0.40])
    assert reply.accepted, reply
    sim.run(int((reply.duration + 1.0) / DT))
    check_cartesian_stream(sim, q, 1.0, "A to B")
    p, r = fk(sim.positions())
    assert (
        segment_distance(p, np.array([0.30, 0.20, 0.40]), np.array([0.58, 0.20, 0.40])).max()
        <= PATH_TOL
    )
    assert np.linalg.norm(p[-1] - [0.58, 0.20, 0.40]) <= PATH_TOL
    assert np.all(np.diff(p[:, 0]) >= -PATH_TOL), "the end point went backwards along the line"
    assert sim.final(reply.goal_id).state == "succeeded"


def test_linear_goal_to_where_it_is_succeeds_without_moving():
    sim = Sim(Q_MID)
    reply = sim.submit(type="linear", position=list(fk(Q_MID)[0][0]))
    assert reply.accepted and reply.duration == 0.0
    sim.run(1000)
    assert np.abs(sim.positions() - Q_MID).max() <= END_TOL
    assert sim.final(reply.goal_id).state == "succeeded"


def test_linear_goal_out_of_the_workspace_is_refused():
    q, _ = paper_pose()
    sim = Sim(q)
    reply = sim.submit(type="linear", position=[0.58, 0.90, 0.40])
    assert not reply.accepted and reply.reason == "unreachable"


# ---------------------------------------------------------------------------- 3. reorient
def run_reorient(start, target_rot, speed_scale=1.0):
    sim = Sim(start)
    reply = sim.submit(
        type="reorient", orientation=list(matrix_to_quat(target_rot)), speed_scale=speed_scale
    )
    if reply.accepted:
        sim.run(int((reply.duration + 1.0) / DT))
    return sim, reply


def check_reorient(sim, reply, start, target_rot, speed_scale=1.0):
    check_cartesian_stream(sim, start, speed_scale, "reorient")
    p0 = fk(start)[0][0]
    p, r = fk(sim.positions())
    assert np.linalg.norm(p - p0, axis=1).max() <= PATH_TOL, "the end point moved while reorienting"
    assert rotation_angle(r[-1], target_rot) <= ROT_TOL
    assert sim.final(reply.goal_id).state == "succeeded"


@settings(max_examples=30)
@given(
    start=regular_joints,
    axis=st.tuples(*[st.floats(-1, 1)] * 3),
    angle=st.floats(0.05, 0.6),
    speed_scale=st.floats(0.5, 1.0),
)
def test_reorient_keeps_the_end_point_and_reaches_the_orientation(start, axis, angle, speed_scale):
    assume(np.linalg.norm(axis) > 0.1)
    r0 = fk(start)[1][0]
    target_rot = r0 @ axis_angle(axis, angle)
    sim, reply = run_reorient(start, target_rot, speed_scale)
    event("accepted" if reply.accepted else f"refused: {reply.reason}")
    if not reply.accepted:
        assert reply.reason in CARTESIAN_REFUSALS, reply
        return
    check_reorient(sim, reply, start, target_rot, speed_scale)


def test_reorient_known_pose():
    """Pitching the tool 0.3 rad about its own x at the paper's point A: accepted and exact."""
    q, rot = paper_pose()
    target = rot @ axis_angle([1, 0, 0], 0.3)
    sim, reply = run_reorient(q, target)
    assert reply.accepted, reply
    check_reorient(sim, reply, q, target)


def test_reorient_from_a_regular_pose():
    target = fk(Q_MID)[1][0] @ axis_angle([0, 1, 1], 0.4)
    sim, reply = run_reorient(Q_MID, target)
    assert reply.accepted, reply
    check_reorient(sim, reply, Q_MID, target)


# ---------------------------------------------------------------------------- 4. preemption, cancel
def assert_continuous(positions, velocities, what):
    """No step in position beyond v_max dt, none in velocity beyond a_max dt (full limits):
    the finite-difference velocity, acceleration (and jerk) stay within the limits."""
    assert_within_limits(positions, LIMITS, what=what)
    dv = np.abs(np.diff(velocities, axis=0)) / DT
    ratio = (dv / (LIMITS.acceleration * (1 + REL_TOL) + 1e-9)).max(initial=0.0)
    assert ratio <= 1.0, f"{what}: a setpoint velocity steps {ratio:.6g} x a_max dt"


@settings(max_examples=45)
@given(
    data=st.data(),
    kind=st.sampled_from(["joint", "linear", "cancel"]),
    fraction=st.floats(0.0, 0.98),
    scales=st.tuples(st.floats(0.5, 1.0), st.floats(0.5, 1.0)),
)
def test_preempting_or_cancelling_a_joint_goal_is_continuous(data, kind, fraction, scales):
    target_a = data.draw(target_near(Q_MID), label="target_a")
    assume(np.abs(target_a - Q_MID).max() > 0.05)
    sim = Sim(Q_MID)
    first = submit_or_reject(sim, type="joint", joints=list(target_a), speed_scale=scales[0])
    assert first.accepted
    n = max(1, int(fraction * first.duration / DT))
    for _ in range(n):
        sim.step()
    assert sim.ex.goal.state == "active"
    moving = np.any(np.abs(sim.velocities()[-1]) > 0)
    second = None
    if kind == "joint":
        target_b = data.draw(target_near(sim.q), label="target_b")
        second = submit_or_reject(sim, type="joint", joints=list(target_b), speed_scale=scales[1])
        event("joint accepted" if second.accepted else "joint refused")
        if not second.accepted:  # from a moving state the way to B can overshoot a limit
            assert second.reason in ("carriage_constraints", "joint_limits"), second
            assert sim.ex.goal.goal_id == first.goal_id and sim.ex.goal.state == "active"
    elif kind == "linear":
        goal_point = fk(Q_MID)[0][0] + data.draw(offset_within(0.08, minimum=0.005), label="offset")
        second = submit_or_reject(
            sim, type="linear", position=list(goal_point), speed_scale=scales[1]
        )
        event("linear accepted" if second.accepted else "linear refused")
        if not second.accepted:  # a refused goal changes nothing that is moving
            assert second.reason in CARTESIAN_REFUSALS
            assert sim.ex.goal.goal_id == first.goal_id and sim.ex.goal.state == "active"
    else:
        reply = sim.ex.cancel(MotionCancel(goal_id=first.goal_id), sim.now)
        assert reply.goal_id == first.goal_id and reply.state == "cancelled"
        assert (reply.stop_duration > 0) == bool(moving)
    sim.run(20_000)
    assert sim.ex.motion is None
    assert_continuous(
        at_rest_before(Q_MID, sim.positions()), sim.velocities(), f"{kind} after {n} ticks"
    )
    end = sim.positions()[-1]
    assert np.all(np.abs(sim.velocities()[-1]) <= VEL_TOL), "the stream did not end at rest"
    if second is None or second.accepted:
        assert sim.final(first.goal_id).state == "cancelled"
        assert sim.final(first.goal_id).reason
    if second is not None and second.accepted:
        assert sim.final(second.goal_id).state == "succeeded"
        if kind == "joint":
            np.testing.assert_allclose(end, target_b, atol=MOVING_END_TOL, rtol=0)
        else:
            assert np.linalg.norm(fk(end)[0][0] - goal_point) <= PATH_TOL
    elif second is not None:
        assert sim.final(first.goal_id).state == "succeeded"
        np.testing.assert_allclose(end, target_a, atol=END_TOL, rtol=0)
    else:
        tail = sim.positions()[-int(CONFIG.tail_s / DT) :]
        assert np.abs(tail - end).max() == 0.0, "a cancelled goal did not come to rest and hold"


def test_preempting_with_a_linear_goal_is_accepted_and_continuous():
    """Deterministic companion of the property: a linear goal half way through a joint goal."""
    target_a = Q_MID + np.array([0.1, 0.1, 0.3, 0.2, -0.2, 0.5])
    sim = Sim(Q_MID)
    first = sim.submit(type="joint", joints=list(target_a))
    for _ in range(int(first.duration / DT / 2)):
        sim.step()
    goal_point = fk(Q_MID)[0][0] + [0.0, 0.0, -0.05]
    second = sim.submit(type="linear", position=list(goal_point))
    assert second.accepted, second
    sim.run(20_000)
    assert_continuous(at_rest_before(Q_MID, sim.positions()), sim.velocities(), "linear preemption")
    assert sim.final(first.goal_id).state == "cancelled"
    assert sim.final(second.goal_id).state == "succeeded"
    assert np.linalg.norm(fk(sim.positions()[-1])[0][0] - goal_point) <= PATH_TOL


def test_a_goal_cancelled_before_its_first_setpoint_never_moves():
    """Regression: a goal cancelled before the stream's first tick for it is dropped, not played:
    the arm stays where it is."""
    target = Q_MID + np.array([0.2, 0.2, -0.5, 0.5, -0.2, 0.4])
    sim = Sim(Q_MID)
    reply = sim.submit(type="joint", joints=list(target))
    assert sim.ex.cancel(MotionCancel(goal_id=reply.goal_id), sim.now).state == "cancelled"
    sim.run(2000)
    moved = np.abs(sim.positions() - Q_MID).max(initial=0.0)
    assert moved <= END_TOL, (
        f"a goal cancelled before it started moved the arm by {moved:.3f} (to its target)"
    )


def test_cancel_without_a_goal_is_idle_and_unknown_ids_are_errors():
    sim = Sim(Q_MID)
    assert sim.ex.cancel(MotionCancel(), sim.now).state == "idle"
    reply = sim.submit(type="joint", joints=list(Q_MID + 0.05))
    sim.run(5000)
    assert sim.ex.cancel(MotionCancel(goal_id=reply.goal_id), sim.now).state == "succeeded"
    with pytest.raises(MessageError, match="goal_id"):
        sim.ex.cancel(MotionCancel(goal_id="nonexistent"), sim.now)


# ---------------------------------------------------------------------------- 5. duck
Q_DUCK = np.array([0.3, 0.5, 0.2, -0.4, 1.2, 0.3])


@pytest.mark.parametrize("joint3", [1.2, 2.2], ids=["tool_down", "tool_up"])
@pytest.mark.parametrize("below", [0.03, 0.08])
def test_duck_passes_under_the_height_and_comes_back(joint3, below):
    q0 = Q_DUCK.copy()
    q0[4] = joint3
    sim = Sim(q0)
    planner = sim.ex.planner
    under = planner.highest_point(q0) - below
    travel = 0.2
    reply = sim.submit(type="duck", under_height=under, travel=travel)
    assert reply.accepted, reply
    motion, t0 = sim.ex.motion, sim.ex.motion_t0_ns
    split_end, travel_end = motion.starts[1], motion.starts[2]
    sim.run(int((reply.duration + 1.0) / DT))
    assert sim.ex.motion is None
    t = np.array([(sp.stamp_ns - t0) / 1e9 for sp in sim.setpoints])
    q = sim.positions()
    travelling = q[(t >= split_end) & (t <= travel_end)]
    assert len(travelling) > 10
    tops = np.array([planner.highest_point(x) for x in travelling])
    assert tops.max() < under, (
        f"the highest point is {tops.max():.4f} m in the travel, not under {under:.4f}"
    )
    assert tops.max() <= under - CONFIG.duck_clearance_m + 1e-9
    spacing = travelling[:, 1] - travelling[:, 0]
    assert np.ptp(spacing) <= END_TOL, "the split changed during the travel"
    assert spacing[0] > q0[1] - q0[0], "ducking splits the carriages further apart"
    np.testing.assert_allclose(q[-1][:2], q0[:2] + travel, atol=END_TOL, rtol=0)
    np.testing.assert_allclose(q[-1][2:], q0[2:], atol=END_TOL, rtol=0)
    assert q[-1][1] - q[-1][0] == pytest.approx(q0[1] - q0[0], abs=END_TOL)
    assert_within_limits(at_rest_before(q0, q), LIMITS, what="duck")
    assert sim.final(reply.goal_id).state == "succeeded"


def test_duck_refusals():
    sim = Sim(Q_DUCK)
    too_low = sim.submit(type="duck", under_height=0.1, travel=0.2)
    assert not too_low.accepted and too_low.reason == "unreachable", too_low
    off_rail = sim.submit(
        type="duck", under_height=sim.ex.planner.highest_point(Q_DUCK) - 0.05, travel=0.8
    )
    assert not off_rail.accepted and off_rail.reason == "joint_limits", off_rail
    assert "slider2" in off_rail.message
    assert sim.ex.motion is None


# ---------------------------------------------------------------------------- 6. hold_pose
BASE_SPEED = 0.2  # m/s along +x
HOLD_TRANSIENT_S = 0.5  # after this the end point is world-fixed ...
HOLD_TOL_M = 0.003  # ... within this


def odometry(every: int = 1, until_tick: int | None = None):
    """A before_tick hook: the base at BASE_SPEED from the epoch, published every `every` ticks."""

    def feed(sim, i):
        if i % every == 0 and (until_tick is None or i < until_tick):
            elapsed = (sim.now - T0_NS) / 1e9
            sim.ex.on_odom(
                BaseOdom(stamp_ns=sim.now, x=BASE_SPEED * elapsed, vx=BASE_SPEED), sim.now
            )

    return feed


def start_hold(q0, every=1, until_tick=None):
    sim = Sim(q0)
    feed = odometry(every, until_tick)
    feed(sim, 0)
    reply = sim.submit(type="hold_pose")
    assert reply.accepted and reply.duration is None, reply
    return sim, reply, feed


def world_x(sim) -> np.ndarray:
    """x of the carriages' midpoint (so of the whole arm above them) in the world, at each
    setpoint's time: midpoint in the arm frame plus the base's x then."""
    q = sim.positions()
    stamps = np.array([sp.stamp_ns for sp in sim.setpoints])
    return (q[:, 0] + q[:, 1]) / 2 + BASE_SPEED * (stamps - T0_NS) / 1e9


@pytest.mark.parametrize("every", [1, 10], ids=["odom_every_tick", "odom_every_10_ticks"])
def test_hold_pose_keeps_the_end_point_world_fixed(every):
    """hold_pose tracks a target moving at -vx; planned in the target's frame, it does not lag:
    world-fixed within a few mm after the short transient while the carriages reach 0.2 m/s."""
    sim, reply, feed = start_hold(np.array([0.6, 0.9, 0.3, -0.5, 1.2, 0.1]), every)
    sim.run(int(1.5 / DT), feed)
    x = world_x(sim)
    settled = x[int(HOLD_TRANSIENT_S / DT) :]
    off = np.abs(settled - x[0]).max()  # the pose held: where the first setpoint applies
    assert off <= HOLD_TOL_M, f"the end point drifts {off * 1000:.1f} mm after {HOLD_TRANSIENT_S} s"


def test_hold_pose_carriages_never_move_with_the_base():
    """At the start of hold_pose the carriages only ever move against the base (never with it)."""
    sim, reply, feed = start_hold(np.array([0.6, 0.9, 0.3, -0.5, 1.2, 0.1]))
    sim.run(int(0.5 / DT), feed)
    v = sim.velocities()[:, :2]
    assert v.max() <= VEL_TOL, f"the carriages moved with the base at {v.max() * 1000:.1f} mm/s"


@pytest.mark.parametrize("every", [1, 10], ids=["odom_every_tick", "odom_every_10_ticks"])
def test_hold_pose_aborts_at_the_rail_before_the_margin(every):
    sim, reply, feed = start_hold(np.array([0.25, 0.55, 0.3, -0.5, 1.2, 0.1]), every)
    sim.run(int(5.0 / DT), feed)
    assert sim.ex.motion is None
    final = sim.final(reply.goal_id)
    assert final.state == "aborted" and final.reason == "rail_limit", final
    q = sim.positions()
    margin = CONFIG.rail_margin_m
    assert q[:, :2].min() >= LOWER[0] + margin - 1e-9, (
        "a carriage came within rail_margin_m of its limit"
    )
    assert q[:, :2].max() <= UPPER[0] - margin + 1e-9
    assert np.all(np.abs(sim.velocities()[-1]) <= VEL_TOL)
    assert_within_limits(at_rest_before(q[0], q), LIMITS, what="hold_pose and its stop")
    # hold_time_left_s: on the progress statuses, the time to the rail margin at the base's speed
    active = [
        s
        for s in sim.statuses
        if s.goal_id == reply.goal_id and s.state == "active" and s.hold_time_left_s is not None
    ]
    assert len(active) >= 5, "no hold_time_left_s on the hold_pose statuses"
    by_stamp = {sp.stamp_ns - sim.ex.lead_ns: np.array(sp.position) for sp in sim.setpoints}
    for s in active:
        here = by_stamp[s.stamp_ns]
        expected = (min(here[0], here[1]) - (LOWER[0] + margin)) / BASE_SPEED
        assert s.hold_time_left_s == pytest.approx(expected, abs=0.05)
    left = [s.hold_time_left_s for s in active]
    assert all(b < a for a, b in zip(left, left[1:])), "hold_time_left_s does not count down"


def test_after_an_aborted_hold_the_rest_point_is_streamed_for_the_tail():
    """Regression: after a hold aborts (rail_limit) and its stop ends, the final point is streamed
    for tail_s like after any other motion (the stop's time is counted from the stop's start)."""
    sim, reply, feed = start_hold(np.array([0.25, 0.55, 0.3, -0.5, 1.2, 0.1]))
    sim.run(int(5.0 / DT), feed)
    assert sim.final(reply.goal_id).reason == "rail_limit"
    q = sim.positions()
    held = int(np.sum(np.all(q == q[-1], axis=1)))
    assert held >= int(CONFIG.tail_s / DT), (
        f"the final point was streamed {held} times, not for tail_s"
    )


def test_hold_pose_aborts_when_odometry_stops():
    sim, reply, feed = start_hold(np.array([0.6, 0.9, 0.3, -0.5, 1.2, 0.1]), until_tick=200)
    sim.run(int(3.0 / DT), feed)
    assert sim.ex.motion is None
    final = sim.final(reply.goal_id)
    assert final.state == "aborted" and final.reason == "odometry_lost", final
    aborted_s = (final.stamp_ns - T0_NS) / 1e9
    last_odom_s = 199 * DT
    assert CONFIG.odom_timeout_s - 0.05 <= aborted_s - last_odom_s <= CONFIG.odom_timeout_s + 0.05
    assert np.all(np.abs(sim.velocities()[-1]) <= VEL_TOL)
    assert_within_limits(
        at_rest_before(sim.positions()[0], sim.positions()), LIMITS, what="odometry lost"
    )


def test_hold_pose_without_odometry_is_refused():
    sim = Sim(Q_MID)
    reply = sim.submit(type="hold_pose")
    assert not reply.accepted and reply.reason == "no_odometry", reply
    stale = Sim(Q_MID)
    stale.ex.on_odom(BaseOdom(stamp_ns=T0_NS - int(2e9), x=0.0, vx=0.2), T0_NS - int(2e9))
    assert stale.submit(type="hold_pose").reason == "no_odometry"


# ---------------------------------------------------------------------------- 7. gating
SUPERVISED = dataclasses.replace(CONFIG, supervisor_required=True)


def test_supervisor_required_without_a_mode_is_not_ready():
    sim = Sim(Q_MID, SUPERVISED)
    with pytest.raises(NotReadyError) as err:
        sim.submit(type="joint", joints=list(Q_MID + 0.05))
    assert err.value.field == "mode"
    sim.ex.on_mode(mode("TELEOP", sim.now), sim.now)
    with pytest.raises(NotReadyError, match="TELEOP"):
        sim.submit(type="joint", joints=list(Q_MID + 0.05))
    assert sim.ex.motion is None


def test_supervisor_ready_accepts_and_fault_aborts_the_motion():
    sim = Sim(Q_MID, SUPERVISED)
    sim.ex.on_mode(mode("READY", sim.now), sim.now)
    reply = sim.submit(type="joint", joints=list(Q_MID + np.array([0.1, 0.1, 0.5, 0.5, 0.5, 0.5])))
    assert reply.accepted
    for _ in range(50):
        assert sim.step() is not None
    sim.ex.on_mode(mode("FAULT", sim.now), sim.now)
    assert sim.step() is None
    assert sim.ex.motion is None and sim.step() is None
    final = sim.final(reply.goal_id)
    assert final.state == "aborted" and "FAULT" in final.reason, final


def test_supervisor_mode_goes_stale():
    sim = Sim(Q_MID, SUPERVISED)
    sim.ex.on_mode(mode("READY", sim.now), sim.now)
    sim.now += int((CONFIG.mode_timeout_s + 0.1) * 1e9)
    sim.feed()
    with pytest.raises(NotReadyError):
        sim.submit(type="joint", joints=list(Q_MID + 0.05))


def test_drives_not_enabled_is_not_ready_naming_the_drive():
    sim = Sim(Q_MID)
    drives = [ENABLED] * 6
    drives[3] = "SWITCH ON DISABLED"
    sim.ex.on_joint_state(joint_state(Q_MID, sim.now, drives), sim.now)
    with pytest.raises(NotReadyError) as err:
        sim.submit(type="joint", joints=list(Q_MID + 0.05))
    assert err.value.field == "drive_state"
    assert "joint2 SWITCH ON DISABLED" in err.value.message
    assert "slider1" not in err.value.message


def test_drives_dropping_out_during_a_motion_stops_the_stream():
    sim = Sim(Q_MID)
    reply = sim.submit(type="joint", joints=list(Q_MID + 0.2))
    for _ in range(20):
        sim.step()
    sim.ex.on_joint_state(joint_state(sim.q, sim.now, "FAULT"), sim.now)
    assert sim.ex.tick(sim.now) is None
    sim.statuses += sim.ex.drain_statuses()
    assert sim.final(reply.goal_id).state == "aborted"
    assert sim.final(reply.goal_id).reason == "drives_not_enabled"


def test_no_joint_state_is_not_ready():
    ex = Executor(KIN, CONFIG)
    with pytest.raises(NotReadyError):
        ex.submit(MotionGoal(type="joint", joints=list(Q_MID)), T0_NS)


def test_stop_goal_when_idle_succeeds_at_once():
    sim = Sim(Q_MID)
    reply = sim.submit(type="stop")
    assert reply.accepted and reply.duration == 0.0
    assert [(s.goal_id, s.state) for s in sim.statuses] == [(reply.goal_id, "succeeded")]
    assert sim.ex.motion is None and sim.step() is None


def test_stop_goal_while_moving_brakes_and_succeeds():
    sim = Sim(Q_MID)
    first = sim.submit(type="joint", joints=list(Q_MID + 0.3))
    for _ in range(100):
        sim.step()
    stop = sim.submit(type="stop")
    assert stop.accepted and stop.duration > 0
    sim.run(5000)
    assert sim.final(first.goal_id).state == "cancelled"
    assert sim.final(stop.goal_id).state == "succeeded"
    assert np.all(np.abs(sim.velocities()[-1]) <= VEL_TOL)
    assert_continuous(at_rest_before(Q_MID, sim.positions()), sim.velocities(), "stop goal")


# ---------------------------------------------------------------------------- 8. teleop jog
JOG = np.array([0.1, 0.1, 0.5, -0.5, 1.0, 2.0])  # from Q_MID: 0.6 s of it stays well inside


def jogging(velocity, every=1, until_tick=None, frame="joint"):
    """A before_tick hook sending a jog every `every` ticks until `until_tick`; records
    on_jog's answers in sim.jog_accepted and the last send in sim.last_jog_ns."""

    def feed(sim, i):
        if i % every == 0 and (until_tick is None or i < until_tick):
            sim.jog_accepted.append(
                sim.ex.on_jog(
                    TeleopJog(stamp_ns=sim.now, frame=frame, velocity=list(velocity)), sim.now
                )
            )
            sim.last_jog_ns = sim.now

    return feed


def jog_sim(q0, config=CONFIG):
    sim = Sim(q0, config)
    sim.jog_accepted, sim.last_jog_ns = [], None
    return sim


def sent_at(sim) -> np.ndarray:
    """The tick (ns) that sent each setpoint."""
    return np.array([sp.stamp_ns for sp in sim.setpoints]) - sim.ex.lead_ns


def test_jog_follows_the_velocity_then_the_deadman_stops_it():
    """The setpoints' velocity reaches the jog's, holds it while jogs keep coming (every
    20 ms), and once none came for deadman_timeout_s it comes down to zero (acceleration
    and jerk limited), after which the stream goes idle."""
    sim = jog_sim(Q_MID)
    sim.run(int(3.0 / DT), jogging(JOG, every=10, until_tick=int(0.6 / DT)))
    assert sim.jog_accepted and all(sim.jog_accepted)
    assert sim.ex.motion is None and sim.step() is None, "the jog never went idle"
    sent, v = sent_at(sim), sim.velocities()
    reached = np.flatnonzero(np.all(np.abs(v - JOG) <= VEL_TOL, axis=1))
    assert len(reached) and (sent[reached[0]] - T0_NS) / 1e9 < 0.3, (
        "the jog velocity was not reached"
    )
    deadline = sim.last_jog_ns + int(CONFIG.deadman_timeout_s * 1e9)
    live = (sent >= sent[reached[0]]) & (sent < deadline)
    assert np.all(np.abs(v[live] - JOG) <= VEL_TOL), (
        "the jog velocity was not held while the jog was live"
    )
    assert np.all(np.abs(v[sent == deadline + DT_NS] - JOG) > 0), "no stop once the deadman expired"
    assert np.all(np.abs(v[-1]) <= VEL_TOL)
    assert (sent[-1] - deadline) / 1e9 < 0.5, "the stop after the deadman took too long"
    assert_velocity_field_within(v, LIMITS, "jog")
    field = np.vstack([np.zeros((2, 6)), v])  # the velocity's own derivatives, from rest
    for n, lim in ((1, LIMITS.acceleration), (2, LIMITS.jerk)):
        d = np.abs(np.diff(field, n=n, axis=0)) / DT**n
        assert (d / lim).max() <= 1 + REL_TOL + 1e-9, (
            f"the jog velocity's {ORDER_NAMES[n + 1]} exceeds its limit"
        )


def test_jog_position_advances_at_constant_velocity():
    """Regression: at a constant jog velocity the position advances by velocity x dt every cycle
    (Profile.at no longer clamps past the end of a velocity-interface profile), and the
    stream stays within the limits when the jog ends."""
    sim = jog_sim(Q_MID)
    sim.run(int(1.0 / DT), jogging(JOG, every=10, until_tick=int(0.6 / DT)))
    q, v = sim.positions(), sim.velocities()
    moved = np.diff(q, axis=0) / DT  # over each cycle
    mean_v = (v[1:] + v[:-1]) / 2
    steady = np.all(np.abs(v[1:] - JOG) <= VEL_TOL, axis=1) & np.all(
        np.abs(v[:-1] - JOG) <= VEL_TOL, axis=1
    )
    assert steady.sum() > 50
    off = np.abs(moved[steady] - mean_v[steady]).max()
    assert off <= 1e-6, (
        f"at the jog velocity the position moves {off:.3g} (m or rad)/s slower than the setpoints "
        "say"
    )
    assert_within_limits(at_rest_before(Q_MID, q), LIMITS, what="jog")


# no shrinking: ~0.1 s an example
@settings(max_examples=30, phases=[Phase.explicit, Phase.reuse, Phase.generate])
@given(
    joint=st.integers(0, 5),
    sign=st.sampled_from([-1.0, 1.0]),
    fraction=st.floats(0.2, 1.0),
    distance=st.floats(0.0, 1.0),
)
def test_jog_toward_a_limit_stops_before_it(joint, sign, fraction, distance):
    """Jogging one joint (a slider: both carriages together) at a fraction of its maximum
    speed toward its limit from up to 0.15 m / 0.5 rad away, jogs kept coming: it stops
    inside every limit and carriage constraint, within the joint limits, and stays at rest."""
    q0 = Q_MID.copy()
    velocity = np.zeros(6)
    if joint < 2:
        span = distance * 0.15
        spacing = q0[1] - q0[0]
        q0[:2] = (
            (UPPER[0] - span - spacing, UPPER[0] - span)
            if sign > 0
            else (LOWER[0] + span, LOWER[0] + span + spacing)
        )
        velocity[:2] = sign * fraction * LIMITS.velocity[0]
    else:
        q0[joint] = UPPER[joint] - 0.5 * distance if sign > 0 else LOWER[joint] + 0.5 * distance
        velocity[joint] = sign * fraction * LIMITS.velocity[joint]
    assert constraints_ok(q0)
    sim = jog_sim(q0)
    sim.run(int(1.5 / DT), jogging(velocity, every=10))
    q = sim.positions()
    assert len(q) and all(sim.jog_accepted), "the jog was not taken"
    assert np.all(q >= LOWER - 1e-9) and np.all(q <= UPPER + 1e-9), "a jog passed a joint limit"
    assert KIN.within_limits(q).all(), "a jog broke a carriage constraint"
    assert sim.ex.motion is not None, "the jog ended while it was still live"
    assert np.all(np.abs(sim.velocities()[-50:]) <= VEL_TOL), (
        "not at rest at the limit while still jogging"
    )
    assert_within_limits(at_rest_before(q0, q), LIMITS, what="jog to a limit")


def test_jog_squeezing_the_carriages_stops_before_the_minimum_spacing():
    sim = jog_sim(Q_MID)
    sim.run(int(2.0 / DT), jogging([0.5, -0.5, 0, 0, 0, 0], every=10))
    q = sim.positions()
    spacing = q[:, 1] - q[:, 0]
    assert spacing.min() >= MODEL.min_carriage_spacing_m - 1e-9
    assert spacing.min() < Q_MID[1] - Q_MID[0] - 0.05, "the carriages hardly moved"
    assert np.all(np.abs(sim.velocities()[-50:]) <= VEL_TOL)


def test_jog_is_ignored_when_supervised_outside_teleop():
    sim = jog_sim(Q_MID, SUPERVISED)
    send = jogging([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    for name in ("READY", "MOVING", "FAULT"):
        sim.ex.on_mode(mode(name, sim.now), sim.now)
        for i in range(20):
            send(sim, i)
            assert sim.step() is None
    assert len(sim.jog_accepted) == 60 and not any(sim.jog_accepted)
    assert sim.ex.motion is None and not sim.setpoints


def test_a_jog_in_teleop_is_taken_when_supervised():
    """Regression: with supervisor.required, a jog in TELEOP is taken and the arm moves at the jog
    velocity (the mode is checked by on_jog itself, not by the goals' gate)."""
    command = [0.0, 0.0, 0.5, 0.0, 0.0, 0.0]
    sim = jog_sim(Q_MID, SUPERVISED)
    sim.ex.on_mode(mode("TELEOP", sim.now), sim.now)
    sim.run(200, jogging(command))
    assert all(sim.jog_accepted), "a jog in TELEOP was ignored"
    assert len(sim.setpoints) == 200
    assert sim.velocities()[-1][2] == pytest.approx(0.5, abs=VEL_TOL)
    sim.ex.on_mode(mode("READY", sim.now), sim.now)  # out of TELEOP: the jog stream stops
    assert sim.step() is None and sim.ex.motion is None


def test_jog_is_ignored_while_a_goal_is_active():
    sim = jog_sim(Q_MID)
    target = Q_MID + 0.1
    reply = sim.submit(type="joint", joints=list(target))
    send = jogging([0, 0, 1.0, 0, 0, 0])
    while sim.ex.goal.state == "active":
        send(sim, 0)
        sim.step()
    assert sim.jog_accepted and not any(sim.jog_accepted)
    np.testing.assert_allclose(sim.positions()[-1], target, atol=END_TOL, rtol=0)
    assert sim.final(reply.goal_id).state == "succeeded"
