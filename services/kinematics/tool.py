"""arm/state/tool from arm/state/joints, in a process of its own (issue 18 item 3).

In the kinematics process the tool pose cost 11 % of a core at 100 Hz (FK, validation,
packing: measured in `armctl up --sim`, against 1 % for the same service without joint
states), all of it holding the GIL that the `arm/ik` lanes need: an IK query that arrived
meanwhile, or while the tool thread was preempted holding it, waited. Here the publisher has
its own interpreter and Zenoh session; the kinematics service starts it (`ToolProcess`), the
child dies with it (PR_SET_PDEATHSIG, and it checks its parent) and is restarted if it exits
on its own. Bad joint states are dropped, counted and reported (`dropped_inputs`) as before.

    python -m services.kinematics.tool --connect ENDPOINT [--tool-rate HZ]   (started for you)
"""

from __future__ import annotations

import argparse
import ctypes
import logging
import os
import signal
import subprocess
import sys
import threading
import time

import zenoh

from common.config import load_arm_model
from common.errors import ArmError
from common.inputs import DropCounter
from common.keys import Keys
from common.messages import ENCODING
from common.service import service_parser, setup_logging
from common.session import local_endpoint, session_config_from_args
from services.kinematics.handlers import KinematicsHandlers

log = logging.getLogger("kinematics.tool")
SOURCE = "kinematics"  # its faults are the kinematics service's
TOOL_RATE_HZ = (
    100.0  # arm/state/tool at most this often: the bridge's 500 Hz FK cost a third of a core
)
STOP_TIMEOUT_S = 5.0
READY_TIMEOUT_S = 30.0  # for the child's first "ready"
RESTART_PAUSE_S = 1.0  # between restarts of a child that exited on its own
PR_SET_PDEATHSIG = 1
CLOSE_GRACE_S = 2.0  # a stopping child's orderly close, at most


