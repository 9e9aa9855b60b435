"""The tool publisher's child process (services/kinematics/tool.py): its command line follows
the service's flags, and a child that does not come up is a clear start-up error."""

import argparse
import sys

import pytest

from common.errors import ArmError
from services.kinematics.tool import ToolProcess, child_argv


def args(**change) -> argparse.Namespace:
    base = dict(
        connect=["tcp/127.0.0.1:7447"],
        listen=None,
        mode="client",
        config=None,
        root="robot7/arm",
        arm_config=None,
        tool_rate=50.0,
        log_level="WARNING",
    )
    return argparse.Namespace(**{**base, **change})


def test_the_child_gets_the_service_s_session_root_model_and_rate():
    argv = child_argv(args(config="client.json5", arm_config="arm.toml"))
    assert argv[1:3] == ["-m", "services.kinematics.tool"]
    flags = " ".join(argv[3:])
    for part in (
        "--root robot7/arm",
        "--mode client",
        "--tool-rate 50.0",
        "--connect tcp/127.0.0.1:7447",
        "--config client.json5",
        "--arm-config arm.toml",
        "--log-level WARNING",
    ):
        assert part in flags


def test_a_listening_or_router_service_s_child_connects_to_it_as_a_client():
    argv = " ".join(child_argv(args(connect=None, listen=["tcp/0.0.0.0:7500"], mode="router")))
    assert "--connect tcp/127.0.0.1:7500" in argv and "--mode client" in argv


def test_a_child_that_exits_before_it_is_ready_fails_the_start_at_once():
    tool = ToolProcess([sys.executable, "-c", "import sys; sys.exit(3)"])
    with pytest.raises(ArmError, match="exit code 3"):
        tool.start(timeout_s=30.0)
    assert tool.proc.poll() == 3


def test_the_child_does_not_outlive_a_killed_service(router, client, tmp_path):
    """SIGKILL the kinematics service: its tool child ends within seconds (the parent's death
    signal, or its own watch of the parent with a bounded close); a CI run once found an
    orphan still publishing minutes later. Waits on the child's pidfd, not on a sleep."""
    import os
    import select
    import signal

    from common.keys import Keys
    from tests.conftest import start_module, stop_process, wait_alive

    keys = Keys("toolkill/arm")
    service = start_module(
        "services.kinematics", router, "--root", keys.root, log_path=tmp_path / "k.log"
    )
    try:
        wait_alive(client, keys.alive("kinematics"), proc=service)
        children = open(f"/proc/{service.pid}/task/{service.pid}/children").read().split()
        assert len(children) == 1, children
        child = int(children[0])
        assert "services.kinematics.tool" in open(f"/proc/{child}/cmdline").read()
        pidfd = os.pidfd_open(child)
        os.kill(service.pid, signal.SIGKILL)
        service.wait(10)
        ended, _, _ = select.select([pidfd], [], [], 10.0)  # readable once the child has exited
        os.close(pidfd)
        assert ended, f"the tool child {child} outlived its killed service by 10 s"
    finally:
        stop_process(service)
