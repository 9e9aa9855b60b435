"""docker-compose.yml agrees with `armctl up`, and every command in it runs here and becomes alive.

No Docker engine runs on this machine: nothing here pretends compose ran. The file is parsed,
compared with armctl/stack.py, and its commands and health checks are run as local processes
against a local router (`tcp/router:7447` becomes that router's loopback endpoint).
"""
from __future__ import annotations

import re
import subprocess
import sys

import yaml

from armctl.stack import STACK, stack_services
from tests.conftest import REPO, Lines, endpoint, free_port, start_module, stop_process, wait_alive

COMPOSE_ROUTER = "tcp/router:7447"
HOST_ROUTER = "tcp/127.0.0.1:7447"        # the bridge on the host's network reaches the published port
BRIDGE_PROFILES = {"motor_bridge": ("hardware", False), "motor_bridge_sim": ("sim", True)}


def load() -> dict:
    return yaml.safe_load((REPO / "docker-compose.yml").read_text())


def defaults(value):
    """Compose's `${VAR:-default}` as the default, as `docker compose up` with nothing set does."""
    if isinstance(value, list):
        return [defaults(v) for v in value]
    return re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", value) if isinstance(value, str) else value


def test_compose_runs_the_stack_services_with_the_same_commands_as_armctl_up():
    services = load()["services"]
    assert defaults(services["router"]["command"]) == ["armctl", "router", "--listen", "tcp/0.0.0.0:7447"]
    assert "7447:7447" in services["router"]["ports"]
    specs = {s.name: s for s in stack_services(record=True)}
    for name, service in services.items():
        if name == "router":
            continue
        spec = specs[name.removesuffix("_sim")]
        profile, sim = BRIDGE_PROFILES.get(name, (None, False))
        connect = HOST_ROUTER if service.get("network_mode") == "host" else COMPOSE_ROUTER
        assert defaults(service["command"]) == spec.command(connect, "arm", sim, python="python",
                                                            out_dir="/logs" if spec.out_flag else None), name
        assert service.get("profiles", [None]) == [profile], name
        assert "router" in service["depends_on"] and service["restart"] == "on-failure"
        assert defaults(service["healthcheck"]["test"])[:4] == ["CMD", "armctl", "health", spec.name]
    assert {n.removesuffix("_sim") for n in services} == {"router"} | set(specs)
    assert set(STACK) < set(stack_services(record=True))


def test_the_hardware_bridge_gets_can0_and_the_configs_come_from_env_and_a_mounted_directory():
    compose = load()
    bridge = compose["services"]["motor_bridge"]
    assert bridge["network_mode"] == "host" and "NET_RAW" in bridge["cap_add"]
    for service in compose["services"].values():
        assert any(v.endswith(":/etc/hybrid-arm:ro") for v in service["volumes"])
        assert {"ARM_MODEL_CONFIG", "BRIDGE_CONFIG", "TRAJECTORY_CONFIG", "SUPERVISOR_CONFIG",
                "RECORDER_CONFIG", "ARM_ZENOH_CONFIG"} <= set(service["environment"])
    assert "logs:/logs" in compose["services"]["recorder"]["volumes"] and "logs" in compose["volumes"]
    assert (REPO / ".env").read_text().strip() == "COMPOSE_PROFILES=hardware"


def test_every_image_builds_from_the_project_dockerfile():
    services = load()["services"]
    assert all(s["build"] == "." for s in services.values())
    text = (REPO / "Dockerfile").read_text()
    assert "python:3.11-slim" in text and "USER arm" in text


def local(command: list[str], ep: str, tmp_path) -> list[str]:
    """A compose command as a local process: this Python, the local router, a temporary /logs."""
    out = []
    for part in defaults(command):
        part = {COMPOSE_ROUTER: ep, HOST_ROUTER: ep, "/logs": str(tmp_path / "logs")}.get(part, part)
        out.append(part)
    if out[0] == "python":
        out[0] = sys.executable
    elif out[0] == "armctl":
        out[:1] = [sys.executable, "-m", "armctl"]
    return out


def test_every_compose_command_runs_here_becomes_alive_and_passes_its_health_check(router, client, tmp_path):
    """The sim profile's services on the session router (the router's own command is run too,
    on a free port); each health check run as compose would, against the live services."""
    services = load()["services"]
    procs = []
    try:
        router_ep = endpoint(free_port())
        cmd = local(services["router"]["command"], router_ep, tmp_path)
        cmd[cmd.index("--listen") + 1] = router_ep
        procs.append(subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
        Lines(procs[-1]).wait_for("router on", 30)
        health = local(services["router"]["healthcheck"]["test"][1:], router_ep, tmp_path)
        health[health.index("--connect") + 1] = router_ep
        ok = subprocess.run(health, cwd=REPO, capture_output=True, text=True, timeout=60)
        assert ok.returncode == 0, ok.stderr
        names = [n for n, s in services.items() if n != "router" and s.get("profiles", ["sim"]) == ["sim"]]
        started = {}
        for name in names:
            module_args = local(services[name]["command"], router, tmp_path)[2:]    # after "python -m"
            started[name] = start_module(module_args[0], router, *module_args[3:], log_path=tmp_path / f"{name}.log")
            procs.append(started[name])
        for name in names:
            wait_alive(client, f"arm/alive/{name.removesuffix('_sim')}", proc=started[name])
        for name in names:
            check = local(services[name]["healthcheck"]["test"][1:], router, tmp_path)
            result = subprocess.run(check, cwd=REPO, capture_output=True, text=True, timeout=60)
            assert result.returncode == 0, f"{name}: {result.stdout}{result.stderr}"
        missing = subprocess.run(local(["armctl", "health", "no_such_service", "--connect", COMPOSE_ROUTER,
                                        "--timeout", "0.5"], router, tmp_path), cwd=REPO, capture_output=True,
                                 text=True, timeout=60)
        assert missing.returncode == 1 and "NOT alive" in missing.stderr
    finally:
        for proc in reversed(procs):
            stop_process(proc, 30.0)
