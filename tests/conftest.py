"""Shared fixtures: a real Zenoh router on a free loopback port, services as real processes."""

from __future__ import annotations

import contextlib
import inspect
import os
import re
import sys
import tempfile
import warnings
from pathlib import Path

import pytest
import zenoh
from hypothesis import HealthCheck, settings

from common.config import load_arm_model
from common.keys import Keys
from hybrid_arm import testing
from hybrid_arm.testing import (  # noqa: F401 (re-exported: the test modules import them from here)
    ARMCTL,
    REPO,
    START_TIMEOUT_S,
    UP_TIMEOUT_S,
    Lines,
    Topic,
    Watcher,
    client_session,
    endpoint,
    free_port,
    raise_priority,
    router_session,
    run_armctl,
    stop_process,
    wait_alive,
)

# 150 examples a property in `make test` (hypothesis's default is 100; 300 cost ~85 s of the
# 10-minute budget); a property with its own max_examples keeps it. `HYPOTHESIS_PROFILE=deep`
# searches 1000 when a change touches the math.
settings.register_profile(
    "ci", max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "deep", max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
# `make test-fast`: quick feedback while editing; `make test` and CI search with "ci".
settings.register_profile(
    "fast", max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_configure(config):
    # The tests' clients measure the stack, which `armctl up` runs at nice -10: at the same
    # priority, or a loaded machine starves the measuring client (its samples dropped) rather than
    # the stack. Before any session starts its threads, which inherit it.
    raise_priority()


# ------------------------------------------------------------------------------------ markers
#: What in a test's code, its fixtures' or the test-module helpers they call, makes it `stack`:
#: it starts processes, opens Zenoh sessions or runs the bridge's real-time loop or the simulated
#: drives' clocks in the test's process (timing that a parallel worker would disturb). `slow`: a
#: whole `armctl up` stack or network namespaces. Everything else is `unit`: pure code, which
#: `make test` runs on every core (pytest-xdist). Applied here, so a module needs no marker.
STACK_WORDS = (
    "subprocess",
    "Popen",
    "start_module",
    "armctl_stack",
    "run_armctl",
    "zenoh.open",
    "client_session",
    "router_session",
    "realtime(",
    "ControlLoop(",
    "SimDrives(",
)
SLOW_WORDS = ("armctl_stack", "two_hosts", "realtime(")
_NAME = re.compile(r"\b[A-Za-z_]\w*\b")


def _words_in(obj, words: tuple[str, ...], seen: dict) -> bool:
    """Whether the source of `obj`, or of a test-package function or class it names, has one of
    `words`."""
    if id(obj) in seen:
        return seen[id(obj)]
    seen[id(obj)] = False
    try:
        source = inspect.getsource(obj)
    except (OSError, TypeError):
        return False
    module = sys.modules.get(getattr(obj, "__module__", ""), None)
    found = any(w in source for w in words) or any(
        _words_in(ref, words, seen)
        for name in set(_NAME.findall(source))
        if (ref := getattr(module, name, None)) is not None
        and (inspect.isfunction(ref) or inspect.isclass(ref))
        and getattr(ref, "__module__", "").startswith("tests")
        and ref is not obj
    )
    seen[id(obj)] = found
    return found


def _reaches(item, words: tuple[str, ...], seen: dict) -> bool:
    fixtures = [
        defs[-1].func
        for name in item.fixturenames
        if (defs := item._fixtureinfo.name2fixturedefs.get(name))
    ]
    return any(
        _words_in(f, words, seen)
        for f in [getattr(item, "function", None), *fixtures]
        if f is not None
    )


def pytest_collection_modifyitems(config, items):
    stack_seen: dict = {}
    slow_seen: dict = {}
    for item in items:
        if item.get_closest_marker("stack") or _reaches(item, STACK_WORDS, stack_seen):
            item.add_marker(pytest.mark.stack)
            if item.get_closest_marker("slow") is None and _reaches(item, SLOW_WORDS, slow_seen):
                item.add_marker(pytest.mark.slow)
        elif item.get_closest_marker("unit") is None:
            item.add_marker(pytest.mark.unit)


@pytest.fixture(scope="session")
def model():
    return load_arm_model()


@pytest.fixture(scope="session")
def router():
    """(endpoint, router session) listening on a free loopback port."""
    with router_session() as (ep, _):
        yield ep


@pytest.fixture(scope="session")
def client(router):
    session = client_session(router)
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
    proc = start_module(
        "services.kinematics", router, "--arm-config", str(small_batch_config), log_path=log
    )
    wait_alive(client, Keys().alive("kinematics"), proc=proc)
    yield proc
    assert stop_process(proc) == 0, log.read_text()


# ------------------------------------------------------------------ the simulated bridge's rate
#: The simulated drives run in the bridge's Python process and advance with its SYNCs; motion
#: tests need the bridge near its configured rate (2026-12-16: the VM ran ~3x slower than on
#: 2026-12-14 and the bridge made 250-450 Hz of 500). On a machine that cannot keep 500 Hz the
#: stacks run at a lower rate instead of skipping; below even that, the test fails.
SIM_RATES_HZ = (500.0, 250.0)
BRIDGE_CONFIG_ENV = "ARM_BRIDGE_CONFIG"  # a bridge.toml overlay for the bridge `armctl up` starts
MIN_RATE_SHARE = 0.9  # of the configured rate
_sim = {"rate_hz": float(os.environ.get("ARM_TEST_SIM_RATE_HZ", SIM_RATES_HZ[0])), "config": None}


class SlowerRate(Exception):
    """The bridge cannot keep this rate here: the stacks started from now on run slower; a
    fixture that catches this starts its stack again."""


def sim_rate_hz() -> float:
    """The cycle rate the tests' simulated bridges are started with."""
    return _sim["rate_hz"]


def bridge_config_file() -> Path | None:
    """A bridge.toml overlay with the session's rate, None at the packaged rate."""
    if sim_rate_hz() == SIM_RATES_HZ[0]:
        return None
    if _sim["config"] is None or f"{sim_rate_hz()}" not in _sim["config"].read_text():
        path = Path(tempfile.mkdtemp(prefix="arm-test-")) / "bridge.toml"
        path.write_text(f"[cycle]\nrate_hz = {sim_rate_hz()}\n")
        _sim["config"] = path
    return _sim["config"]


def sim_env() -> dict:
    """Environment for `armctl up --sim`: its bridge at the session's rate."""
    path = bridge_config_file()
    return {BRIDGE_CONFIG_ENV: str(path)} if path else {}


def armctl_stack(*extra: str, env: dict | None = None, **kwargs):
    """hybrid_arm.testing's armctl_stack, its simulated bridge at the session's rate."""
    return testing.armctl_stack(*extra, env={**sim_env(), **(env or {})}, **kwargs)


def start_module(module: str, connect: str, *extra: str, **kwargs):
    """hybrid_arm.testing's start_module; a simulated bridge at the session's rate."""
    path = bridge_config_file()
    if (
        module == "services.motor_bridge"
        and "--sim" in extra
        and "--bridge-config" not in extra
        and path
    ):
        extra = (*extra, "--bridge-config", str(path))
    return testing.start_module(module, connect, *extra, **kwargs)


def require_realtime_sim(session: zenoh.Session, keys: Keys, timeout_s: float = 10.0) -> float:
    """The simulated bridge's rate from two arm/bridge/stats (1 Hz), when it keeps
    MIN_RATE_SHARE of its configured rate. When it does not: SlowerRate if there is a lower rate
    to try (the session's stacks use it from now on), else the test fails, loudly, with the
    measured rate. Never a skip: a slow machine must not pass the motion tests unrun."""
    with Watcher(session, Topic(keys.bridge_stats, keep=None)) as stats:
        stats.wait(lambda w: w.count(keys.bridge_stats) >= 2, timeout_s, f"two {keys.bridge_stats}")
        rate = float(stats.history(keys.bridge_stats)[-1]["rate_hz"])
    configured = sim_rate_hz()
    if rate >= MIN_RATE_SHARE * configured:
        return rate
    what = (
        f"MACHINE TOO SLOW: the simulated bridge runs at {rate:.0f} Hz (< {MIN_RATE_SHARE:.0%} of "
        f"{configured:.0f} Hz); its drives cannot keep real time"
    )
    lower = [r for r in SIM_RATES_HZ if r < configured]
    if not lower:
        pytest.fail(what + f" even at the lowest rate tried ({configured:.0f} Hz)")
    _sim["rate_hz"] = lower[0]
    warnings.warn(f"{what}: the stacks started from now on run at {lower[0]:.0f} Hz", stacklevel=2)
    raise SlowerRate(what)


@contextlib.contextmanager
def realtime(start, keys: Keys, session_of=lambda started: started[0]):
    """`start()` (a context manager) entered until the simulated bridge it starts keeps its rate,
    again at the lower rate after a SlowerRate; yields what `start()` yields. `session_of`
    picks the session to measure from that."""
    while True:
        with start() as started:
            try:
                require_realtime_sim(session_of(started), keys)
            except SlowerRate:
                continue
            yield started
            return
