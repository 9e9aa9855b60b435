"""The motor bridge SIGKILLed in the middle of a linear move. Its simulated drives must outlive it,
so they run in their own process on a python-can-remote bus (as in test_bridge_remote.py), with
their SYNC watchdog on: when the master's SYNC stops they quick-stop on their own clock. The
supervisor sees the bridge's token go (FAULT); the arm is read over the bus itself (SDO), as a
service technician's tool would; a new bridge and `reset`, `enable` bring it back to READY."""

import canopen
import numpy as np
import pytest

from armctl.client import query
from common.keys import Keys
from common.messages import JointState, ModeState
from hybrid_arm.testing import Watcher
from hybrid_arm.testing.can import remote_bridge_args, start_can_server, start_remote_drives
from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.protocol import cia402, codecs
from services.motor_bridge.sim.dictionary import drive_object_dictionary
from tests.conftest import start_module, stop_process, wait_alive
from tests.test_trajectory_service import (
    KIN,
    TOOL,
    A,
    B,
)  # the paper's tracking line, tool along +y

KEYS = Keys("bridgeloss/arm")
BRIDGE_RATE_HZ = 100.0  # websockets between processes: a slower bus
SYNC_WATCHDOG_MS = 200  # 20 bridge periods
DRIVE_WATCHDOG_MS = 250  # the drives' watch of the bridge's heartbeat
#: The end point's travel from the kill to standstill: the CSV carriages run on at their last
#: velocity until the drives' SYNC watchdog (200 ms, checked every 20 ms), then brake; the CSP
#: joints hold their last target. At speed_scale 0.2 the line A -> B peaks at 0.3 m/s; measured
#: 35-38 mm over three runs (the watchdog's 200 ms at ~0.2 m/s, the ramp, this client's lag).
MAX_TRAVEL_M = 0.15
CONFIG = load_bridge_config()


class Seen(Watcher):
    """The newest arm/mode and arm/state/joints under this test's root."""

    def __init__(self, session):
        super().__init__(
            session, (KEYS.mode, ModeState.from_bytes), (KEYS.state_joints, JointState.from_bytes)
        )

    @property
    def mode(self) -> ModeState | None:
        return self.latest(KEYS.mode)

    @property
    def state(self) -> JointState | None:
        return self.latest(KEYS.state_joints)


def request(client, what: str) -> str:
    return query(client, KEYS.mode_request, {"request": what}, 15.0)["mode"]


@pytest.fixture()
def split_stack(router, client, tmp_path):
    """CAN server, drives, bridge, trajectory, supervisor (which requires the bridge and the
    trajectory), all under their own root."""
    server, channel = start_can_server("shared", priority=True)
    procs = {"server": server}
    bridge_cfg = tmp_path / "bridge.toml"
    # The drives watch the bridge's heartbeat (0x1016): over websockets between processes on a
    # loaded machine, 50 ms (5 periods at 100 Hz) is tripped by stalls that are not the bridge's
    # death.
    bridge_cfg.write_text(
        f"[cycle]\nrate_hz = {BRIDGE_RATE_HZ}\ndrive_watchdog_ms = {DRIVE_WATCHDOG_MS}\n"
    )
    sup_cfg = tmp_path / "supervisor.toml"
    sup_cfg.write_text('[services]\nrequired = ["motor_bridge", "trajectory"]\n')

    def bridge():
        return start_module(
            "services.motor_bridge",
            router,
            *remote_bridge_args(KEYS.root, channel, bridge_cfg),
            log_path=tmp_path / "bridge.log",
        )

    try:
        procs["drives"] = start_remote_drives(
            channel, tmp_path / "drives.log", "--sync-watchdog-ms", str(SYNC_WATCHDOG_MS)
        )
        procs["bridge"] = bridge()
        wait_alive(client, KEYS.alive("motor_bridge"), proc=procs["bridge"])
        procs["trajectory"] = start_module(
            "services.trajectory", router, "--root", KEYS.root, log_path=tmp_path / "trajectory.log"
        )
        wait_alive(client, KEYS.alive("trajectory"), proc=procs["trajectory"])
        procs["supervisor"] = start_module(
            "services.supervisor",
            router,
            "--root",
            KEYS.root,
            "--supervisor-config",
            str(sup_cfg),
            log_path=tmp_path / "supervisor.log",
        )
        wait_alive(client, KEYS.alive("supervisor"), proc=procs["supervisor"])
        yield procs, bridge, channel
    finally:
        for name in ("supervisor", "trajectory", "bridge", "drives", "server"):
            if name in procs:
                stop_process(procs[name])


