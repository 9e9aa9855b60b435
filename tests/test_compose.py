"""docker-compose.yml agrees with `armctl up`, and every command in it runs here and becomes alive.

These run in `make test` without a Docker engine: the file is parsed, compared with
armctl/stack.py, and its commands and health checks are run as local processes against a local
router (`tcp/router:7447` and the published port become that router's loopback endpoint).
`make test-compose` (tests/compose/compose_up.py) runs the file on a real engine.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys

import yaml

from armctl.stack import STACK, stack_services
from tests.conftest import REPO, Lines, endpoint, free_port, start_module, stop_process, wait_alive

COMPOSE_ROUTER = "tcp/router:7447"
# The bridge on the host's network reaches the router at its fixed address (ARM_ROUTER_IP).
HOST_ROUTER = "tcp/172.30.147.2:7447"
OVERRIDES = ("access.yml", "realtime.yml", "realtime-root.yml")


def load(name: str = "docker-compose.yml") -> dict:
    return yaml.safe_load((REPO / name).read_text())


def defaults(value, env: dict | None = None):
    """Compose's `${VAR:-default}` as `docker compose up` with only `env` set does; a string
    command split as compose splits it."""
    env = env or {}
    if isinstance(value, list):
        return [defaults(v, env) for v in value]
    if not isinstance(value, str):
        return value
    return re.sub(r"\$\{([A-Z_]+):-([^}]*)\}", lambda m: env.get(m.group(1)) or m.group(2), value)


def command(service: dict, env: dict | None = None) -> list[str]:
    cmd = service["command"]
    return shlex.split(defaults(cmd, env)) if isinstance(cmd, str) else defaults(cmd, env)


def test_compose_runs_the_stack_services_with_the_same_commands_as_armctl_up():
    services = load()["services"]
    assert command(services["router"]) == ["armctl", "router", "--listen", "tcp/0.0.0.0:7447"]
    assert defaults(services["router"]["ports"]) == ["7447:7447"]
    specs = {s.name: s for s in stack_services(record=True)}
    for sim in (False, True):
        env = {"ARM_BRIDGE_ARGS": "--sim"} if sim else {}
        for name, service in services.items():
            if name == "router":
                continue
            connect = HOST_ROUTER if service.get("network_mode") == "host" else COMPOSE_ROUTER
            assert command(service, env) == specs[name].command(
                connect,
                "arm",
                sim,
                python="python",
                out_dir="/logs" if specs[name].out_flag else None,
            ), name
            assert "profiles" not in service and service["restart"] == "on-failure:5", name
            assert defaults(service["healthcheck"]["test"])[:7] == [
                "CMD",
                "nice",
                "-n",
                "10",
                "armctl",
                "health",
                specs[name].name,
            ]
    assert set(services) == {"router"} | set(specs)
    assert set(STACK) < set(stack_services(record=True))


def stop_order(services: dict) -> list[set[str]]:
    """Compose stops a service once nothing that depends on it runs: waves, first to last."""
    deps = {n: set(s.get("depends_on", [])) for n, s in services.items()}
    running, waves = set(deps), []
    while running:
        wave = {n for n in running if not any(n in deps[m] for m in running)}
        assert wave, f"a depends_on cycle among {running}"
        waves.append(wave)
        running -= wave
    return waves


def test_compose_stops_in_armctl_ups_order_supervisor_first_router_last():
    """`armctl up` stops its services in reverse start order (recorder first started, supervisor
    last), then the router: compose's depends_on gives the same order."""
    waves = stop_order(load()["services"])
    order = [s.name for s in reversed(stack_services(record=True))] + ["router"]
    flat = [name for wave in waves for name in sorted(wave, key=order.index)]
    assert flat == order and waves[0] == {"supervisor"} and waves[-1] == {"router"}, waves


