"""The services of the stack, in start order: the one list `armctl up` (and compose) run."""
from __future__ import annotations

import sys
from dataclasses import dataclass


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    module: str
    sim_flag: bool = False   # takes --sim (simulated drives)

    def command(self, connect: str, root: str, sim: bool, python: str = sys.executable) -> list[str]:
        cmd = [python, "-m", self.module, "--connect", connect, "--root", root]
        if sim and self.sim_flag:
            cmd.append("--sim")
        return cmd


# Each later issue adds its service here (the recorder next). The supervisor comes last: it
# quick-stops on a required service it sees go away, so the others are up before it watches.
STACK: tuple[ServiceSpec, ...] = (
    ServiceSpec("motor_bridge", "services.motor_bridge", sim_flag=True),
    ServiceSpec("kinematics", "services.kinematics"),
    ServiceSpec("trajectory", "services.trajectory"),
    ServiceSpec("supervisor", "services.supervisor"),
)
