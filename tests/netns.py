"""Two network hosts on one machine: Linux network namespaces joined by a veth pair.

    reason = netns_available()          # None, or why not (not root, no `ip`, creation fails)
    with two_hosts() as hosts:          # arm-robot-<pid>-<n> and arm-ws-<pid>-<n>
        proc = hosts.popen(hosts.robot, [sys.executable, "-m", "armctl", "up", ...])
        hosts.link_down()               # the cable is pulled ...
        hosts.link_up()                 # ... and plugged back in

Everything lives inside the two namespaces this module creates: the veth pair is created
directly in them (it never appears in the machine's own namespace), and the machine's
interfaces, addresses and routes are only read, to pick an unused private /30. On exit,
even on failure, whatever still runs in the namespaces is killed and both are deleted.
"""

from __future__ import annotations

import contextlib
import functools
import ipaddress
import itertools
import json
import os
import shutil
import signal
import subprocess
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: The private range the test hosts get their addresses from: 10.213.<x>.<4k>/30.
RANGE = ipaddress.ip_network("10.213.0.0/16")
IP_TIMEOUT_S = 10.0
_counter = itertools.count()

#: Ways to cut the link (see Hosts.link_down).
CARRIER = "carrier"  # `ip link set DEV down` on the workstation end: both ends lose carrier
BLACKHOLE = "blackhole"  # both interfaces stay up; every packet between the hosts is dropped


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["ip", *args], capture_output=True, text=True, timeout=IP_TIMEOUT_S, check=check
    )


def _used_networks() -> list[ipaddress.IPv4Network]:
    """IPv4 networks of the machine's own addresses and routes (the default route left out)."""
    used = []
    for args in (("-j", "-4", "addr", "show"), ("-j", "-4", "route", "show", "table", "all")):
        out = _ip(*args, check=False)
        try:
            entries = json.loads(out.stdout or "[]")
        except json.JSONDecodeError:
            continue
        for entry in entries:
            nets = [f"{a['local']}/{a['prefixlen']}" for a in entry.get("addr_info", ())] or [
                entry.get("dst", "")
            ]
            for net in nets:
                if not net or net == "default":
                    continue
                with contextlib.suppress(ValueError):
                    used.append(ipaddress.ip_network(net, strict=False))
    return used


def pick_subnet() -> ipaddress.IPv4Network:
    """A /30 of RANGE that no address or route on this machine overlaps, varied by pid."""
    used = _used_networks()
    subnets = list(RANGE.subnets(new_prefix=30))
    start = (os.getpid() * 7 + next(_counter) * 131) % len(subnets)
    for net in subnets[start:] + subnets[:start]:
        if not any(net.overlaps(u) for u in used):
            return net
    raise RuntimeError(f"every /30 of {RANGE} is in use on this machine")


def netns_command(ns: str, cmd: Sequence[str]) -> list[str]:
    """`cmd` run inside namespace `ns`. `ip netns exec` execs it (no fork): the pid Popen
    returns is the command's own, so signals reach it directly."""
    return ["ip", "netns", "exec", ns, *cmd]


@dataclass
class Hosts:
    """Two namespaces: `robot` and `ws` (a workstation), one veth pair between them."""

    robot: str
    ws: str
    robot_dev: str
    ws_dev: str
    robot_ip: str
    ws_ip: str
    prefixlen: int
    cut: str | None = None

    def popen(self, ns: str, cmd: Sequence[str], **kwargs) -> subprocess.Popen:
        """Start `cmd` inside namespace `ns` (cwd: the repository unless given)."""
        kwargs.setdefault("cwd", REPO)
        return subprocess.Popen(netns_command(ns, cmd), **kwargs)

    def run(
        self, ns: str, cmd: Sequence[str], timeout: float = 60.0, **kwargs
    ) -> subprocess.CompletedProcess:
        """Run `cmd` inside namespace `ns` to its end; output captured as text unless told."""
        kwargs.setdefault("cwd", REPO)
        kwargs.setdefault("capture_output", True)
        kwargs.setdefault("text", True)
        return subprocess.run(netns_command(ns, cmd), timeout=timeout, **kwargs)

    def link_down(self, how: str = CARRIER) -> None:
        """Cut the link silently: no FIN, no RST, no ICMP reaches either side.

        CARRIER: `ip link set DEV down` on the workstation's end, as when its cable is pulled:
        the robot's end loses carrier too. BLACKHOLE: both interfaces stay up and each host
        gets a blackhole route to the other, as when a switch between them dies or a host
        freezes; packets vanish, nothing is reported to the applications.
        """
        if self.cut is not None:
            raise RuntimeError(f"the link is already cut ({self.cut})")
        if how == CARRIER:
            _ip("-n", self.ws, "link", "set", self.ws_dev, "down")
        elif how == BLACKHOLE:
            _ip("-n", self.ws, "route", "add", "blackhole", f"{self.robot_ip}/32")
            _ip("-n", self.robot, "route", "add", "blackhole", f"{self.ws_ip}/32")
        else:
            raise ValueError(f"how: {how!r} is not {CARRIER!r} or {BLACKHOLE!r}")
        self.cut = how

    def link_up(self) -> None:
        """Undo link_down()."""
        if self.cut == CARRIER:
            _ip("-n", self.ws, "link", "set", self.ws_dev, "up")
        elif self.cut == BLACKHOLE:
            _ip("-n", self.ws, "route", "del", "blackhole", f"{self.robot_ip}/32")
            _ip("-n", self.robot, "route", "del", "blackhole", f"{self.ws_ip}/32")
        self.cut = None


