"""`armctl up`: a router-mode session in this process, then every service as a child process.

Prints when every service's liveliness token has been seen; SIGINT/SIGTERM stops the services
in reverse order, then the router. A service that fails is restarted, as compose's
`restart: on-failure` does, unless it fails RESTART_LIMIT times within RESTART_WINDOW_S.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import threading
import time

import zenoh

from armctl.stack import ServiceSpec, stack_services
from common.keys import Keys
from common.session import DEFAULT_CONNECT, local_endpoint, session_config

log = logging.getLogger("armctl.up")
DEFAULT_LISTEN = DEFAULT_CONNECT  # the router listens where clients connect by default
STOP_GRACE_S = 5.0


class AliveSet:
    """Liveliness tokens under <root>/alive/*, with an event for every change."""

    def __init__(self, keys: Keys):
        self.keys = keys
        self.alive: set[str] = set()
        self.changed = threading.Condition()
        self.stopping = False  # tokens vanish on an orderly stop; only warn otherwise

    def __call__(self, sample: zenoh.Sample) -> None:
        name = self.keys.service_of(sample.key_expr)
        with self.changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
            else:
                self.alive.discard(name)
                if not self.stopping:
                    log.warning("service %s lost its liveliness token", name)
            self.changed.notify_all()

    def wait_for(self, names: set[str], timeout_s: float, abort=lambda: False) -> bool:
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while not names <= self.alive:
                left = deadline - time.monotonic()
                if left <= 0 or abort():
                    return False
                self.changed.wait(min(left, 0.2))  # short waits so a dead child is noticed
        return True


RESTART_LIMIT = int(
    os.environ.get("ARM_UP_RESTART_LIMIT", "5")
)  # the fault benchmark kills more often
RESTART_WINDOW_S = 60.0


class RestartPolicy:
    """A failed service is restarted, unless it failed RESTART_LIMIT times within the window."""

    def __init__(self):
        self.failures: dict[str, list[float]] = {}
        self.gave_up = False

    def allow(self, name: str) -> bool:
        now = time.monotonic()
        recent = [t for t in self.failures.get(name, []) if now - t < RESTART_WINDOW_S] + [now]
        self.failures[name] = recent
        self.gave_up = len(recent) >= RESTART_LIMIT
        return not self.gave_up


#: The services' scheduling priority where permitted (a robot PC's control stack comes before the
#: tools people start next to it: a CLI's start-up alone takes a core for a second).
SERVICE_NICE = -10


def _raise_priority() -> None:
    """SERVICE_NICE for the calling thread and the threads it starts (Linux nice is per thread)."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, SERVICE_NICE)
    except OSError:
        pass  # not permitted: normal priority


def _service_preexec() -> None:
    _die_with_parent()
    _raise_priority()


def _die_with_parent() -> None:
    """In the child: SIGTERM when `armctl up` dies, even by SIGKILL, so no service is orphaned
    (Linux prctl PR_SET_PDEATHSIG; elsewhere the orderly stop is all there is)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class ChildProcesses:
    """The services as child processes of `armctl up`: started in order, a failed one restarted
    while the RestartPolicy allows, all stopped in reverse order."""

    def __init__(
        self,
        connect: str,
        root: str,
        sim: bool,
        record_dir: str | None = None,
        physics: str | None = None,
        world_file: str | None = None,
    ):
        self.connect, self.root, self.sim, self.record_dir = connect, root, sim, record_dir
        self.physics, self.world_file = physics, world_file
        self.env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.procs: list[tuple[ServiceSpec, subprocess.Popen]] = []

    def _spawn(self, spec: ServiceSpec) -> subprocess.Popen:
        return subprocess.Popen(
            spec.command(
                self.connect,
                self.root,
                self.sim,
                out_dir=self.record_dir,
                physics=self.physics,
                world_file=self.world_file,
            ),
            env=self.env,
            preexec_fn=_service_preexec,
        )

    def start(self, spec: ServiceSpec) -> None:
        self.procs.append((spec, self._spawn(spec)))

    def any_exited(self) -> bool:
        return any(proc.poll() is not None for _, proc in self.procs)

    def restart_failed(self, policy: RestartPolicy) -> bool:
        """Restart each service that exited with an error; False (nothing more restarted) once
        `policy` gives up on one. A clean exit stays down, as compose's on-failure leaves it."""
        for i, (spec, proc) in enumerate(self.procs):
            if proc.poll() is None or proc.returncode == 0:
                continue
            if not policy.allow(spec.name):
                log.error(
                    "%s failed %d times within %.0f s; stopping the stack",
                    spec.name,
                    RESTART_LIMIT,
                    RESTART_WINDOW_S,
                )
                return False
            log.warning(
                "%s exited (code %s); restarting it, as compose's restart: on-failure would",
                spec.name,
                proc.returncode,
            )
            self.procs[i] = (spec, self._spawn(spec))
        return True

    def stop_all(self) -> None:
        """SIGTERM in reverse start order, each given STOP_GRACE_S before it is killed."""
        for spec, proc in reversed(self.procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(STOP_GRACE_S)
                except subprocess.TimeoutExpired:
                    log.warning(
                        "%s did not stop within %.0f s; killing it", spec.name, STOP_GRACE_S
                    )
                    proc.kill()
                    proc.wait()
            log.info("%s stopped (exit %s)", spec.name, proc.returncode)

    def kill_all(self) -> None:
        """The last resort on the way out (an exception): no child outlives `armctl up`."""
        for _, proc in self.procs:
            if proc.poll() is None:
                proc.kill()


def run_router(listen: list[str] | None, config_file: str | None = None) -> int:
    """A router-mode session and nothing else, until SIGINT/SIGTERM."""
    from common.service import wait_for_stop_signal

    listen = listen or [DEFAULT_LISTEN]
    _raise_priority()  # every setpoint passes through the router: it is in the control path
    try:
        router = zenoh.open(session_config(listen=listen, mode="router", config_file=config_file))
    except zenoh.ZError as exc:  # a port in use, a missing certificate, a bad config
        log.error("cannot start the router on %s: %s", ", ".join(listen), exc)
        return 2
    with router:
        print(f"router on {', '.join(listen)}", flush=True)
        wait_for_stop_signal()
    return 0


def run_up(
    listen: list[str] | None,
    root: str,
    sim: bool,
    config_file: str | None = None,
    start_timeout_s: float = 60.0,
    services: tuple[ServiceSpec, ...] | None = None,
    ready: threading.Event | None = None,
    record_dir: str | None = None,
    physics: str | None = None,
    world_file: str | None = None,
) -> int:
    listen = listen or [DEFAULT_LISTEN]
    services = services if services is not None else stack_services(record_dir is not None)
    keys = Keys(root)
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    children = ChildProcesses(
        local_endpoint(listen[0]), keys.root, sim, record_dir, physics, world_file
    )
    _raise_priority()  # before the router's threads start: they inherit it
    try:
        with zenoh.open(
            session_config(listen=listen, mode="router", config_file=config_file)
        ) as router:
            alive = AliveSet(keys)
            watcher = router.liveliness().declare_subscriber(keys.alive("*"), alive, history=True)
            for spec in services:
                children.start(spec)
            names = {s.name for s in services}
            if not alive.wait_for(
                names, start_timeout_s, abort=lambda: stop.is_set() or children.any_exited()
            ):
                log.error("not up: no liveliness from %s", ", ".join(sorted(names - alive.alive)))
                children.stop_all()
                return 1
            print(
                f"stack up: {', '.join(s.name for s in services)} alive; router on "
                f"{', '.join(listen)}"
                f"{' (simulated drives)' if sim else ''}. Ctrl-C stops it.",
                flush=True,
            )
            if ready is not None:
                ready.set()
            restarts = RestartPolicy()
            while not stop.wait(0.5):
                if not children.restart_failed(restarts):
                    break
            alive.stopping = True
            children.stop_all()
            watcher.undeclare()
        print("stack stopped", flush=True)
        return 1 if restarts.gave_up else 0
    finally:
        children.kill_all()
        for s, handler in previous.items():
            signal.signal(s, handler)
