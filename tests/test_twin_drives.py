"""The simulated drives' loops closed on the twin (issue 15): six `TwinAxis` on one shared twin,
stepped cycle by cycle the way the drives' SYNC handlers step them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.config import JOINT_NAMES, load_arm_model
from hybrid_arm.model.dynamics import load_dynamics
from hybrid_arm.model.twin import Twin
from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.sim.physics import AxisParams, Drive
from services.motor_bridge.sim.twin import SharedTwin, TwinAxis

ARM = load_arm_model()
DYN = load_dynamics(ARM)
CYCLE_S = 0.002
START = np.array([0.35, 0.75, 0.0, 0.3, 0.5, 0.0])


def _axes(payload_kg: float = 3.0):
    config = load_bridge_config()
    shared = SharedTwin(Twin(ARM, DYN.with_payload(payload_kg), joints=START), CYCLE_S)
    axes = []
    for name in JOINT_NAMES:
        axis, sim = config.axes[name], config.sim.axes[name]
        params = AxisParams(
            inertia=sim.inertia,
            viscous=sim.viscous,
            coulomb=sim.coulomb,
            max_force=sim.max_force,
            bandwidth_hz=sim.position_bandwidth_hz,
            backlash=sim.backlash,
            counts_per_unit=axis.counts_per_unit,
            max_velocity=2.5 * axis.max_step / CYCLE_S,
            quick_stop_decel=20.0,
        )
        axes.append(TwinAxis(name, params, CYCLE_S, shared))
    return shared, axes


def _run(axes, mode, targets) -> np.ndarray:
    """One SYNC per row of targets (6,), each drive stepped in node order; the largest tracking
    error of each axis (against the target one cycle earlier: the twin's lag)."""
    worst = np.zeros(6)
    previous = None
    for row in targets:
        for axis, target in zip(axes, row):
            axis.step(mode, target)
        if previous is not None:
            worst = np.maximum(worst, np.abs([a.load for a in axes] - previous))
        previous = row
    return worst


def _move(a, b, seconds):
    s = np.linspace(0, 1, int(seconds / CYCLE_S))[:, None]
    return a + (b - a) * (0.5 - 0.5 * np.cos(math.pi * s))


def test_the_drives_track_a_move_with_3_kg_on_the_twin():
    shared, axes = _axes(3.0)
    goal = START + np.array([0.05, -0.05, 0.4, -0.3, 0.4, 0.8])
    during = _run(axes, Drive.POSITION, _move(START, goal, 1.0))
    settled = _run(axes, Drive.POSITION, np.repeat(goal[None], 250, axis=0))
    assert (during[:2] < 5e-4).all() and (during[2:] < 2e-3).all(), during
    q = np.array([a.load for a in axes])
    np.testing.assert_allclose(q, goal, atol=1e-5)  # under gravity, through the linkage
    assert settled[:2].max() < 5e-4
    # The carriages hold the arm's weight: opposite efforts, as statics says (within friction).
    half = (goal[1] - goal[0] - ARM.e2_m) / 2
    lift = math.sqrt(ARM.d1_m**2 - half**2)
    lifted = ("platform", "link1", "link2", "link3", "link4")
    mass = sum(DYN.bodies[b].mass_kg for b in lifted) + DYN.bodies["bar"].mass_kg + 3.0
    load = mass * DYN.gravity_m_s2 * half / (2 * lift)
    band = DYN.axes["slider1"].coulomb + 0.1 * load  # the joint friction may carry part of it
    assert abs(axes[0].effort - load) <= band and abs(axes[1].effort + load) <= band


def test_disabled_drives_leave_the_arm_on_its_brakes():
    shared, axes = _axes(3.0)
    _run(axes, Drive.POSITION, np.repeat(START[None], 100, axis=0))
    held = np.array([a.load for a in axes])
    _run(axes, Drive.OFF, np.zeros((250, 6)))
    assert shared.twin.brakes_engaged[:5].all()
    np.testing.assert_allclose([a.load for a in axes][:5], held[:5], atol=2e-4)  # the brakes' give
    assert all(a.effort == 0.0 for a in axes)


def test_a_quick_stop_ramps_a_moving_carriage_to_rest():
    shared, axes = _axes(0.0)
    goal = START + np.array([0.2, 0.2, 0, 0, 0, 0])
    _run(axes, Drive.POSITION, _move(START, goal, 0.6)[:150])  # mid-move, ~0.5 m/s
    assert abs(axes[0].velocity) > 0.2
    for _ in range(200):
        for axis in axes:
            axis.step(Drive.BRAKE)
        if axes[0].braking_done:
            break
    assert axes[0].braking_done and axes[0].stopped


def test_the_physics_is_a_choice_with_axes_the_default():
    from common.errors import ConfigError
    from services.motor_bridge.sim.physics import (
        DEFAULT_PHYSICS,
        AxisPhysics,
        check_physics_kind,
        make_axis_physics,
        shared_twin,
    )

    assert DEFAULT_PHYSICS == "axes"
    params = AxisParams(
        inertia=4.0,
        viscous=20.0,
        coulomb=4.0,
        max_force=300.0,
        bandwidth_hz=30.0,
        backlash=0.0,
        counts_per_unit=1e5,
        max_velocity=2.0,
        quick_stop_decel=20.0,
    )
    axes = make_axis_physics("axes", "slider1", params, CYCLE_S, position=0.4)
    assert isinstance(axes, AxisPhysics)
    shared = shared_twin(CYCLE_S, START)
    axis = make_axis_physics("twin", "slider1", params, CYCLE_S, shared=shared)
    assert isinstance(axis, TwinAxis) and axis.load == START[0]
    with pytest.raises(ConfigError) as err:
        check_physics_kind("bullet", "--physics")
    assert err.value.field == "--physics"


def test_simulated_canopen_drives_report_the_twins_torque(request):
    """The bridge's simulated CiA 402 drives, driven over a virtual CAN bus with SYNC, on the
    twin: holding the carriages with 3 kg, 0x6077 torque actual carries the statics' load
    (slider1 pushing in, slider2 out); disabled, the brakes hold the positions."""
    import uuid

    from services.motor_bridge.sim import SimDrives
    from services.motor_bridge.sim.twin import attach_twin
    from tests.test_sim_drive import CONFIG, NODE, Master, enable

    names = ("slider1", "slider2")
    channel = f"twin-drives-{uuid.uuid4().hex[:8]}"
    master = Master(channel, [NODE[n] for n in names])
    drives = SimDrives(CONFIG, interface="virtual", channel=channel, names=names, own_clock=False)
    shared = attach_twin(drives, dynamics=DYN.with_payload(3.0))
    request.addfinalizer(master.close)
    request.addfinalizer(drives.stop)
    drives.start()
    counts = {n: round(drives[n].physics.load * CONFIG.axes[n].counts_per_unit) for n in names}
    for n in names:
        enable(master, NODE[n], counts[n])
    for _ in range(250):  # 0.5 s of SYNCs holding the targets
        tpdo = master.cycle({NODE[n]: (0x0F, counts[n]) for n in names})
    q = np.array(shared.state.positions[:2])
    half = (q[1] - q[0] - ARM.e2_m) / 2
    lift = math.sqrt(ARM.d1_m**2 - half**2)
    lifted = ("platform", "link1", "link2", "link3", "link4")
    mass = sum(DYN.bodies[b].mass_kg for b in lifted) + DYN.bodies["bar"].mass_kg + 3.0
    load = mass * DYN.gravity_m_s2 * half / (2 * lift)
    rated = {n: CONFIG.axes[n].rated_torque_nm * DYN.axes[n].motor_rad_per_unit for n in names}
    band = DYN.axes["slider1"].coulomb + 0.1 * load  # friction may carry some
    torque = {n: tpdo[NODE[n]][2] / 1000 * rated[n] for n in names}  # per mille of rated -> N
    assert abs(torque["slider1"] - load) <= band and abs(torque["slider2"] + load) <= band, torque
    for n in names:
        assert abs(tpdo[NODE[n]][1] - counts[n]) <= 50  # held within 50 counts
    held = q.copy()
    for _ in range(50):  # disabled: the brakes take the load
        master.cycle({NODE[n]: (0x06, counts[n]) for n in names})
    assert shared.twin.brakes_engaged[:2].all()
    np.testing.assert_allclose(shared.state.positions[:2], held, atol=1e-4)


def test_a_carriage_driven_into_the_end_stop_faults_its_drive(request):
    """Contact is a fault, as a real drive sees it: slider1 commanded (CSP) past the home end of
    the rail stops at the end stop (the twin reports carriage1 on end_stop_home) while its
    demand goes on, until the drive's following error window trips: FAULT and EMCY 0x8611."""
    import uuid

    from services.motor_bridge.protocol import cia402
    from services.motor_bridge.sim import SimDrives
    from services.motor_bridge.sim.twin import attach_twin
    from tests.test_sim_drive import CONFIG, NODE, WAIT_S, Master, enable

    nid, per_m = NODE["slider1"], CONFIG.axes["slider1"].counts_per_unit
    channel = f"twin-stop-{uuid.uuid4().hex[:8]}"
    master = Master(channel, [nid])
    # joint1 at 90 deg (braked, its drive not enabled): the arm points across the rail; pointing
    # along it, the hanging payload would lie on bar2 at this split (a self-collision).
    drives = SimDrives(
        CONFIG,
        interface="virtual",
        channel=channel,
        names=("slider1", "slider2", "joint1"),
        own_clock=False,
        positions={"slider1": 0.10, "joint1": math.pi / 2},
    )
    shared = attach_twin(drives)
    request.addfinalizer(master.close)
    request.addfinalizer(drives.stop)
    drives.start()
    enable(master, nid, round(0.10 * per_m))
    state, touched, target = None, False, 0.10
    while state != cia402.FAULT and target > -0.2:
        target -= 0.0004  # 0.2 m/s towards the home end
        sw = master.cycle({nid: (0x0F, round(target * per_m))})[nid][0]
        state = cia402.state_from_statusword(sw)
        touched |= any(
            set(c.bodies) == {"carriage1", "end_stop_home"} for c in shared.twin.contacts()
        )
    assert state == cia402.FAULT and touched
    assert shared.twin.contacts() and all(
        set(c.bodies) == {"carriage1", "end_stop_home"} for c in shared.twin.contacts()
    )
    assert shared.state.positions[0] > ARM.carriage_width_m / 2 - 0.005  # the stop held it
    node = master.nodes[nid]
    with node.emcy.emcy_received:
        assert node.emcy.emcy_received.wait_for(
            lambda: [e.code for e in node.emcy.active] == [0x8611], WAIT_S
        )


#: A table beside the rail (frame A), its side in joint 1's swing: the payload, 0.3 m from
#: joint 1's axis, meets it at joint1 = 0.51 rad (config/world.toml's format).
TABLE_BESIDE_THE_RAIL = """
[[obstacles]]
id = "table"
shape = "box"
center = [0.85, 0.30, 0.25]
size = [0.20, 0.20, 0.20]
"""


def test_a_joint_swung_into_a_table_faults_its_drive_and_the_contact_names_the_bodies(
    request, tmp_path
):
    """Contact is a fault: joint1 commanded (CSP, 0.5 rad/s) to swing the payload through a table
    stops against it while its demand goes on, until its drive trips the following error window
    (FAULT, EMCY 0x8611); the twin's contacts, merged as arm/sim/contact publishes them, name the
    payload and the table, with a force, at the table's side (y = 0.20 m)."""
    import uuid

    from hybrid_arm.model.contact import ContactReporter, merge_contacts
    from services.motor_bridge.protocol import cia402
    from services.motor_bridge.sim import SimDrives
    from services.motor_bridge.sim.twin import attach_twin
    from tests.test_sim_drive import CONFIG, NODE, WAIT_S, Master, enable

    world = tmp_path / "world.toml"
    world.write_text(TABLE_BESIDE_THE_RAIL)
    nid, per_rad = NODE["joint1"], CONFIG.axes["joint1"].counts_per_unit
    channel = f"twin-table-{uuid.uuid4().hex[:8]}"
    master = Master(channel, [nid])
    drives = SimDrives(
        CONFIG,
        interface="virtual",
        channel=channel,
        names=("slider1", "slider2", "joint1"),
        own_clock=False,
        positions={"joint1": 0.40},
    )
    shared = attach_twin(drives, world_path=str(world))
    reporter, published = ContactReporter(), []
    shared.on_contacts = lambda contacts, t: published.extend(
        reporter.due(merge_contacts(contacts, 0), t)
    )
    request.addfinalizer(master.close)
    request.addfinalizer(drives.stop)
    drives.start()
    assert shared.twin.contacts() == []
    enable(master, nid, round(0.40 * per_rad))
    state, target = None, 0.40
    while state != cia402.FAULT and target < 1.2:
        target += 0.001  # 0.5 rad/s
        sw = master.cycle({nid: (0x0F, round(target * per_rad))})[nid][0]
        state = cia402.state_from_statusword(sw)
    assert state == cia402.FAULT
    assert 0.45 < shared.state.positions[2] < 0.56  # stopped at the table, not at the demand
    assert published and {m.bodies for m in published} == {("obstacle_table", "payload")}
    assert all(m.force > 0 for m in published)
    assert published[-1].position[1] == pytest.approx(0.20, abs=0.01)  # the table's side
    node = master.nodes[nid]
    with node.emcy.emcy_received:
        assert node.emcy.emcy_received.wait_for(
            lambda: [e.code for e in node.emcy.active] == [0x8611], WAIT_S
        )
