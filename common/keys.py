"""Key expressions of the contract under a configurable root (default `arm`)."""

from __future__ import annotations

from dataclasses import dataclass

DEFAULT_ROOT = "arm"


@dataclass(frozen=True)
class Keys:
    """Every key expression, e.g. Keys("robot7/arm").ik == "robot7/arm/ik"."""

    root: str = DEFAULT_ROOT

    def __post_init__(self) -> None:
        root = self.root.strip("/")
        if not root or any(c in root for c in "*$?#") or "//" in root:
            raise ValueError(
                f"root: {self.root!r} is not a plain key expression like 'arm' or 'robot7/arm'"
            )
        object.__setattr__(self, "root", root)

    def _k(self, suffix: str) -> str:
        return f"{self.root}/{suffix}"

    @property
    def ik(self) -> str:
        return self._k("ik")

    @property
    def fk(self) -> str:
        return self._k("fk")

    @property
    def state_joints(self) -> str:
        return self._k("state/joints")

    @property
    def state_tool(self) -> str:
        return self._k("state/tool")

    @property
    def state_all(self) -> str:
        return self._k("state/**")

    @property
    def cmd_joints(self) -> str:
        return self._k("cmd/joints")

    @property
    def cmd_all(self) -> str:
        return self._k("cmd/**")

    @property
    def motion_goal(self) -> str:
        return self._k("motion/goal")

    @property
    def motion_cancel(self) -> str:
        return self._k("motion/cancel")

    @property
    def motion_status(self) -> str:
        return self._k("motion/status")

    @property
    def mode(self) -> str:
        return self._k("mode")

    @property
    def mode_request(self) -> str:
        return self._k("mode/request")

    @property
    def base_odom(self) -> str:
        return self._k("base/odom")

    @property
    def teleop_jog(self) -> str:
        return self._k("teleop/jog")

    @property
    def fault(self) -> str:
        return self._k("fault")

    @property
    def info(self) -> str:
        return self._k("info")

    @property
    def bridge_stats(self) -> str:
        return self._k("bridge/stats")

    @property
    def recorder_stats(self) -> str:
        return self._k("recorder/stats")

    @property
    def log_trajectory(self) -> str:
        return self._k("log/trajectory")

    @property
    def log_supervisor(self) -> str:
        return self._k("log/supervisor")

    @property
    def world(self) -> str:
        """The world service's queryable: get, put, remove, replace (docs/world.md)."""
        return self._k("world")

    @property
    def world_state(self) -> str:
        return self._k("world/state")

    @property
    def everything(self) -> str:
        return self._k("**")

    def cmd(self, name: str) -> str:
        """Drive commands: `arm/cmd/enable`, `disable`, `quick_stop`, `fault_reset`."""
        return self._k(f"cmd/{name}")

    def sim(self, name: str) -> str:
        """Simulation controls and fault injection: `arm/sim/<name>`."""
        return self._k(f"sim/{name}")

    def alive(self, service: str = "*") -> str:
        return self._k(f"alive/{service}")

    def service_of(self, alive_key: str) -> str:
        """`arm/alive/kinematics` -> `kinematics`."""
        return str(alive_key).rsplit("/", 1)[-1]
