"""armctl end to end: `armctl up` brings the stack up and down; ik/fk talk to it; clear failures."""

import json
import signal

import pytest
import zenoh

from common.keys import Keys
from common.session import session_config
from tests.conftest import armctl_stack, endpoint, free_port, require_realtime_sim, run_armctl


@pytest.fixture(scope="module")
def stack():
    """`armctl up --sim` on a free port, as a user would run it."""
    with armctl_stack() as running:
        yield running


def test_ik_through_the_stack_prints_solutions(stack):
    ep = stack[0]
    out = run_armctl("ik", "300", "200", "400", "--pitch", "0", "--max", "4", "-e", ep)
    assert out.returncode == 0, out.stderr
    assert "4 solutions" in out.stdout and "slider1 [mm]" in out.stdout
    js = run_armctl("ik", "300", "200", "400", "--pitch", "0", "--max", "2", "--json", "-e", ep)
    reply = json.loads(js.stdout)
    assert len(reply["solutions"]) == 2 and reply["reason"] == ""


def test_ik_full_orientation_flags_and_fk(stack):
    ep = stack[0]
    fk = json.loads(
        run_armctl(
            "fk", "256", "542", "-91.16", "109.21", "-37.36", "170.9", "--json", "-e", ep
        ).stdout
    )
    x, y, z = (v * 1000 for v in fk["position"])
    out = run_armctl(
        "ik", f"{x}", f"{y}", f"{z}", "--quat", *map(str, fk["orientation"]), "--json", "-e", ep
    )
    assert len(json.loads(out.stdout)["solutions"]) >= 1
    human = run_armctl("fk", "256", "542", "-91.16", "109.21", "-37.36", "170.9", "-e", ep)
    assert "position [mm]" in human.stdout and "within limits: yes" in human.stdout
    rpy = run_armctl("ik", "300", "200", "400", "--rpy", "0", "90", "0", "-e", ep)
    assert rpy.returncode == 0 and "no solution: unreachable" in rpy.stdout


def test_refused_request_is_reported(stack):
    out = run_armctl("ik", "300", "200", "400", "--pitch", "0", "--step", "0.001", "-e", stack[0])
    assert out.returncode == 1 and "step" in out.stderr and "bad_request" in out.stderr


def test_no_router_gives_a_clear_message():
    out = run_armctl("ik", "300", "200", "400", "--pitch", "0", "-e", endpoint(free_port()))
    assert out.returncode == 2 and "cannot reach a Zenoh router" in out.stderr


def test_router_without_kinematics_gives_a_clear_message():
    ep = endpoint(free_port())
    with zenoh.open(session_config(listen=[ep], mode="router")):
        out = run_armctl("ik", "300", "200", "400", "--pitch", "0", "--timeout", "1", "-e", ep)
    assert out.returncode == 2 and "nothing answered on arm/ik" in out.stderr


def test_armctl_enables_the_simulated_drives_and_moves_a_joint(stack):
    ep = stack[0]
    with zenoh.open(session_config(connect=[ep], mode="client")) as session:
        require_realtime_sim(session, Keys("arm"))
    out = run_armctl("mode", "enable", "-e", ep)
    assert out.returncode == 0 and "mode READY" in out.stdout, out.stdout + out.stderr
    out = run_armctl(
        "move", "joint", "420", "820", "10", "-10", "20", "5", "--speed-scale", "0.3", "-e", ep
    )
    assert out.returncode == 0, out.stderr
    import re

    now = dict(
        (name, float(v)) for name, v in re.findall(r"(\w+) (-?[0-9.]+) (?:mm|deg)", out.stdout)
    )
    assert (
        abs(now["slider1"] - 420) < 1.0
        and abs(now["joint1"] - 10) < 0.1
        and abs(now["joint3"] - 20) < 0.1
    ), out.stdout
    out = run_armctl("mode", "disable", "-e", ep)
    assert out.returncode == 0 and "mode OFF" in out.stdout, out.stdout + out.stderr


def test_sigterm_stops_everything_in_order(stack):
    _, proc, lines = stack
    proc.send_signal(signal.SIGTERM)
    lines.wait_for("kinematics stopped", 30)
    lines.wait_for("motor_bridge stopped", 30)
    lines.wait_for("stack stopped", 30)
    assert proc.wait(30) == 0
