"""The harness shared by the tests and the benchmarks: the subscribe-and-wait `Watcher`, free
ports, routers, services and `armctl up --sim` as real processes, and bringing the simulated
arm back after a fault. Nothing here imports pytest (the benchmarks use it without)."""

from hybrid_arm.testing.arm import (
    OPERATION_ENABLED,
    drives_enabled,
    mode_request,
    recover,
    recover_bridge,
)
from hybrid_arm.testing.motion import minimum_jerk
from hybrid_arm.testing.stack import (
    ARMCTL,
    REPO,
    START_TIMEOUT_S,
    UP_TIMEOUT_S,
    Lines,
    StackError,
    armctl_stack,
    client_session,
    endpoint,
    free_port,
    raise_priority,
    router_session,
    run_armctl,
    start_module,
    stop_process,
    wait_alive,
)
from hybrid_arm.testing.watcher import Topic, Watcher

__all__ = [
    "ARMCTL",
    "OPERATION_ENABLED",
    "REPO",
    "START_TIMEOUT_S",
    "UP_TIMEOUT_S",
    "Lines",
    "StackError",
    "Topic",
    "Watcher",
    "armctl_stack",
    "client_session",
    "drives_enabled",
    "endpoint",
    "free_port",
    "minimum_jerk",
    "mode_request",
    "raise_priority",
    "recover",
    "recover_bridge",
    "router_session",
    "run_armctl",
    "start_module",
    "stop_process",
    "wait_alive",
]
