"""A Docker engine for `make test-compose`: the one already running, or one started here.

Started here it is Debian's dockerd with no NAT and no default bridge (--iptables=false
--ip6tables=false --ip-forward=false --bridge=none): containers reach each other on compose's own
network and the host through published ports, never anything off the machine. Its data root is
under ~/.cache (outside the repository), so images and build layers survive a fresh clone; it is
stopped by the pid it was started with, and only if it was started here.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from armctl.up import SERVICE_NICE

log = logging.getLogger(__name__)

CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "hybrid-arm-docker"
RUN_DIR = Path("/run/hybrid-arm-docker")  # short: the engine's sockets live under it
SOCKET = RUN_DIR / "docker.sock"
PACKAGES = {
    "dockerd": "docker.io",
    "docker-compose": "docker-compose",
    "debootstrap": "debootstrap",
}
START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 30.0


class NoEngine(RuntimeError):
    """No Docker engine can be had here; the message says why."""


def _run(
    cmd: list[str], env: dict | None = None, timeout: float = 60
) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)


def _answers(docker: str, env: dict) -> bool:
    try:
        return _run([docker, "version", "--format", "{{.Server.Version}}"], env, 20).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def install_packages() -> None:
    """Debian's docker.io, docker-compose (v1.29, docs/deployment.md's) and debootstrap."""
    missing = sorted({pkg for tool, pkg in PACKAGES.items() if shutil.which(tool) is None})
    if not missing:
        return
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        raise NoEngine(
            f"missing {', '.join(missing)} and cannot install them (needs root and apt-get)"
        )
    log.info("installing %s", " ".join(missing))
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    for cmd in (["apt-get", "update", "-q"], ["apt-get", "install", "-y", "-q", *missing]):
        done = _run(cmd, env, 900)
        if done.returncode != 0:
            raise NoEngine(f"{' '.join(cmd)} failed: {done.stderr.strip()[-500:]}")


@dataclass
class Engine:
    docker: str  # the docker CLI
    compose: list[str]  # `docker compose` (v2) or `docker-compose` (v1)
    env: dict = field(default_factory=dict)
    proc: subprocess.Popen | None = None  # set when started here: stop() ends only this

    def stop(self) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        log.info("stopping the Docker engine started here (pid %d)", self.proc.pid)
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(STOP_TIMEOUT_S)
        _weigh_containers(1024)  # the kernel's default, as before the engine was started
        _give_back_rt_time()


def _compose_cli(docker: str, env: dict) -> list[str]:
    if _run([docker, "compose", "version"], env).returncode == 0:
        return [docker, "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    raise NoEngine("neither `docker compose` (v2) nor `docker-compose` (v1) is installed")


def _service_priority() -> None:
    """The engine, and so every container it starts, at `armctl up`'s priority for its services
    (SERVICE_NICE), so that both run alike on a loaded machine; real-time priority inside the
    containers is deploy/compose/realtime.yml's (docs/deployment.md)."""
    os.setpriority(os.PRIO_PROCESS, 0, SERVICE_NICE)


# The containers' parent cgroup's CPU weight while the engine started here runs: the kernel's
# largest (cpu.shares). Left at its 1024, the whole group, all the containers together, weighs as
# much as ONE nice-0 thread against every other thread of the machine; `armctl up`'s services run
# in the root group, where each of their threads (a Zenoh session has a dozen) weighs 9548 at
# nice -10. With other test runs at nice -10 the containers' Zenoh leases lapsed and the simulated
# drives fell behind at six nice -10 threads' weight (57288) too.
CONTAINERS_CPU_SHARES = 262144


CONTAINERS_CGROUP = Path("/sys/fs/cgroup/cpu/docker")  # cgroup v1, dockerd's cgroupfs driver
# Real-time time (microseconds of each 1 s) for the containers' parent group, on a kernel with RT
# group scheduling: without it no container gets SCHED_FIFO, whatever its capabilities.
# deploy/compose/realtime-root.yml's cpu_rt_runtime values fit in it.
CONTAINERS_RT_RUNTIME_US = 600000


