"""The motor bridge service: the Zenoh adapter over the control loop on the CAN bus.

Subscribes `arm/cmd/joints` (setpoints, newest kept), answers `arm/cmd/{enable, disable,
quick_stop, fault_reset}` and `arm/cmd/home`, publishes `arm/state/joints` every cycle,
`arm/bridge/stats` once per stats period and `arm/fault` on every fault. With `--sim`, six
simulated drives run in this process on the same (virtual) bus. The adapter parses, hands
requests to the loop, waits on the loop's status and publishes; the decisions are the core's.
The cycle thread starts once every queryable is declared (the service runner's on_ready).

Every command decodes fully (DriveCommand: a possibly empty map; HomeCommand) and anything
else is refused with `bad_request` before the drives are touched. The bridge's own stops
(the supervisor's loss while enabled, the trajectory service's while its goal streams:
core/watch.py) are latched like its other faults, and a latched fault's code goes out
in every `arm/state/joints` (`fault`) until a fault_reset clears it.
"""

from __future__ import annotations

import dataclasses
import logging

import zenoh

from common.errors import ConfigError, MessageError
from common.inputs import DropCounter
from common.messages import (
    ENCODING,
    BridgeStats,
    DriveCommand,
    Fault,
    HomeCommand,
    JointState,
    now_ns,
    pack,
)
from common.service import Parts, ServiceContext, answer
from services.motor_bridge.config import BridgeConfig, load_bridge_config
from services.motor_bridge.core.controller import BridgeController
from services.motor_bridge.core.follower import SETPOINT_CAPACITY
from services.motor_bridge.core.types import CycleOutput, FaultEvent
from services.motor_bridge.core.watch import WATCHED
from services.motor_bridge.io.hardware import CanHardware
from services.motor_bridge.io.homing import home_axes
from services.motor_bridge.io.loop import ControlLoop, LoopStatus
from services.motor_bridge.protocol import cia402

log = logging.getLogger("motor_bridge")
NAME = "motor_bridge"
COMMAND_TIMEOUT_S = 3.0
SIM_INTERFACE, SIM_CHANNEL = "sim-inline", "arm-sim"  # in this process only (sim/inline_bus.py)
# What each command waits for before it replies.
_DONE = {
    "enable": lambda s: s.all_enabled,
    "disable": lambda s: all(st == cia402.SWITCH_ON_DISABLED for st in s.states),
    "quick_stop": lambda s: not any(st == cia402.OPERATION_ENABLED for st in s.states),
    "fault_reset": lambda s: s.fault_cleared and cia402.FAULT not in s.states,
}


def add_arguments(parser) -> None:
    parser.add_argument("--sim", action="store_true", help="run six simulated drives on the bus")
    parser.add_argument(
        "--bridge-config",
        metavar="FILE.toml",
        help="overrides of services/motor_bridge/bridge.toml",
    )
    from services.motor_bridge.sim.physics import DEFAULT_PHYSICS, PHYSICS_KINDS

    parser.add_argument(
        "--physics",
        choices=PHYSICS_KINDS,
        default=DEFAULT_PHYSICS,
        help="with --sim: the drives' physics, independent axes or the MuJoCo twin of the arm",
    )
    parser.add_argument("--interface", help="python-can interface (overrides the config)")
    parser.add_argument("--channel", help="python-can channel (overrides the config)")
    parser.add_argument(
        "--can-log", metavar="FILE", help="log CAN frames with python-can (.blf, .log, .asc, ...)"
    )


def _fault_code(status: LoopStatus) -> str:
    return status.fault.code if status.fault else ""


