"""`docker compose up` for real: `make test-compose` (not in `make test`: it needs a Docker engine).

Brings up an engine when none runs (tests/compose/engine.py), builds the base image (made with
debootstrap when no registry is reachable, scripts/compose_test_base.sh) and the project image,
runs docker-compose.yml with simulated drives on a free published port, and checks from the host
what a user would: every container healthy, armctl ik/fk through the published port, enable,
home, a joint and a linear move, the recorder's file on the volume complete and readable, an
orderly stop (exit codes 0, no spurious faults in the logs); then the access rules through
deploy/compose/access.yml: a viewer asks arm/ik and cannot move the arm. Each step prints how long
it took. No engine is a failure that says why, not a skip.
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time

import pytest
import zenoh

from common.keys import Keys
from common.mcaplog import summarize
from common.messages import unpack
from common.session import session_config
from tests.compose.access import access_config
from tests.compose.engine import Engine, NoEngine, get_engine
from tests.conftest import REPO, armctl_stack, endpoint, free_port, run_armctl
from tests.test_trajectory_service import A, human, pose_joints

pytestmark = pytest.mark.timeout(1500)
PROJECT = "hybrid-arm-test"  # not the user's `hybrid-arm`: its own containers and volume
# The stack's network for the test's project: not the user's default (ARM_SUBNET), which a stack of
# theirs may hold; the bridge (host network) reaches the router at ARM_ROUTER_IP on it.
TEST_SUBNET, TEST_ROUTER_IP = "172.30.148.0/24", "172.30.148.2"
HEALTHY_TIMEOUT_S = 180.0
SPEED = "0.3"
# Lines that must not be in any container's log after an orderly start, moves, disable and stop:
# a crash, an error, a bridge that quick-stopped because the supervisor went (the order is wrong),
# a quick stop that could not be taken. (With the drives disabled, the bridge still reports the
# supervisor's token going away as a warning, as under `armctl up`: docs/deployment.md.)
SPURIOUS = ("Traceback", " ERROR ", " CRITICAL ", "went away; quick stop", "not taken", "failed")
TIMES: dict[str, float] = {}
TIMES_STATS: dict[str, dict] = {}  # the bridge's arm/bridge/stats, compose vs armctl up


class Step:
    """Times a step, prints it, keeps it for the summary (and bench/RESULTS.md)."""

    def __init__(self, name: str):
        self.name = name

    def __enter__(self):
        self.t0 = time.monotonic()
        return self

    def __exit__(self, *exc):
        TIMES[self.name] = time.monotonic() - self.t0
        print(
            f"[compose] {self.name}: {TIMES[self.name]:.1f} s{' (failed)' if exc[0] else ''}",
            flush=True,
        )


def sh(
    engine: Engine,
    cmd: list[str],
    timeout: float = 600,
    check: bool = True,
    env: dict | None = None,
    cwd=REPO,
) -> subprocess.CompletedProcess:
    done = subprocess.run(
        cmd,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**engine.env, **(env or {})},
    )
    if check and done.returncode != 0:
        raise AssertionError(
            f"{' '.join(cmd)} exited "
            f"{done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
        )
    return done


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    with Step("engine"):
        try:
            eng = get_engine(tmp_path_factory.mktemp("engine") / "dockerd.log")
        except NoEngine as exc:
            pytest.fail(f"NO DOCKER ENGINE: {exc}", pytrace=False)
    yield eng
    eng.stop()


@pytest.fixture(scope="module")
def image(engine):
    with Step("base image"):
        sh(
            engine,
            ["bash", "scripts/compose_test_base.sh"],
            timeout=1200,
            env={"DOCKER": engine.docker},
        )
    with Step("project image"):
        # The build stage tagged too: the pruning below keeps it, and with it the pip layer's cache.
        for target, tag in (
            (["--target", "build"], "hybrid-arm-build:latest"),
            ([], "hybrid-arm:latest"),
        ):
            sh(
                engine,
                [engine.docker, "build", "--network", "host", *target, "-t", tag, "."],
                timeout=1200,
            )
    # Earlier builds' images, untagged now (each a few hundred MB in the engine's cache).
    sh(
        engine,
        [engine.docker, "image", "prune", "--force", "--filter", "label=org.hybrid-arm.image"],
    )
    size = sh(
        engine, [engine.docker, "image", "inspect", "-f", "{{.Size}}", "hybrid-arm:latest"]
    ).stdout
    print(f"[compose] image hybrid-arm:latest: {int(size) / 1e6:.0f} MB", flush=True)
    return "hybrid-arm:latest"


class Stack:
    """One compose project on a free published port, with simulated drives."""

    def __init__(self, engine: Engine, files: list[str], config_dir=None):
        self.engine, self.port = engine, free_port()
        self.ep = endpoint(self.port)
        self.cmd = [*engine.compose, "-p", PROJECT] + [a for f in files for a in ("-f", f)]
        self.env = {
            "ARM_PORT": str(self.port),
            "ARM_BRIDGE_ARGS": "--sim",
            "ARM_SUBNET": TEST_SUBNET,
            "ARM_ROUTER_IP": TEST_ROUTER_IP,
        }
        if config_dir is not None:
            self.env["ARM_CONFIG_DIR"] = str(config_dir)
        # Every service of the file (and its overrides), not a list here that a new one outgrows.
        self.services = self.run("config", "--services").stdout.split()

    def run(
        self, *args: str, timeout: float = 300, check: bool = True
    ) -> subprocess.CompletedProcess:
        return sh(self.engine, [*self.cmd, *args], timeout=timeout, check=check, env=self.env)

    def states(self, fmt: str) -> dict[str, str]:
        """`docker inspect -f fmt` of every service's container, in one call of the engine's CLI:
        compose v1's `ps` is a Python program (~1 s of CPU), which once per service per poll
        was the test's own load on the stack it watched while it started."""
        listed = sh(
            self.engine,
            [
                self.engine.docker,
                "ps",
                "--all",
                "--filter",
                f"label=com.docker.compose.project={PROJECT}",
                "--format",
                '{{.ID}} {{.Label "com.docker.compose.service"}}',
            ],
        ).stdout.split()
        ids = dict(zip(listed[1::2], listed[0::2]))
        missing = set(self.services) - set(ids)
        assert not missing, f"no container for {sorted(missing)}: {ids}"
        out = sh(
            self.engine,
            [self.engine.docker, "inspect", "-f", fmt, *(ids[s] for s in self.services)],
        ).stdout.split("\n")
        return dict(zip(self.services, (line.strip() for line in out)))

    def wait_healthy(self) -> None:
        deadline = time.monotonic() + HEALTHY_TIMEOUT_S
        while True:
            states = self.states("{{.State.Status}}/{{.State.Health.Status}}")
            if all(v == "running/healthy" for v in states.values()):
                return
            if time.monotonic() > deadline or any(
                not v.startswith("running") for v in states.values()
            ):
                raise AssertionError(
                    "not all healthy: "
                    f"{states}\n{self.run('logs', '--no-color', check=False).stdout[-4000:]}"
                )
            time.sleep(1.0)  # the engine's health states have no event a CLI can wait on

    def logs(self) -> str:
        return self.run("logs", "--no-color", "--timestamps").stdout

    def down(self) -> None:
        self.run("down", "--volumes", "--remove-orphans", "--timeout", "20", check=False)