def read_arm(network: canopen.Network) -> tuple[list[str], np.ndarray]:
    """Every drive's CiA 402 state and the joint positions, by SDO over the bus."""
    states, positions = [], []
    for axis in CONFIG.axes.values():
        node = network.nodes.get(axis.node_id) or network.add_node(
            axis.node_id, drive_object_dictionary(axis.node_id)
        )
        statusword = int.from_bytes(node.sdo.upload(cia402.STATUSWORD, 0), "little")
        counts = int.from_bytes(node.sdo.upload(cia402.POSITION_ACTUAL, 0), "little", signed=True)
        states.append(cia402.state_from_statusword(statusword))
        positions.append(codecs.counts_to_position(axis, counts))
    return states, np.array(positions)


def test_the_bridge_killed_mid_linear_move_faults_the_drives_stop_on_their_own_and_reset_recovers(
    client, split_stack
):
    procs, start_bridge, channel = split_stack
    seen = Seen(client)
    try:
        seen.wait(
            lambda s: s.state is not None and s.mode is not None and not s.mode.missing,
            20,
            "the stack",
        )
        assert request(client, "enable") == "READY"
        qa = min(
            KIN.ik_pose(A, TOOL).joints,
            key=lambda q: np.linalg.norm(q - np.array(seen.state.position)),
        )
        # Slowly: the bridge's step bound is per cycle (bridge.toml max_step_*), and a cycle here
        # is 10 ms.
        to_a = query(
            client, KEYS.motion_goal, {"type": "joint", "joints": qa.tolist(), "speed_scale": 0.15}
        )
        assert to_a["goal_id"], to_a
        seen.wait(
            lambda s: s.mode.mode == "READY" and np.allclose(s.state.position, qa, atol=3e-3),
            40,
            "the arm at A",
        )
        reply = query(
            client, KEYS.motion_goal, {"type": "linear", "position": B.tolist(), "speed_scale": 0.2}
        )
        assert reply["goal_id"], reply
        seen.wait(
            lambda s: KIN.fk(np.array(s.state.position))[0][0][0] > A[0] + 0.08,
            15,
            "a third of the way to B",
        )
        at_kill = np.array(seen.state.position)
        procs["bridge"].kill()
        procs["bridge"].wait()
        seen.wait(
            lambda s: s.mode.mode == "FAULT" and "service_lost: motor_bridge" in s.mode.reason,
            5,
            "FAULT",
        )
        network = canopen.Network()
        network.connect(interface="remote", channel=channel)
        try:
            states, before = read_arm(network)
            for _ in range(100):  # each read waits for the drives' SDO answers
                states, now = read_arm(network)
                if cia402.OPERATION_ENABLED not in states and np.abs(now - before).max() < 1e-6:
                    break
                before = now
        finally:
            network.disconnect()
        assert all(s in (cia402.QUICK_STOP_ACTIVE, cia402.SWITCH_ON_DISABLED) for s in states), (
            states
        )
        assert np.abs(now - before).max() < 1e-6, "the arm still moving"
        travel = float(np.linalg.norm(KIN.fk(now)[0][0] - KIN.fk(at_kill)[0][0]))
        assert travel < MAX_TRAVEL_M, (
            f"the end point travelled {travel * 1000:.1f} mm after the kill"
        )
        procs["bridge"] = start_bridge()
        wait_alive(client, KEYS.alive("motor_bridge"), proc=procs["bridge"])
        seen.wait(lambda s: not s.mode.missing, 10, "the supervisor seeing the new bridge")
        assert request(client, "reset") == "OFF"
        assert request(client, "enable") == "READY"
        np.testing.assert_allclose(
            seen.state.position, now, atol=1e-3
        )  # the arm stayed where it stopped
    finally:
        seen.close()