def _command_handler(loop: ControlLoop, what: str):
    def handle(payload: bytes) -> bytes:
        DriveCommand.from_bytes(payload)  # a map, or refused before anything is done
        try:
            loop.request(what)
        except RuntimeError as exc:
            raise MessageError("request", str(exc)) from None
        ok = loop.wait_for(_DONE[what], COMMAND_TIMEOUT_S)
        status = loop.status
        states = list(status.states)
        if not ok:
            blocker = loop.enable_blocker() if what == "enable" else ""
            raise MessageError(
                "request",
                f"{what} not completed within {COMMAND_TIMEOUT_S:g} s; drive states {states}"
                + (f"; {blocker}" if blocker else ""),
            )
        return pack({"drive_state": states, "fault": _fault_code(status)})

    return handle


def _homing_handler(loop: ControlLoop, model):
    """arm/cmd/home {"axes": [names]} (default all, in io/homing.HOMING_ORDER)."""

    def handle(payload: bytes) -> bytes:
        cmd = HomeCommand.from_bytes(payload)
        homed = home_axes(loop, model, cmd.axes)
        return pack({"homed": homed, "position": list(loop.status.measured)})

    return handle


def _liveliness_watch(loop: ControlLoop, service: str):
    """Defence in depth, and the short way to a stop: a watched service's token going away is
    handed to the cycle, which quick-stops in its next cycle when the arm needs that service
    (core/watch.py) without waiting for the supervisor's hop. A bridge that never saw a
    supervisor runs unsupervised (bench and bridge tests); one that comes back finds the drives
    stopped and the fault latched."""

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            log.info("%s alive", service)
        else:
            loop.service_lost(service)

    return on_token


def effective_config(args, config: BridgeConfig) -> BridgeConfig:
    """bridge.toml with the command line's interface and channel, and the --sim margins."""
    interface, channel = args.interface, args.channel
    if args.sim and not interface:
        interface, channel = SIM_INTERFACE, channel or SIM_CHANNEL
    if args.sim:  # in-process simulated drives share the GIL: see sim.tpdo_missed_limit
        cycle = dataclasses.replace(
            config.cycle,
            tpdo_missed_limit=max(config.cycle.tpdo_missed_limit, config.sim.tpdo_missed_limit),
            heartbeat_timeout_ms=max(
                config.cycle.heartbeat_timeout_ms, config.sim.heartbeat_timeout_ms
            ),
            stale_hold_cycles=max(config.cycle.stale_hold_cycles, config.sim.stale_hold_cycles),
        )
        config = dataclasses.replace(config, cycle=cycle)
    if interface or channel:
        bus = dataclasses.replace(
            config.bus,
            interface=interface or config.bus.interface,
            channel=channel or config.bus.channel,
        )
        config = dataclasses.replace(config, bus=bus)
    return config


class BridgePublishers:
    """arm/state/joints, arm/fault and arm/bridge/stats, put from the cycle thread."""

    def __init__(self, session, keys):
        self.state = session.declare_publisher(keys.state_joints, encoding=ENCODING)
        self.fault = session.declare_publisher(keys.fault, encoding=ENCODING)
        self.stats = session.declare_publisher(keys.bridge_stats, encoding=ENCODING)
        self.loop: ControlLoop | None = None

    @property
    def handles(self) -> list:
        return [self.state, self.fault, self.stats]

    def on_state(self, stamp_ns: int, cycle: int, out: CycleOutput) -> None:
        latched = out.latched
        self.state.put(
            JointState(
                stamp_ns=stamp_ns,
                cycle=cycle,
                position=out.position,
                velocity=out.velocity,
                effort=out.effort,
                drive_state=out.drive_state,
                fault=latched.code if latched else None,
            ).to_bytes(),
            encoding=ENCODING,
        )

    def on_fault(self, f: FaultEvent) -> None:
        log.warning("fault %s: %s", f.code, f.message)
        self.fault.put(
            Fault(
                stamp_ns=now_ns(), source=NAME, code=f.code, message=f.message, severity=f.severity
            ).to_bytes(),
            encoding=ENCODING,
        )

    def on_stats(self, r) -> None:
        dropped = self.loop.dropped
        msg = BridgeStats(
            stamp_ns=now_ns(),
            rate_hz=r.rate_hz,
            period_p50_us=r.period_p50_us,
            period_p99_us=r.period_p99_us,
            period_max_us=r.period_max_us,
            overruns=r.overruns_total,
            bus_load=r.bus_load,
        ).to_dict()
        msg.update(
            jitter_p99_us=r.jitter_p99_us,
            overruns_window=r.overruns,
            cycles=r.cycles,
            setpoint_lead_min_ms=r.setpoint_lead_min_ms,  # ours: < 0 means a setpoint came late
            setpoint_intake_cpu_max_us=r.setpoint_intake_cpu_max_us,
            setpoints_per_cycle_max=r.setpoints_per_cycle_max,
            dropped_setpoints=sum(dropped.values()),
            dropped_setpoints_by_reason=dict(dropped),
        )
        self.stats.put(pack(msg), encoding=ENCODING)