def _kill_namespace_processes(ns: str) -> None:
    """SIGKILL what still runs in `ns`: only processes this module's caller started there."""
    out = _ip("netns", "pids", ns, check=False)
    for pid in out.stdout.split():
        with contextlib.suppress(ProcessLookupError, ValueError):
            os.kill(int(pid), signal.SIGKILL)


def _delete_namespace(ns: str) -> None:
    _kill_namespace_processes(ns)
    _ip("netns", "del", ns, check=False)


@contextlib.contextmanager
def two_hosts(tag: str = "") -> Iterator[Hosts]:
    """Create `arm-robot-<pid>-<n>` and `arm-ws-<pid>-<n>`, a veth pair with addresses .1 (robot)
    and .2 (ws) of a free /30 of 10.213.0.0/16, `lo` and the pair up; delete it all on exit."""
    n = next(_counter)
    suffix = f"{tag}{os.getpid()}-{n}"
    net = pick_subnet()
    robot_ip, ws_ip = (str(a) for a in itertools.islice(net.hosts(), 2))
    hosts = Hosts(
        robot=f"arm-robot-{suffix}",
        ws=f"arm-ws-{suffix}",
        robot_dev="eth-robot",
        ws_dev="eth-ws",
        robot_ip=robot_ip,
        ws_ip=ws_ip,
        prefixlen=net.prefixlen,
    )
    created: list[str] = []
    try:
        for ns in (hosts.robot, hosts.ws):
            _ip("netns", "add", ns)
            created.append(ns)
        # Each end is created in its namespace: the machine's own namespace never sees them.
        _ip(
            "-n",
            hosts.robot,
            "link",
            "add",
            hosts.robot_dev,
            "type",
            "veth",
            "peer",
            "name",
            hosts.ws_dev,
            "netns",
            hosts.ws,
        )
        for ns, dev, addr in (
            (hosts.robot, hosts.robot_dev, robot_ip),
            (hosts.ws, hosts.ws_dev, ws_ip),
        ):
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "addr", "add", f"{addr}/{net.prefixlen}", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
        yield hosts
    finally:
        for ns in reversed(created):
            _delete_namespace(ns)  # the veth pair goes with its namespaces


def namespaces_left(hosts: Hosts) -> list[str]:
    """Which of the hosts' namespaces still exist (for a test to check its cleanup)."""
    listed = _ip("netns", "list", check=False).stdout.split()
    return [ns for ns in (hosts.robot, hosts.ws) if ns in listed]


def _error_text(exc: BaseException) -> str:
    if isinstance(exc, subprocess.CalledProcessError):
        return f"`{' '.join(exc.cmd)}` failed: {(exc.stderr or '').strip() or exc.returncode}"
    return f"{type(exc).__name__}: {exc}"


@functools.lru_cache(maxsize=1)
def netns_available() -> str | None:
    """None when two_hosts() works here, else the reason (not root, no `ip`, creation fails)."""
    if not hasattr(os, "geteuid") or not Path("/proc/self/ns/net").exists():
        return "not Linux (no /proc/self/ns/net)"
    if os.geteuid() != 0:
        return (
            f"not root (euid {os.geteuid()}); "
            "network namespaces need CAP_SYS_ADMIN and CAP_NET_ADMIN"
        )
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2) on PATH"
    try:
        with two_hosts(tag="probe-") as hosts:
            out = hosts.run(
                hosts.ws, ["ip", "-br", "addr", "show", "dev", hosts.ws_dev], timeout=IP_TIMEOUT_S
            )
            if out.returncode != 0 or hosts.ws_ip not in out.stdout:
                return f"`ip netns exec` does not work: {out.stderr.strip() or out.stdout.strip()}"
        return None
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        return f"cannot create namespaces with a veth pair: {_error_text(exc)}"
