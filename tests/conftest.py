"""Shared fixtures: a real Zenoh router on a free loopback port, services as real processes."""
from __future__ import annotations

import contextlib
import os
import queue
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh
from hypothesis import HealthCheck, settings

from common.config import load_arm_model
from common.keys import Keys
from common.session import session_config

REPO = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 30.0
settings.register_profile("ci", max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
# The tests' clients measure the stack, which `armctl up` runs at nice -10: at the same
# priority, or a loaded machine starves the measuring client (its samples dropped) rather than
# the stack. Set before any session starts its threads, which inherit it.
with contextlib.suppress(OSError):
    os.setpriority(os.PRIO_PROCESS, 0, -10)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def wait_alive(session: zenoh.Session, key: str, timeout_s: float = START_TIMEOUT_S,
               proc: subprocess.Popen | None = None) -> None:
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
                raise RuntimeError(f"{proc.args} exited with {proc.returncode} before {key} was alive")
            if waited >= timeout_s:
                raise TimeoutError(f"no liveliness token {key} within {timeout_s} s")
    finally:
        sub.undeclare()


def start_module(module: str, connect: str, *extra: str, log_path: Path | None = None,
                 env: dict | None = None) -> subprocess.Popen:
    out = open(log_path, "wb") if log_path else subprocess.DEVNULL
    return subprocess.Popen([sys.executable, "-m", module, "--connect", connect, *extra],
                            cwd=REPO, stdout=out, stderr=subprocess.STDOUT,
                            env=dict(os.environ, **(env or {})))


ARMCTL = [sys.executable, "-m", "armctl"]
UP_TIMEOUT_S = 60.0


def run_armctl(*args, timeout=60):
    return subprocess.run([*ARMCTL, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


class Lines:
    """Lines of a child's stdout, readable with a timeout."""

    def __init__(self, proc: subprocess.Popen):
        self.q: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        self.all: list[str] = []          # every line so far, read or not (for failure messages)
        threading.Thread(target=self._pump, args=(proc.stdout,), daemon=True).start()

    def _pump(self, stream):
        for line in stream:
            self.all.append(line)
            self.q.put(line)
        self.q.put(None)

    def wait_for(self, text: str, timeout_s: float) -> str:
        while True:
            line = self.q.get(timeout=timeout_s)
            if line is None:
                raise AssertionError(f"stream ended before {text!r}; got {self.seen}")
            self.seen.append(line)
            if text in line:
                return line


@contextlib.contextmanager
def armctl_stack(*extra: str, env: dict | None = None):
    """`armctl up --sim` on a free port, as a user would run it: yields (endpoint, proc, lines)."""
    ep = endpoint(free_port())
    proc = subprocess.Popen([*ARMCTL, "up", "--sim", "--listen", ep, *extra], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1", **(env or {})))
    lines = Lines(proc)
    try:
        lines.wait_for("stack up", UP_TIMEOUT_S)
        yield ep, proc, lines
    finally:
        stop_process(proc, 30.0)       # SIGTERM: the services stop in order


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> int:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


@pytest.fixture(scope="session")
def model():
    return load_arm_model()


@pytest.fixture(scope="session")
def router():
    """(endpoint, router session) listening on a free loopback port."""
    ep = endpoint(free_port())
    session = zenoh.open(session_config(listen=[ep], mode="router"))
    yield ep
    session.close()


@pytest.fixture(scope="session")
def client(router):
    session = zenoh.open(session_config(connect=[router], mode="client"))
    yield session
    session.close()


@pytest.fixture(scope="session")
def small_batch_config(tmp_path_factory):
    """The default arm model with max_batch = 50, to test too_large cheaply."""
    path = tmp_path_factory.mktemp("cfg") / "arm_model.toml"
    path.write_text("[ik]\nmax_batch = 50\n")
    return path


@pytest.fixture(scope="session")
def kinematics_service(router, client, small_batch_config, tmp_path_factory):
    """The kinematics service, as its own process, on the shared router (max_batch = 50)."""
    log = tmp_path_factory.mktemp("logs") / "kinematics.log"
    proc = start_module("services.kinematics", router, "--arm-config", str(small_batch_config), log_path=log)
    wait_alive(client, Keys().alive("kinematics"), proc=proc)
    yield proc
    assert stop_process(proc) == 0, log.read_text()


#: The simulated drives run in the bridge's Python process and advance with its SYNCs; motion
#: tests need the bridge near its 500 Hz. Below this the machine cannot run them (2026-12-16:
#: the VM ran ~3x slower than on 2026-12-14 and the bridge made 250-450 Hz).
MIN_SIM_RATE_HZ = float(os.environ.get("ARM_TEST_MIN_SIM_RATE_HZ", "450"))


def require_realtime_sim(session: zenoh.Session, keys: Keys, timeout_s: float = 10.0) -> float:
    """Skip (loudly, with the measured rate) when the simulated bridge cannot keep its rate on
    this machine right now; returns the rate otherwise. Waits for two arm/bridge/stats (1 Hz)."""
    from common.messages import unpack
    rates: list[float] = []
    got = threading.Event()

    def on_stats(sample):
        rates.append(float(unpack(sample.payload.to_bytes())["rate_hz"]))
        if len(rates) >= 2:
            got.set()

    sub = session.declare_subscriber(keys.bridge_stats, on_stats)
    try:
        if not got.wait(timeout_s):
            raise TimeoutError(f"fewer than two {keys.bridge_stats} within {timeout_s} s")
    finally:
        sub.undeclare()
    if rates[-1] < MIN_SIM_RATE_HZ:
        pytest.skip(f"MACHINE TOO SLOW: the simulated bridge runs at {rates[-1]:.0f} Hz "
                    f"(< {MIN_SIM_RATE_HZ:.0f} Hz of 500); its drives cannot keep real time")
    return rates[-1]