def declare_commands(session, keys, loop: ControlLoop, model) -> list:
    """The command queryables and the watch of the services the arm needs while it moves."""
    handles = [
        session.declare_queryable(
            keys.cmd(what), lambda q, h=_command_handler(loop, what): answer(q, h)
        )
        for what in _DONE
    ]
    homing = _homing_handler(loop, model)
    handles.append(session.declare_queryable(keys.cmd("home"), lambda q: answer(q, homing)))
    handles += [
        session.liveliness().declare_subscriber(
            keys.alive(service), _liveliness_watch(loop, service), history=True
        )
        for service in WATCHED
    ]
    return handles


def start(ctx: ServiceContext, parts: Parts) -> None:
    """The bridge's pieces in order; common.service.Parts closes them last first (the loop stops
    before the publishers it uses are undeclared) and starts the loop's cycle in on_ready, once
    every queryable is declared."""
    args, session, keys = ctx.args, ctx.session, ctx.keys
    config = effective_config(args, load_bridge_config(args.bridge_config))
    if args.physics == "twin" and not args.sim:
        raise ConfigError("--physics", "twin needs --sim: it is the simulated drives' physics")
    if args.sim:
        from services.motor_bridge.sim import inline_bus
        from services.motor_bridge.sim.drives import SimDrives

        inline_bus.register()
        sims = SimDrives(
            config, realtime=True, bridge_config_path=args.bridge_config
        )  # [sim.axes.X.drive] too
        if args.physics == "twin":
            from services.motor_bridge.sim.twin import attach_twin

            twin = attach_twin(sims, args.arm_config)  # before start: the drives step it
            from services.motor_bridge.sim.contact import ContactPublisher

            parts.entity(ContactPublisher(session, keys, twin))  # arm/sim/contact
        sims.start()
        parts.on_close(sims.stop)
    hardware = CanHardware(config, can_log=args.can_log)
    counts = hardware.open()  # identities per axis from bridge.toml (any CiA 402 drive by default)
    parts.on_close(hardware.close)
    controller = BridgeController(config, ctx.model, counts)
    pubs = BridgePublishers(session, keys)
    for entity in pubs.handles:
        parts.entity(entity)
    setpoint_sub = parts.entity(
        session.declare_subscriber(keys.cmd_joints, zenoh.handlers.RingChannel(SETPOINT_CAPACITY))
    )

    def setpoint_inbox():  # raw payloads: the loop checks their size before it decodes them
        while (sample := setpoint_sub.try_recv()) is not None:
            yield sample.payload

    drops = DropCounter(NAME, lambda f: pubs.fault.put(f.to_bytes(), encoding=ENCODING))
    loop = ControlLoop(
        hardware,
        controller,
        pubs.on_state,
        pubs.on_fault,
        pubs.on_stats,
        setpoint_inbox,
        drops,
        keys.cmd_joints,
    )
    pubs.loop = loop
    parts.part(loop)
    for entity in declare_commands(session, keys, loop, ctx.model):
        parts.entity(entity)
    if args.sim:
        from services.motor_bridge.sim.sim_control import declare_sim_queryables

        for entity in declare_sim_queryables(session, keys, sims):
            parts.entity(entity)
