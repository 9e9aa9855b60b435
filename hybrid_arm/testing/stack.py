"""Processes for stack tests and benchmarks: a router on a free loopback port, single services
as `python -m <module>`, `armctl up --sim` as a user runs it, liveliness tokens to wait on,
and an orderly stop. No pytest here: the benchmarks use it too."""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import zenoh

from common.session import session_config

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
ARMCTL = [sys.executable, "-m", "armctl"]
START_TIMEOUT_S = 30.0  # a single service's liveliness token
UP_TIMEOUT_S = 60.0  # `armctl up --sim` until it prints "stack up"
STOP_TIMEOUT_S = 10.0


def die_with_parent() -> None:
    """A `preexec_fn`: the child gets SIGTERM when the test run that started it dies, even by
    SIGKILL or a CI timeout, so no service outlives it (Linux PR_SET_PDEATHSIG)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # elsewhere the fixtures' orderly stop is all there is


class StackError(RuntimeError):
    """A process of the stack did not come up (its output is in the message)."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bound to port 0, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def raise_priority(niceness: int = -10) -> None:
    """Run this process (and the threads it starts afterwards, which inherit it) at `niceness`,
    as `armctl up` runs the stack: at a lower priority a loaded machine starves the measuring
    client rather than the stack. Ignored without the permission."""
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, 0, niceness)


@contextlib.contextmanager
def router_session(listen: str | None = None) -> Iterator[tuple[str, zenoh.Session]]:
    """A router in this process: (its endpoint, its session)."""
    ep = listen or endpoint(free_port())
    session = zenoh.open(session_config(listen=[ep], mode="router"))
    try:
        yield ep, session
    finally:
        session.close()


def client_session(ep: str) -> zenoh.Session:
    return zenoh.open(session_config(connect=[ep], mode="client"))


def wait_alive(
    session: zenoh.Session,
    key: str,
    timeout_s: float = START_TIMEOUT_S,
    proc: subprocess.Popen | None = None,
) -> None:
    """Block until the liveliness token `key` is seen (fail fast if `proc` exits)."""
    seen = threading.Event()

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            seen.set()

    sub = session.liveliness().declare_subscriber(key, on_token, history=True)
    try:
        waited = 0.0
        while not seen.wait(0.25):
            waited += 0.25
            if proc is not None and proc.poll() is not None:
                raise RuntimeError(
                    f"{proc.args!r} exited with {proc.returncode} before {key} was alive"
                )
            if waited >= timeout_s:
                raise TimeoutError(f"no liveliness token {key} within {timeout_s} s")
    finally:
        sub.undeclare()


def start_module(
    module: str, connect: str, *extra: str, log_path: Path | None = None, env: dict | None = None
) -> subprocess.Popen:
    """`python -m module --connect connect extra...` from the repository, output to `log_path`."""
    out: IO | int = open(log_path, "wb") if log_path else subprocess.DEVNULL  # noqa: SIM115 (the child's)
    return subprocess.Popen(
        [sys.executable, "-m", module, "--connect", connect, *extra],
        cwd=REPO,
        stdout=out,
        stderr=subprocess.STDOUT,
        env=dict(os.environ, **(env or {})),
        preexec_fn=die_with_parent,
    )


def stop_process(proc: subprocess.Popen, timeout_s: float = STOP_TIMEOUT_S) -> int:
    """SIGTERM, then SIGKILL after `timeout_s`: the return code."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def run_armctl(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*ARMCTL, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


class Lines:
    """Lines of a child's stdout, readable with a timeout."""

    def __init__(self, proc: subprocess.Popen):
        self.q: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        self.all: list[str] = []  # every line so far, read or not (for failure messages)
        threading.Thread(
            target=self._pump, args=(proc.stdout,), name="child-output", daemon=True
        ).start()

    def _pump(self, stream: IO[str]) -> None:
        for line in stream:
            self.all.append(line)
            self.q.put(line)
        self.q.put(None)

    def wait_for(self, text: str, timeout_s: float) -> str:
        """The next line containing `text`; queue.Empty after `timeout_s` without a line,
        AssertionError when the stream ends first."""
        while True:
            line = self.q.get(timeout=timeout_s)
            if line is None:
                raise AssertionError(f"stream ended before {text!r}; got {self.seen}")
            self.seen.append(line)
            if text in line:
                return line


@contextlib.contextmanager
def armctl_stack(
    *extra: str, env: dict | None = None, up_timeout_s: float = UP_TIMEOUT_S
) -> Iterator[tuple[str, subprocess.Popen, Lines]]:
    """`armctl up --sim` on a free port, as a user would run it: yields (endpoint, proc, lines).
    `extra`: more arguments of `armctl up` (e.g. "--record", DIR). StackError with its output
    when it does not come up within `up_timeout_s`."""
    ep = endpoint(free_port())
    proc = subprocess.Popen(
        [*ARMCTL, "up", "--sim", "--listen", ep, *extra],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1", **(env or {})),
        preexec_fn=die_with_parent,
    )
    lines = Lines(proc)
    try:
        try:
            lines.wait_for("stack up", up_timeout_s)
        except (queue.Empty, AssertionError):
            tail = "".join(lines.all[-20:])
            raise StackError(
                f"armctl up --sim did not come up within {up_timeout_s:g} s:\n{tail}"
            ) from None
        log.info("stack up on %s", ep)
        yield ep, proc, lines
    finally:
        stop_process(proc, 30.0)  # SIGTERM: the services stop in order
