"""The services of the stack, in start order: the one list `armctl up` (and compose) run."""

from __future__ import annotations

import sys
from dataclasses import dataclass


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    module: str
    sim_flag: bool = False  # takes --sim (simulated drives)
    out_flag: bool = False  # takes --out DIR (where it writes)
    world_flag: bool = False  # takes --world FILE (the obstacles it starts with)

    def command(
        self,
        connect: str,
        root: str,
        sim: bool,
        python: str = sys.executable,
        out_dir: str | None = None,
        physics: str | None = None,
        world_file: str | None = None,
    ) -> list[str]:
        cmd = [python, "-m", self.module, "--connect", connect, "--root", root]
        if sim and self.sim_flag:
            cmd.append("--sim")
            if physics is not None:  # the simulated drives' physics: axes (default) or twin
                cmd += ["--physics", physics]
        if out_dir is not None and self.out_flag:
            cmd += ["--out", out_dir]
        if world_file is not None and self.world_flag:
            cmd += ["--world", world_file]
        return cmd


# The supervisor comes last: it
# quick-stops on a required service it sees go away, so the others are up before it watches.
# The world always runs (no file: an empty world, version 0), so obstacles can be added at run
# time (`armctl world add`, a perception host) without restarting the stack; it starts before
# the trajectory, which checks goals against it (docs/world.md).
STACK: tuple[ServiceSpec, ...] = (
    ServiceSpec("motor_bridge", "services.motor_bridge", sim_flag=True),
    ServiceSpec("world", "services.world", world_flag=True),
    ServiceSpec("kinematics", "services.kinematics"),
    ServiceSpec("trajectory", "services.trajectory"),
    ServiceSpec("supervisor", "services.supervisor"),
)

# `armctl up --record DIR` (and compose) add the recorder, first, so it sees the others start.
RECORDER = ServiceSpec("recorder", "services.recorder", out_flag=True)


def stack_services(record: bool) -> tuple[ServiceSpec, ...]:
    return ((RECORDER,) if record else ()) + STACK
