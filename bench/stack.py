"""A private loopback Zenoh setup for the benchmarks.

A router session in this process listening on tcp/127.0.0.1:<free port>, the kinematics service
and the echo queryable as subprocesses connected to it in client mode, and a client-mode
session for the benchmark. Readiness is their liveliness tokens, then one good reply each.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path

import zenoh

from bench._util import free_port
from bench.echo import ECHO_ALIVE, ECHO_KEY
from common.keys import Keys
from common.messages import ENCODING, pack, unpack
from common.session import session_config

log = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parent.parent
READY_TIMEOUT_S = 60.0
KEYS = Keys()


@dataclass
class Stack:
    endpoint: str
    session: zenoh.Session  # client mode, connected to the router
    pids: dict[str, int]  # of the subprocesses: kinematics, echo

    def querier(self, key: str, timeout_s: float = 30.0) -> zenoh.Querier:
        return self.session.declare_querier(key, timeout=timeout_s)


def call(querier: zenoh.Querier, payload: bytes) -> bytes:
    """One query; the first reply's bytes (what armctl.client.query waits for)."""
    reply = querier.get(payload=payload, encoding=ENCODING).recv()
    if reply.ok is None:
        raise RuntimeError(f"error reply: {unpack(reply.err.payload.to_bytes())!r}")
    return reply.ok.payload.to_bytes()


def cpu_seconds(pid: int) -> float:
    """User + system CPU time a process has used so far (from /proc/<pid>/stat)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _wait_alive(
    session: zenoh.Session, procs: dict[str, subprocess.Popen], tokens: dict[str, str]
) -> None:
    events = {name: threading.Event() for name in tokens}
    subs = [
        session.liveliness().declare_subscriber(
            key,
            lambda s, e=events[name]: e.set() if s.kind == zenoh.SampleKind.PUT else None,
            history=True,
        )
        for name, key in tokens.items()
    ]
    deadline = time.monotonic() + READY_TIMEOUT_S
    try:
        for name, event in events.items():
            while not event.wait(0.2):  # wakes only to notice a subprocess that died
                if procs[name].poll() is not None:
                    raise RuntimeError(
                        f"{name} exited with {procs[name].returncode} before it was ready"
                    )
                if time.monotonic() > deadline:
                    raise TimeoutError(
                        f"no liveliness token {tokens[name]} within {READY_TIMEOUT_S:g} s"
                    )
            log.info("%s is alive", name)
    finally:
        for sub in subs:
            sub.undeclare()


def _stop(name: str, proc: subprocess.Popen, logfile: Path) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop on SIGTERM; killing pid %d", name, proc.pid)
            proc.kill()
            proc.wait()
    if proc.returncode not in (0, -15):
        log.warning(
            "%s exited with %s; its log:\n%s", name, proc.returncode, logfile.read_text()[-2000:]
        )


@contextmanager
def running_stack() -> Iterator[Stack]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    commands = {
        "kinematics": [
            sys.executable,
            "-m",
            "services.kinematics",
            "--connect",
            endpoint,
            "--log-level",
            "WARNING",
        ],
        "echo": [sys.executable, "-m", "bench.echo", "--connect", endpoint],
    }
    tokens = {"kinematics": KEYS.alive("kinematics"), "echo": ECHO_ALIVE}
    with tempfile.TemporaryDirectory(prefix="bench-") as tmp, ExitStack() as stack:
        router = stack.enter_context(zenoh.open(session_config(listen=[endpoint], mode="router")))
        session = stack.enter_context(zenoh.open(session_config(connect=[endpoint], mode="client")))
        log.info("router %s listening on %s", router.zid(), endpoint)
        procs = {}
        for name, cmd in commands.items():
            logfile = Path(tmp) / f"{name}.log"
            out = stack.enter_context(open(logfile, "w"))
            procs[name] = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
            stack.callback(_stop, name, procs[name], logfile)
        _wait_alive(session, procs, tokens)
        ready = Stack(endpoint, session, {name: proc.pid for name, proc in procs.items()})
        # first good replies: the service answers a real request, the echo its payload
        reply = unpack(
            call(ready.querier(KEYS.ik), pack({"position": [0.3, 0.2, 0.4], "pitch": 0.0}))
        )
        if not reply.get("solutions"):
            raise RuntimeError(f"arm/ik gave no solutions for a reachable target: {reply!r}")
        if call(ready.querier(ECHO_KEY), b"ping") != b"ping":
            raise RuntimeError("echo did not echo")
        yield ready
