"""A python-can-remote server on 127.0.0.1 as a real shared CAN bus between processes (the
simulated drives in one, the bridge or armctl in another), and the priority real drives have."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

from hybrid_arm.testing.stack import REPO, die_with_parent, free_port

#: The drives' process and the bus server run as real drives and a real bus do, on compute of
#: their own: SCHED_FIFO above the machine's other work (below the bridge's cycle thread, 20),
#: where permitted. On a loaded 2-core machine they were otherwise held off for 50-200 ms:
#: heartbeats "lost" that a drive's controller never loses.
DRIVE_PRIORITY = 10


def drive_priority() -> None:
    """A `preexec_fn`: the child at DRIVE_PRIORITY where permitted, else normal scheduling;
    it dies with the test run that started it."""
    die_with_parent()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(DRIVE_PRIORITY))
    except (PermissionError, OSError):
        pass  # normal scheduling: the tests then depend on the machine's load


def wait_for_port(port: int, proc: subprocess.Popen, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the CAN server exited with {proc.returncode}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)  # polling a port that is not open yet; nothing to wait on
    raise TimeoutError(f"no CAN server on 127.0.0.1:{port}")


def start_can_server(channel: str | None = None, priority: bool = False):
    """(process, "127.0.0.1:PORT") of a python-can-remote server over python-can's `virtual`
    bus `channel` (default: one of its own), listening and accepting clients."""
    port = free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", channel or f"bus{port}"]
        + ["-H", "127.0.0.1", "-p", str(port)],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        preexec_fn=drive_priority if priority else die_with_parent,
    )
    try:
        wait_for_port(port, server)
    except BaseException:
        server.kill()
        server.wait()
        raise
    return server, f"127.0.0.1:{port}"


def start_remote_drives(channel: str, log_path, *extra: str) -> subprocess.Popen:
    """The simulated drives in a process of their own on the python-can-remote bus `channel`
    (`start_can_server`), at DRIVE_PRIORITY where permitted; their output to `log_path`."""
    with open(log_path, "wb") as log:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(
            [sys.executable, "-m", "services.motor_bridge.sim", "--interface", "remote"]
            + ["--channel", channel, *extra],
            cwd=REPO,
            stdout=log,
            stderr=subprocess.STDOUT,
            preexec_fn=drive_priority,
        )


def remote_bridge_args(root: str, channel: str, bridge_config) -> tuple[str, ...]:
    """The bridge's arguments on the python-can-remote bus `channel` with a config file."""
    return ("--root", root, "--interface", "remote", "--channel", channel) + (
        "--bridge-config",
        str(bridge_config),
    )
