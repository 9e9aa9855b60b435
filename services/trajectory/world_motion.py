"""The executor and a changing world (issue 16). Pure, like the executor.

A new arm/world/state (a new version, or other obstacles) replaces the planner's world for the
goals checked from then on, and:
- when the arm's pose is inside a margin of the new world, a `pose_in_collision` warning goes
  to arm/fault (the supervisor is told; nothing is faulted: the world is the truth, and only
  goals that move out of it are taken);
- when an offline motion with an active goal is streaming, the rest of it (from the last
  setpoint sent) is re-checked against the new world: `take_recheck` gives the ticket,
  `run_recheck` does the long part on any thread (it reads only the ticket), and
  `apply_recheck` on the owner aborts the goal with `collision` and stops the arm
  (jerk-limited) when the rest collides. A ticket whose motion was replaced meanwhile is
  checked again on the motion running then; one for an older world is dropped (the newer
  world's own ticket follows).
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import numpy as np

from common.messages import Fault
from hybrid_arm.collision.messages import WorldState
from hybrid_arm.collision.world import World
from services.trajectory.planner import Refused
from services.trajectory.world_check import (
    Recheck,
    WorldProblem,
    clearance_text,
    path_problem,
    run_recheck,
)

if TYPE_CHECKING:
    from services.trajectory.executor import Commanded
    from services.trajectory.goals import Goal, GoalBook
    from services.trajectory.inputs import InputStore
    from services.trajectory.motions import Motion
    from services.trajectory.planner import Planner

log = logging.getLogger("trajectory")
SOURCE = "trajectory"


class WorldMixin:
    """Executor methods for a world that changes; see the module's doc."""

    if TYPE_CHECKING:  # what the Executor provides
        goals: GoalBook
        planner: Planner
        inputs: InputStore
        generation: int
        motion_t0_ns: int
        last: Commanded | None
        faults: list[Fault]
        recheck_pending: Recheck | None

        @property
        def motion(self) -> Motion | None: ...
        def _begin(self, motion: Motion, t0_ns: int) -> None: ...
        def _finish(self, goal: Goal, state: str, reason: str, now_ns: int) -> None: ...

    def on_world(self, state: WorldState, now_ns: int) -> None:
        """arm/world/state: the goals checked from now on are checked against this world."""
        old = self.planner.world
        world = World(tuple(state.obstacles), state.version)
        self.planner.world = world
        if old is not None and old.version == world.version and old.obstacles == world.obstacles:
            return  # the periodic repeat of the same world: already in force, already checked
        self._warn_if_inside(world, now_ns)
        self._queue_recheck()

    def _pose(self) -> np.ndarray | None:
        if self.motion is not None and self.last is not None:
            return self.last.state.position
        js = self.inputs.joint_state
        return None if js is None else np.array(js.position)

    def _warn_if_inside(self, world: World, now_ns: int) -> None:
        q = self._pose()
        if q is None:
            return
        problem = path_problem(self.planner.checker, world, q[None], 1.0, self.planner.base_x_m)
        if problem is None:
            return
        message = (
            f"world version {world.version} puts the arm inside the margin: "
            f"{clearance_text(problem.hit)}; only goals that move out of it are taken"
        )
        log.warning("%s", message)
        self.faults.append(
            Fault(
                stamp_ns=now_ns,
                source=SOURCE,
                code="pose_in_collision",
                message=message,
                severity="warning",
            )
        )

    def _queue_recheck(self) -> None:
        goal, motion, world = self.goals.active, self.motion, self.planner.world
        if goal is None or goal.type == "stop" or world is None or self.last is None:
            return
        if motion is None or motion.duration is None:
            return  # idle, or an online motion (checked every cycle)
        t_from = max((self.last.stamp_ns - self.motion_t0_ns) / 1e9, 0.0)
        if t_from >= motion.duration:
            return
        self.recheck_pending = Recheck(
            motion, self.generation, goal.goal_id, t_from, world, self.planner.base_x_m
        )

    def take_recheck(self) -> Recheck | None:
        ticket, self.recheck_pending = self.recheck_pending, None
        return ticket

    def run_recheck(self, ticket: Recheck) -> WorldProblem | None:
        return run_recheck(self.planner.checker, ticket, self.planner.dt)

    def apply_recheck(self, ticket: Recheck, problem: WorldProblem | None, now_ns: int) -> None:
        """On the owner: abort and stop when the rest of the motion collides."""
        if ticket.world is not self.planner.world:
            return  # a newer world came meanwhile: its own ticket checks the motion
        if ticket.generation != self.generation:
            self._queue_recheck()  # replaced meanwhile (it may stream on a while): check that
            return
        goal = self.goals.active
        if problem is None or goal is None or goal.goal_id != ticket.goal_id:
            return
        assert self.last is not None  # the same motion as when the ticket was taken: streaming
        reason = (
            f"collision: the world changed (version {ticket.world.version}): {problem.message()}"
        )
        log.warning("aborted goal %s: %s", goal.goal_id, reason)
        self._finish(goal, "aborted", reason, now_ns)
        self._begin(self.planner.stop(self.last.state), self.last.stamp_ns)

    def refuse_if_inside(self, what: str, q: np.ndarray) -> None:
        """Refused (`collision`) when the pose is inside a margin of the world: for goals that
        cannot move out of it (hold_pose keeps the pose)."""
        world = self.planner.world
        if world is None:
            return
        problem = path_problem(self.planner.checker, world, q[None], 1.0, self.planner.base_x_m)
        if problem is not None:
            raise Refused(
                "collision",
                f"{what}: the arm is inside the margin ({clearance_text(problem.hit)}) and a "
                f"{what} does not move out of it",
            )

    def recheck_now(self, now_ns: int) -> None:
        """take, run and apply at once (simulated time, tests)."""
        ticket = self.take_recheck()
        if ticket is not None:
            self.apply_recheck(ticket, self.run_recheck(ticket), now_ns)

    def drain_faults(self) -> list[Fault]:
        out, self.faults = self.faults, []
        return out