def test_the_hardware_bridge_gets_can0_and_the_configs_come_from_env_and_a_mounted_directory():
    compose = load()
    bridge = compose["services"]["motor_bridge"]
    # No cap_add: a raw CAN socket needs no capability, and one would not reach the user `arm`.
    assert bridge["network_mode"] == "host" and "cap_add" not in bridge
    for service in compose["services"].values():
        assert any(v.endswith(":/etc/hybrid-arm:ro") for v in service["volumes"])
        assert {
            "ARM_MODEL_CONFIG",
            "BRIDGE_CONFIG",
            "TRAJECTORY_CONFIG",
            "SUPERVISOR_CONFIG",
            "RECORDER_CONFIG",
            "ARM_ZENOH_CONFIG",
        } <= set(service["environment"])
    assert (
        "logs:/logs" in compose["services"]["recorder"]["volumes"] and "logs" in compose["volumes"]
    )
    env = dict(
        line.split("=", 1)
        for line in (REPO / ".env").read_text().splitlines()
        if line and not line.startswith("#")
    )
    assert env == {"COMPOSE_PROJECT_NAME": "hybrid-arm", "ARM_BRIDGE_ARGS": ""}


def test_compose_v1_can_read_it_no_top_level_name():
    """Debian 12's docker-compose 1.29 refuses a top-level `name:` (Compose v2 only)."""
    assert set(load()) <= {"x-arm", "services", "networks", "volumes"}


def test_the_overrides_name_only_services_of_the_stack():
    services = set(load()["services"])
    for name in OVERRIDES:
        override = load(f"deploy/compose/{name}")
        assert set(override["services"]) <= services, name
    access = load("deploy/compose/access.yml")["services"]
    assert command(access["router"])[-2:] == ["--config", "/etc/hybrid-arm/zenoh/router.json5"]
    assert all(
        defaults(s["environment"]["ARM_ZENOH_CONFIG"])
        == "/etc/hybrid-arm/zenoh/client-service.json5"
        for s in access.values()
    )
    realtime = load("deploy/compose/realtime.yml")["services"]
    assert (
        realtime["motor_bridge"]["ulimits"]["rtprio"] >= 20
        and realtime["trajectory"]["ulimits"]["rtprio"] >= 10
    )


def test_every_image_builds_from_the_project_dockerfile():
    services = load()["services"]
    assert all(s["build"] == "." for s in services.values())
    text = (REPO / "Dockerfile").read_text()
    assert text.count("FROM python:3.11-slim") == 2 and "USER arm" in text
    assert "install -d -o arm -g arm /logs" in text, (
        "the logs volume must be created writable by arm"
    )
    # Every package pyproject.toml installs is in the build context and copied (a new one was not).
    packages = re.search(r"include = \[(.*)\]", (REPO / "pyproject.toml").read_text()).group(1)
    for name in re.findall(r'"(\w+)\*"', packages):
        assert (
            f"COPY {name} ./{name}" in text and f"!{name}/" in (REPO / ".dockerignore").read_text()
        ), name
    ignored = [
        line
        for line in (REPO / ".dockerignore").read_text().splitlines()
        if line and line[0] != "#"
    ]
    assert ignored[0] == "*" and "!.venv" not in ignored and "!.git" not in ignored


def test_the_image_pins_are_the_tested_versions():
    """deploy/requirements.txt: every runtime dependency of pyproject.toml but matplotlib and
    foxglove-sdk (workstation-only, see the next test), pinned to the version installed here."""
    import importlib.metadata as md

    pins = dict(
        line.split("==")
        for line in (REPO / "deploy/requirements.txt").read_text().splitlines()
        if line and not line.startswith("#")
    )
    norm = lambda n: re.sub(r"[-_.]+", "-", n).lower()
    pins = {norm(k): v for k, v in pins.items()}
    needed = {
        norm(re.split(r"[<>=!~ ;\[]", r)[0])
        for r in md.requires("hybrid-arm")
        if "extra ==" not in r
    }
    assert needed - IMAGE_LEAVES_OUT <= set(pins), needed - set(pins)
    assert not IMAGE_LEAVES_OUT & set(pins)
    for name, version in pins.items():
        assert md.version(name) == version, (
            f"{name}: pinned {version}, installed {md.version(name)}"
        )


