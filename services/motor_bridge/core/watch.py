"""The services the arm needs while it moves, and what the loss of one means. Pure.

The bridge watches their liveliness tokens itself and stops in its next cycle, without waiting
for the supervisor's hop (issue 18): the supervisor whenever a drive is enabled (or asked to
be), the trajectory service while its goal streams. Any other loss is only noted: an orderly
stop of the stack, a supervisor restarting while nothing moves, a trajectory service between
goals. A stop of this kind is latched like the bridge's other faults.
"""

from __future__ import annotations

from services.motor_bridge.core.types import FaultEvent

SUPERVISOR, TRAJECTORY = "supervisor", "trajectory"
WATCHED = (SUPERVISOR, TRAJECTORY)


def loss_fault(service: str, enabled: bool, streaming: bool) -> FaultEvent | None:
    """The fault that stops the drives when `service`'s token went away, or None."""
    if service == SUPERVISOR and enabled:
        return FaultEvent(
            "supervisor_lost", None, "the supervisor's liveliness token went away; quick stop"
        )
    if service == TRAJECTORY and streaming:
        return FaultEvent(
            "trajectory_lost",
            None,
            "the trajectory service's liveliness token went away while "
            "its goal streamed; quick stop",
        )
    return None
