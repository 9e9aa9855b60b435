"""The trajectory core's inputs: the newest joint state, mode, odometry and jog, each with the
time it arrived (this host's clock, ns) and its timeout, and the immutable snapshot of them that
one tick hands to the motions. Pure: every call takes the time.

A motion never asks for an input: `Executor.tick` builds one `Inputs` for the setpoint's time
and passes it to `Motion.sample(t, inputs)`, as ruckig's `update(input, output)` is given its
input.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.inputs import DropCounter, stamp_problem
from common.keys import Keys
from common.messages import BaseOdom, JointState, ModeState, TeleopJog
from services.trajectory.config import TrajectoryConfig
from services.trajectory.online import jog_problem
from services.trajectory.profiles import Limits

TELEOP = "TELEOP"


@dataclass(frozen=True)
class Inputs:
    """What one tick sees, resolved for its setpoint (stamped `setpoint_ns`, sent at `now_ns`)."""

    now_ns: int
    setpoint_ns: int
    joint_state: JointState | None
    joint_state_ns: int  # when it arrived
    mode: str | None  # the supervisor's mode now; None when stale or never
    odom: tuple[float, float] | None  # the base's (x, vx) at setpoint_ns; None when stale
    jog: tuple[str, np.ndarray] | None  # (frame, velocity) of the live jog; None: deadman, mode


class InputStore:
    """The newest of each input stream and when it arrived. `drops` counts what is dropped
    before anything acts on it (stamps outside the window around this host's clock, jogs beyond
    the limits), per key of `keys`."""

    def __init__(self, config: TrajectoryConfig, limits: Limits, drops: DropCounter, keys: Keys):
        self.config, self.limits, self.drops, self.keys = config, limits, drops, keys
        self.lead_ns = int(round(config.lead_s * 1e9))
        self.joint_state: JointState | None = None
        self.joint_state_ns = 0
        self.mode: ModeState | None = None
        self.mode_ns = 0
        self.odom: BaseOdom | None = None
        self.odom_ns = 0
        self.jog: TeleopJog | None = None
        self.jog_ns = 0

    # ------------------------------------------------------------------ arrivals
    def on_joint_state(self, state: JointState, now_ns: int) -> None:
        self.joint_state, self.joint_state_ns = state, now_ns

    def on_mode(self, mode: ModeState, now_ns: int) -> None:
        self.mode, self.mode_ns = mode, now_ns

    def on_odom(self, odom: BaseOdom, now_ns: int) -> bool:
        """Take odometry; False (dropped and counted) when its stamp is outside the window."""
        c = self.config
        problem = stamp_problem(odom.stamp_ns, now_ns, c.odom_timeout_s, c.clock_lead_s)
        if problem:
            self.drops.drop(self.keys.base_odom, problem)
            return False
        self.odom, self.odom_ns = odom, now_ns
        return True

    def jog_acceptable(self, jog: TeleopJog, now_ns: int) -> bool:
        """False (dropped and counted) for a jog stamped outside the window or beyond the limits."""
        c = self.config
        problem = stamp_problem(
            jog.stamp_ns, now_ns, c.deadman_timeout_s, c.clock_lead_s
        ) or jog_problem(jog.frame, np.array(jog.velocity), self.limits, c)
        if problem:
            self.drops.drop(self.keys.teleop_jog, problem)
            return False
        return True

    def on_jog(self, jog: TeleopJog, now_ns: int) -> None:
        self.jog, self.jog_ns = jog, now_ns  # the deadman runs from its arrival

    # ------------------------------------------------------------------ freshness
    def mode_at(self, now_ns: int) -> str | None:
        if self.mode is None or now_ns - self.mode_ns > self.config.mode_timeout_s * 1e9:
            return None
        return self.mode.mode

    def joint_state_age_s(self, now_ns: int) -> float:
        return (now_ns - self.joint_state_ns) / 1e9

    def odom_at(self, setpoint_ns: int) -> tuple[float, float] | None:
        """The base's (x, vx) at a setpoint's time, or None when odometry is stale: older than
        odom_timeout_s since it arrived (this host's clock), or stamped after the setpoint's
        time (a negative age is stale, never extrapolated backwards into a blind drive)."""
        odom, c = self.odom, self.config
        if odom is None:
            return None
        if (setpoint_ns - self.lead_ns - self.odom_ns) / 1e9 > c.odom_timeout_s:
            return None
        age = (setpoint_ns - odom.stamp_ns) / 1e9
        if age < 0 or age - c.lead_s > c.odom_timeout_s:
            return None
        return odom.x + odom.vx * age, odom.vx  # extrapolated to the setpoint's time

    def jog_at(self, setpoint_ns: int) -> tuple[str, np.ndarray] | None:
        """The newest jog for a setpoint, or None once the deadman has expired (from its
        arrival) or, with a supervisor, outside TELEOP."""
        jog = self.jog
        now_ns = setpoint_ns - self.lead_ns
        if jog is None or (now_ns - self.jog_ns) / 1e9 > self.config.deadman_timeout_s:
            return None
        if self.config.supervisor_required and self.mode_at(now_ns) != TELEOP:
            return None
        return jog.frame, np.array(jog.velocity)

    def snapshot(self, now_ns: int, setpoint_ns: int) -> Inputs:
        return Inputs(
            now_ns,
            setpoint_ns,
            self.joint_state,
            self.joint_state_ns,
            self.mode_at(now_ns),
            self.odom_at(setpoint_ns),
            self.jog_at(setpoint_ns),
        )