IMAGE_LEAVES_OUT = {"matplotlib", "foxglove-sdk"}

# Imports every module a container runs, in a Python where the packages the image leaves out
# cannot be imported: a service or `armctl up` that starts importing them breaks the image.
BLOCKED_IMPORT_PROBE = """
import importlib, importlib.abc, sys
class Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("matplotlib", "foxglove"):
            raise ImportError(f"{name} is not in the image")
sys.meta_path.insert(0, Blocked())
for name in sys.argv[1:]:
    importlib.import_module(name)
import runpy
sys.argv = ["armctl", "up", "--help"]
try:
    runpy.run_module("armctl", run_name="__main__")
except SystemExit as end:
    assert end.code in (0, None), end.code
"""


def test_what_the_containers_run_imports_without_the_packages_the_image_leaves_out():
    modules = [
        "services.motor_bridge.service",
        "services.kinematics.service",
        "services.trajectory.service",
        "services.supervisor.service",
        "services.recorder.service",
        "armctl.cli",
    ]
    for name in modules:
        assert (REPO / (name.replace(".", "/") + ".py")).exists(), name
    out = subprocess.run(
        [sys.executable, "-c", BLOCKED_IMPORT_PROBE, *modules],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr[-2000:]


def local(command: list[str], ep: str, tmp_path) -> list[str]:
    """A compose command as a local process: this Python, the local router, a temporary /logs."""
    out = []
    for part in defaults(command):
        part = {COMPOSE_ROUTER: ep, HOST_ROUTER: ep, "/logs": str(tmp_path / "logs")}.get(
            part, part
        )
        out.append(part)
    if out[0] == "python":
        out[0] = sys.executable
    elif out[0] == "armctl":
        out[:1] = [sys.executable, "-m", "armctl"]
    return out


def test_every_compose_command_runs_here_becomes_alive_and_passes_its_health_check(
    router, client, tmp_path
):
    """The sim profile's services on the session router (the router's own command is run too,
    on a free port); each health check run as compose would, against the live services."""
    services = load()["services"]
    procs = []
    try:
        router_ep = endpoint(free_port())
        cmd = local(services["router"]["command"], router_ep, tmp_path)
        cmd[cmd.index("--listen") + 1] = router_ep
        procs.append(
            subprocess.Popen(
                cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
            )
        )
        Lines(procs[-1]).wait_for("router on", 30)
        health = local(services["router"]["healthcheck"]["test"][4:], router_ep, tmp_path)
        health[health.index("--connect") + 1] = router_ep
        ok = subprocess.run(health, cwd=REPO, capture_output=True, text=True, timeout=60)
        assert ok.returncode == 0, ok.stderr
        names = [n for n in services if n != "router"]
        started = {}
        for name in names:
            module_args = local(
                command(services[name], {"ARM_BRIDGE_ARGS": "--sim"}), router, tmp_path
            )[2:]
            started[name] = start_module(
                module_args[0], router, *module_args[3:], log_path=tmp_path / f"{name}.log"
            )
            procs.append(started[name])
        for name in names:
            wait_alive(client, f"arm/alive/{name}", proc=started[name])
        for name in names:
            check = local(services[name]["healthcheck"]["test"][4:], router, tmp_path)  # after nice
            result = subprocess.run(check, cwd=REPO, capture_output=True, text=True, timeout=60)
            assert result.returncode == 0, f"{name}: {result.stdout}{result.stderr}"
        missing = subprocess.run(
            local(
                [
                    "armctl",
                    "health",
                    "no_such_service",
                    "--connect",
                    COMPOSE_ROUTER,
                    "--timeout",
                    "0.5",
                ],
                router,
                tmp_path,
            ),
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert missing.returncode == 1 and "NOT alive" in missing.stderr
    finally:
        for proc in reversed(procs):
            stop_process(proc, 30.0)
