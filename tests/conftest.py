"""Shared fixtures: a real Zenoh router on a free loopback port, services as real processes."""
from __future__ import annotations

import os
import threading

import pytest
import zenoh
from hypothesis import HealthCheck, settings

from common.config import load_arm_model
from common.keys import Keys
from hybrid_arm.testing import (  # noqa: F401 (re-exported: the test modules import them from here)
    ARMCTL, REPO, START_TIMEOUT_S, UP_TIMEOUT_S, Lines, armctl_stack, client_session, endpoint, free_port,
    raise_priority, router_session, run_armctl, start_module, stop_process, wait_alive)

settings.register_profile("ci", max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_configure(config):
    # The tests' clients measure the stack, which `armctl up` runs at nice -10: at the same
    # priority, or a loaded machine starves the measuring client (its samples dropped) rather than
    # the stack. Before any session starts its threads, which inherit it.
    raise_priority()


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