class ToolPublisher:
    """arm/state/tool from arm/state/joints, at most `rate_hz`: the newest state when due (so
    it is never stale by more than one bridge cycle). Bad states are dropped and counted."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        handlers: KinematicsHandlers,
        rate_hz: float,
        drops: DropCounter,
    ):
        self.handlers, self.drops, self.key = handlers, drops, keys.state_joints
        self.period_s = 1.0 / rate_hz if rate_hz > 0 else 0.001
        self.every = rate_hz <= 0
        self.publisher = session.declare_publisher(keys.state_tool, encoding=ENCODING)
        self.sub = session.declare_subscriber(
            keys.state_joints, zenoh.handlers.RingChannel(64 if self.every else 1)
        )

    def run(self, stop: threading.Event) -> None:
        next_due = next_flush = time.monotonic()
        while not stop.wait(max(next_due - time.monotonic(), 0.0)):
            now = time.monotonic()
            next_due = max(next_due + self.period_s, now)
            if now >= next_flush:  # the summary of drops since the last warning
                next_flush = now + 1.0
                self.drops.flush()
            newest = None
            while (sample := self.sub.try_recv()) is not None:
                if self.every:
                    self._publish(sample)
                newest = sample
            if newest is not None and not self.every:
                self._publish(newest)

    def _publish(self, sample: zenoh.Sample) -> None:
        tool = self.drops.decode(self.key, self.handlers.tool_state, sample.payload.to_bytes())
        if tool is not None:
            self.publisher.put(tool, encoding=ENCODING)

    def close(self) -> None:
        self.sub.undeclare()
        self.publisher.undeclare()


# ---------------------------------------------------------------------------- the parent's side
def child_argv(args: argparse.Namespace) -> list[str]:
    """The child's command line: the parent's session, root, model and rate (a parent that only
    listens is connected to on its listen endpoints; a router's child is a client)."""
    connect = args.connect or [local_endpoint(e) for e in (args.listen or [])]
    argv = [
        sys.executable,
        "-m",
        "services.kinematics.tool",
        "--root",
        args.root,
        "--mode",
        "client" if args.mode == "router" else args.mode,
        "--tool-rate",
        str(getattr(args, "tool_rate", TOOL_RATE_HZ)),
        "--log-level",
        args.log_level,
    ]
    for endpoint in connect:
        argv += ["--connect", endpoint]
    if args.config:
        argv += ["--config", args.config]
    if args.arm_config:
        argv += ["--arm-config", args.arm_config]
    return argv


def _die_with_parent() -> None:
    """In the child before exec: SIGKILL when the parent dies (Linux; elsewhere it polls). Not
    SIGTERM: a child whose session close deadlocks on the GIL runs no Python signal handler
    and was found alive minutes after its service; it holds nothing that needs an orderly end."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass


class ToolProcess:
    """The child publisher: started in on_ready, restarted if it exits on its own, stopped
    (SIGTERM, then SIGKILL) on close."""

    def __init__(self, argv: list[str]):
        self.argv = argv
        self.proc: subprocess.Popen | None = None
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="kinematics-tool", daemon=True)

    def start(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Start the child and wait until it publishes (it says "ready" on its stdout), so the
        service's token still means that arm/state/tool is on; ArmError when it does not come up."""
        self.proc = self._spawn()
        said, first = threading.Event(), []

        def read_first_line() -> None:
            first.append(self.proc.stdout.readline())  # b"" when it exits first
            said.set()

        threading.Thread(target=read_first_line, daemon=True).start()
        if not said.wait(timeout_s) or first[0] != b"ready\n":
            self.close()
            raise ArmError(
                f"the tool publisher did not start within {timeout_s:g} s "
                f"(exit code {self.proc.returncode})"
            )
        self._thread.start()

    def _spawn(self) -> subprocess.Popen:
        return subprocess.Popen(self.argv, stdout=subprocess.PIPE, preexec_fn=_die_with_parent)

    def _watch(self) -> None:
        while not self._closing.is_set():
            code = self.proc.wait()
            if self._closing.is_set():
                return
            log.error("the tool publisher exited with %s; restarting it", code)
            if self._closing.wait(RESTART_PAUSE_S):
                return
            self.proc = self._spawn()

    def close(self) -> None:
        self._closing.set()
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._thread.is_alive():
            self._thread.join(STOP_TIMEOUT_S)


# ---------------------------------------------------------------------------- the child
def _serve(args: argparse.Namespace, stop: threading.Event) -> None:
    keys, model = Keys(args.root), load_arm_model(args.arm_config)
    with zenoh.open(session_config_from_args(args)) as session:
        fault_pub = session.declare_publisher(keys.fault, encoding=ENCODING)
        drops = DropCounter(SOURCE, lambda fault: fault_pub.put(fault.to_bytes()))
        tool = ToolPublisher(session, keys, KinematicsHandlers(model), args.tool_rate, drops)
        parent = os.getppid()
        watcher = threading.Thread(target=lambda: _watch_parent(parent, stop), daemon=True)
        watcher.start()
        print("ready", flush=True)  # the parent waits for this line (ToolProcess.start)
        tool.run(stop)
        tool.close()
        fault_pub.undeclare()


def _watch_parent(parent: int, stop: threading.Event) -> None:
    while not stop.wait(0.5):  # where PR_SET_PDEATHSIG is missing
        if os.getppid() != parent:
            stop.set()
    # Stopping (a signal, or the parent gone): the orderly close gets CLOSE_GRACE_S; a child
    # whose parent died must not outlive it, and a Zenoh session's close can hang (a CI run
    # found an orphan minutes later), so then it ends without one.
    time.sleep(CLOSE_GRACE_S)
    os._exit(0)


def main() -> int:
    parser = service_parser(
        "kinematics.tool", "arm/state/tool from arm/state/joints (started by the kinematics)"
    )
    parser.add_argument("--tool-rate", type=float, default=TOOL_RATE_HZ, metavar="HZ")
    args = parser.parse_args()
    setup_logging(args.log_level)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    _serve(args, stop)
    return 0


if __name__ == "__main__":
    sys.exit(main())