def bridge_stats(ep: str, seconds: float = 6.0) -> dict:
    """rate_hz and period_p99_us of arm/bridge/stats (1 Hz) from a host client: the median of
    what arrives within `seconds` (the first one skipped: it covers the start)."""
    got: list[dict] = []
    enough = threading.Event()
    conf = session_config(connect=[ep], mode="client")
    with zenoh.open(conf) as session:

        def on_stats(sample):
            got.append(unpack(sample.payload.to_bytes()))
            if len(got) >= int(seconds):
                enough.set()

        sub = session.declare_subscriber(Keys("arm").bridge_stats, on_stats)
        enough.wait(seconds + 5)
        sub.undeclare()
    assert len(got) >= 3, f"only {len(got)} arm/bridge/stats in {seconds + 5} s"
    rates = sorted(float(s["rate_hz"]) for s in got[1:])
    p99 = sorted(float(s["period_p99_us"]) for s in got[1:])
    return {
        "rate_hz": rates[len(rates) // 2],
        "period_p99_us": p99[len(p99) // 2],
        "samples": len(got) - 1,
    }


def armctl(stack: Stack, *args: str, config: str | None = None, timeout: float = 120):
    extra = ["--config", config] if config else []
    return run_armctl(*args, "-e", stack.ep, *extra, timeout=timeout)


def reset_a_start_up_fault(stack: Stack, config: str | None = None) -> None:
    """What a user does when the supervisor went to FAULT before anything was asked of it (on a
    loaded machine a service's token can lapse for a lease while the stack starts): reset, once,
    and say so. A fault later, during the moves, fails the test."""
    mode = armctl(stack, "mode", config=config)
    assert mode.returncode == 0, mode.stdout + mode.stderr
    if mode.stdout.startswith("mode FAULT"):
        print(
            f"[compose] NOTE: the stack faulted while starting ({mode.stdout.strip()}); mode reset",
            flush=True,
        )
        reset = armctl(stack, "mode", "reset", config=config)
        assert reset.returncode == 0, reset.stdout + reset.stderr


@pytest.fixture(scope="module")
def stack(engine, image):
    s = Stack(engine, ["docker-compose.yml"])
    s.down()  # what an earlier, killed run left
    with Step("up"):
        s.run("up", "-d", "--no-build")
    with Step("up to all healthy"):
        s.wait_healthy()
    TIMES["up until healthy"] = TIMES["up"] + TIMES["up to all healthy"]
    yield s
    s.down()


def test_kinematics_answers_through_the_published_port(stack):
    with Step("armctl ik + fk"):
        ik = armctl(stack, "ik", "300", "200", "400", "--pitch", "0", "--json")
        assert ik.returncode == 0, ik.stdout + ik.stderr
        assert json.loads(ik.stdout)["solutions"], ik.stdout
        fk = armctl(stack, "fk", "256", "542", "-91.16", "109.21", "-37.36", "170.9", "--json")
        assert fk.returncode == 0 and len(json.loads(fk.stdout)["position"]) == 3, (
            fk.stdout + fk.stderr
        )


def test_bridge_stats_in_the_container(stack):
    """The bridge's rate and period p99 (bench/RESULTS.md), measured before the moves so that a
    failed move does not lose them."""
    with Step("bridge stats in the container"):
        TIMES_STATS["compose"] = bridge_stats(stack.ep)
    print(f"[compose] bridge stats in the container: {TIMES_STATS['compose']}", flush=True)


def test_enable_home_and_move_the_simulated_arm(stack):
    reset_a_start_up_fault(stack)
    for name, args, timeout in (
        ("mode enable", ("mode", "enable"), 120),
        ("mode home", ("mode", "home"), 240),
        ("move joint", ("move", "joint", *human(pose_joints(A)), "--speed-scale", SPEED), 120),
        ("move linear", ("move", "linear", "580", "200", "400", "--speed-scale", SPEED), 120),
    ):
        with Step(name):
            out = armctl(stack, *args, timeout=timeout)
        assert out.returncode == 0, (
            f"{name}: {out.stdout}{out.stderr}; now {armctl(stack, 'mode').stdout}"
        )
        if name.startswith("move"):
            assert "succeeded" in out.stdout, out.stdout
    disable = armctl(stack, "mode", "disable")
    assert disable.returncode == 0, disable.stdout + disable.stderr


def test_stop_is_orderly_and_the_recording_is_complete(stack):
    volume = f"{PROJECT}_logs"
    with Step("stop"):
        stack.run("stop")  # each service its stop_grace_period
    codes = stack.states("{{.State.ExitCode}}/{{.RestartCount}}")
    logs = stack.logs()
    assert all(c == "0/0" for c in codes.values()), f"exit codes/restarts {codes}\n{logs[-4000:]}"
    spurious = [line for line in logs.splitlines() if any(word in line for word in SPURIOUS)]
    assert not spurious, "\n".join(spurious[:20])
    assert "SCHED_FIFO refused" in logs, "the refused real-time priority is not reported"
    mount = sh(
        stack.engine, [stack.engine.docker, "volume", "inspect", "-f", "{{.Mountpoint}}", volume]
    ).stdout.strip()
    files = sorted(p for p in os.scandir(mount) if p.name.endswith(".mcap"))
    assert files, f"no recording on the volume {volume}: {os.listdir(mount)}\n{logs[-3000:]}"
    with Step("read the recording"):
        summary = summarize(files[-1].path)
    assert summary.complete, f"{files[-1].name} is not complete: {summary.stopped_at}"
    assert (
        summary.channels["arm/state/joints"].count > 500 and "arm/motion/status" in summary.channels
    ), sorted(summary.channels)
    with Step("down"):
        stack.down()
    assert not stack.run("ps", "-q").stdout.strip()


def test_armctl_up_sim_bridge_on_the_same_machine():
    """The same host-side measurement of `armctl up --sim`'s bridge (bench/RESULTS.md)."""
    with armctl_stack() as (ep, _proc, _lines):
        with Step("bridge stats under armctl up"):
            TIMES_STATS["armctl up"] = bridge_stats(ep)
    print(f"[compose] bridge stats: {TIMES_STATS}", flush=True)


def test_with_access_rules_a_viewer_asks_ik_and_cannot_move_the_arm(engine, image, tmp_path):
    config_dir, clients = access_config(tmp_path)
    s = Stack(engine, ["docker-compose.yml", "deploy/compose/access.yml"], config_dir=config_dir)
    s.down()
    try:
        with Step("up with access rules, to all healthy"):
            s.run("up", "-d", "--no-build")
            s.wait_healthy()
        ik = armctl(
            s, "ik", "300", "200", "400", "--pitch", "0", "--json", config=clients["viewer"]
        )
        assert ik.returncode == 0 and json.loads(ik.stdout)["solutions"], ik.stdout + ik.stderr
        refused = armctl(s, "mode", "enable", config=clients["viewer"], timeout=60)
        assert refused.returncode != 0, refused.stdout
        moved = armctl(
            s,
            "move",
            "joint",
            "420",
            "820",
            "10",
            "-10",
            "20",
            "5",
            config=clients["viewer"],
            timeout=60,
        )
        assert moved.returncode != 0, moved.stdout
        anonymous = armctl(s, "ik", "300", "200", "400", "--pitch", "0", timeout=60)
        assert anonymous.returncode != 0, "a client without credentials was let in"
        # The rules, not a broken stack: the operator may do what the viewer may not.
        reset_a_start_up_fault(s, clients["operator"])
        allowed = armctl(s, "mode", "enable", config=clients["operator"])
        assert allowed.returncode == 0, (
            allowed.stdout + allowed.stderr + armctl(s, "mode", config=clients["operator"]).stdout
        )
        s.run("stop")
        codes = s.states("{{.State.ExitCode}}/{{.RestartCount}}")
        assert "SCHED_FIFO refused" in s.logs(), "the refused real-time priority is not reported"
        assert all(c == "0/0" for c in codes.values()), (
            f"exit codes/restarts {codes}\n{s.logs()[-4000:]}"
        )
    finally:
        s.down()
    print(
        "[compose] times: "
        + ", ".join(f"{k} {v:.1f} s" for k, v in TIMES.items())
        + "; load average {:.1f} {:.1f} {:.1f}".format(*os.getloadavg()),
        flush=True,
    )