def rt_group_scheduling() -> bool:
    """Whether the kernel has RT group scheduling (cgroup v1 cpu.rt_runtime_us)."""
    return (CONTAINERS_CGROUP.parent / "cpu.rt_runtime_us").exists()


def _weigh_containers(shares: int) -> None:
    if not CONTAINERS_CGROUP.parent.is_dir():
        log.warning("no cgroup v1 cpu controller: the containers keep their default CPU weight")
        return
    CONTAINERS_CGROUP.mkdir(exist_ok=True)
    (CONTAINERS_CGROUP / "cpu.shares").write_text(str(shares))


def _give_back_rt_time() -> None:
    """The containers' group's real-time time back to the root group (dockerd leaves it set)."""
    if rt_group_scheduling() and (CONTAINERS_CGROUP / "cpu.rt_runtime_us").exists():
        try:
            (CONTAINERS_CGROUP / "cpu.rt_runtime_us").write_text("0")
        except OSError as exc:  # a container's group still holds some
            log.warning("the containers' real-time time stays reserved: %s", exc)


def _start_dockerd(env: dict, log_path: Path) -> subprocess.Popen:
    if os.geteuid() != 0:
        raise NoEngine("no Docker engine answers, and starting one needs root")
    RUN_DIR.mkdir(parents=True, exist_ok=True)
    (CACHE / "data").mkdir(parents=True, exist_ok=True)
    cmd = [
        "dockerd",
        "--iptables=false",
        "--ip6tables=false",
        "--ip-forward=false",
        "--bridge=none",
        "--storage-driver=overlay2",
        f"--data-root={CACHE / 'data'}",
        f"--exec-root={RUN_DIR / 'exec'}",
        f"--pidfile={RUN_DIR / 'dockerd.pid'}",
        f"--host=unix://{SOCKET}",
    ]
    if rt_group_scheduling():
        cmd.append(f"--cpu-rt-runtime={CONTAINERS_RT_RUNTIME_US}")
    log.info("starting %s", " ".join(cmd))
    out = open(log_path, "ab")
    try:
        return subprocess.Popen(
            cmd,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_service_priority,
        )
    finally:
        out.close()


def _wait_until_it_answers(proc: subprocess.Popen, docker: str, env: dict, log_path: Path) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while not _answers(docker, env):
        if proc.poll() is not None:
            tail = log_path.read_text(errors="replace").strip().splitlines()[-5:]
            raise NoEngine(f"dockerd exited with {proc.returncode}: " + " | ".join(tail))
        if time.monotonic() > deadline:
            proc.terminate()
            raise NoEngine(
                f"dockerd did not answer within {START_TIMEOUT_S:.0f} s (log {log_path})"
            )
        time.sleep(0.5)  # polling the engine's API: it has no readiness event to wait on


def get_engine(log_path: Path) -> Engine:
    """The running engine ($DOCKER_HOST or the default socket), ours from an earlier run, or a
    new one. Raises NoEngine saying why when none can be had."""
    install_packages()
    docker = shutil.which("docker")
    if docker is None:
        raise NoEngine("no docker CLI after installing docker.io")
    env = dict(os.environ)
    for host in [env["DOCKER_HOST"]] if env.get("DOCKER_HOST") else [None, f"unix://{SOCKET}"]:
        trial = (
            dict(env, DOCKER_HOST=host)
            if host
            else {k: v for k, v in env.items() if k != "DOCKER_HOST"}
        )
        if _answers(docker, trial):
            log.info("using the Docker engine at %s", host or "the default socket")
            return Engine(docker, _compose_cli(docker, trial), trial)
    if env.get("DOCKER_HOST"):
        raise NoEngine(f"DOCKER_HOST={env['DOCKER_HOST']} does not answer")
    env["DOCKER_HOST"] = f"unix://{SOCKET}"
    proc = _start_dockerd(env, log_path)
    _wait_until_it_answers(proc, docker, env, log_path)
    _weigh_containers(CONTAINERS_CPU_SHARES)
    return Engine(docker, _compose_cli(docker, env), env, proc)
