"""The motor bridge service: the control loop on the CAN bus, over Zenoh.

Subscribes `arm/cmd/joints` (setpoints, newest kept), answers `arm/cmd/{enable, disable,
quick_stop, fault_reset}` and `arm/cmd/home`, publishes `arm/state/joints` every cycle,
`arm/bridge/stats` once per stats period and `arm/fault` on every fault. With `--sim`, six
simulated drives run in this process on the same (virtual) bus.

Every command decodes fully (DriveCommand: a possibly empty map; HomeCommand) and anything
else is refused with `bad_request` before the drives are touched. The bridge's own stops
(the supervisor's loss) are latched like its other faults, and a latched fault's code goes out
in every `arm/state/joints` (`fault`) until a fault_reset clears it.
"""
from __future__ import annotations

import dataclasses
import logging

import zenoh

from common.errors import MessageError
from common.inputs import DropCounter
from common.messages import ENCODING, BridgeStats, DriveCommand, Fault, HomeCommand, JointState, now_ns, pack
from common.service import ServiceContext, answer
from services.motor_bridge import cia402
from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.controller import BridgeController, CycleOutput, FaultEvent
from services.motor_bridge.hardware import CanHardware
from services.motor_bridge.loop import SETPOINT_CAPACITY, ControlLoop
from services.motor_bridge.startup import StartupError

log = logging.getLogger("motor_bridge")
NAME = "motor_bridge"
COMMAND_TIMEOUT_S = 3.0
SIM_INTERFACE, SIM_CHANNEL = "sim-inline", "arm-sim"     # in this process only (sim/inline_bus.py)
# What each command waits for before it replies.
_DONE = {
    "enable": lambda c: c.all_enabled,
    "disable": lambda c: all(s == cia402.SWITCH_ON_DISABLED for s in c.states),
    "quick_stop": lambda c: not any(s == cia402.OPERATION_ENABLED for s in c.states),
    "fault_reset": lambda c: c.fault_cleared and cia402.FAULT not in c.states,
}


def add_arguments(parser) -> None:
    parser.add_argument("--sim", action="store_true", help="run six simulated drives on the bus")
    parser.add_argument("--bridge-config", metavar="FILE.toml", help="overrides of services/motor_bridge/bridge.toml")
    parser.add_argument("--interface", help="python-can interface (overrides the config)")
    parser.add_argument("--channel", help="python-can channel (overrides the config)")
    parser.add_argument("--can-log", metavar="FILE", help="log CAN frames with python-can (.blf, .log, .asc, ...)")


def _command_handler(loop: ControlLoop, what: str):
    def handle(payload: bytes) -> bytes:
        DriveCommand.from_bytes(payload)      # a map, or refused before anything is done
        try:
            loop.request(what)
        except RuntimeError as exc:
            raise MessageError("request", str(exc)) from None
        ok = loop.wait_until(_DONE[what], COMMAND_TIMEOUT_S)
        states = list(loop.ctl.states)
        if not ok:
            blocker = loop.ctl.enable_blocker() if what == "enable" else ""
            raise MessageError("request", f"{what} not completed within {COMMAND_TIMEOUT_S:g} s; drive states {states}"
                               + (f"; {blocker}" if blocker else ""))
        return pack({"drive_state": states, "fault": loop.ctl.fault.code if loop.ctl.fault else ""})
    return handle


HOMING_TIMEOUT_S = 30.0
HOMING_ORDER = ("slider1", "slider2", "joint1", "joint2", "joint3", "joint4")


def _homing_handler(loop: ControlLoop, hardware: CanHardware, model):
    """arm/cmd/home {"axes": [names]} (default all, in HOMING_ORDER): one axis at a time,
    CiA 402 homing mode, then back to CSP/CSV. A carriage is homed only if its home position
    keeps the carriage constraints with the other carriage where it is."""
    names = [a.name for a in loop.ctl.axes]

    def handle(payload: bytes) -> bytes:
        cmd = HomeCommand.from_bytes(payload)
        wanted = list(HOMING_ORDER) if cmd.axes is None else list(cmd.axes)
        if not all(n in names for n in wanted):
            raise MessageError("axes", f"expected a list of axis names from {', '.join(names)}")
        homed = []
        for name in wanted:
            i = names.index(name)
            axis = loop.ctl.axes[i]
            if name in ("slider1", "slider2"):
                other = loop.ctl.measured[1 - i]
                spacing = other - axis.home_position if i == 0 else axis.home_position - other
                if not model.min_carriage_spacing_m <= spacing <= model.max_carriage_spacing_m:
                    raise MessageError("axes", f"homing {name} to {axis.home_position:g} m would make the carriage "
                                       f"spacing {spacing:.3f} m (allowed {model.min_carriage_spacing_m:g}.."
                                       f"{model.max_carriage_spacing_m:.3f} m); move the other carriage first")
            startup = hardware.startups[i]
            if not loop.ctl.all_enabled or loop.ctl.fault is not None:
                raise MessageError("request", "homing needs every drive OPERATION ENABLED and no latched fault")
            # The mode first: the drive starts homing on the rising edge of controlword bit 4,
            # which the controller sends one cycle after the request, long before an SDO is done.
            _set_mode(startup, cia402.Mode.HOMING)
            try:
                loop.request(f"home:{i}")
            except RuntimeError as exc:
                _set_mode(startup, startup.run_mode)
                raise MessageError("request", str(exc)) from None
            try:
                if not loop.wait_until(lambda c: c.homed(i) is not None or c.fault is not None or c.homing_axis != i,
                                       HOMING_TIMEOUT_S):
                    raise MessageError("axes", f"{name}: homing did not finish within {HOMING_TIMEOUT_S:g} s")
                if loop.ctl.homing_axis != i:
                    raise MessageError("axes", f"{name}: homing interrupted (a stop, disable or reset)")
                if loop.ctl.homed(i) is not True:
                    raise MessageError("axes", f"{name}: homing failed ({loop.ctl.homing_report(i)}; "
                                       f"fault {loop.ctl.fault.code if loop.ctl.fault else 'none'})")
            finally:
                try:
                    _set_mode(startup, startup.run_mode)
                finally:
                    loop.request("home_done")
            homed.append(name)
        return pack({"homed": homed, "position": list(map(float, loop.ctl.measured))})
    return handle


def _set_mode(startup, mode) -> None:
    """A mode switch by SDO that waits for 0x6061; a drive that does not follow is named."""
    try:
        startup.set_mode(mode)
    except StartupError as exc:
        raise MessageError("axes", str(exc)) from None


def _supervisor_watch(loop: ControlLoop, on_fault):
    """Defence in depth: once a supervisor has been seen, its token going away quick-stops the
    drives here, without waiting for anyone. A bridge that never saw one runs unsupervised
    (bench and bridge tests); a supervisor that comes back finds the drives stopped."""
    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            log.info("supervisor alive")
            return
        was_enabled = (any(s == cia402.OPERATION_ENABLED for s in loop.ctl.states)
                       or loop.ctl.target_state == cia402.OPERATION_ENABLED)
        message = ("the supervisor's liveliness token went away; quick stop" if was_enabled
                   else "the supervisor's liveliness token went away (drives were not enabled)")
        if not was_enabled:       # an orderly stop of the stack, or a supervisor restarting: nothing to stop
            log.info("%s", message)
            return
        try:
            # A stop of the bridge's own is latched like its other faults: a supervisor that
            # comes back finds the fault (arm/state/joints `fault`) and must reset it.
            loop.request(f"trip:supervisor_lost:{message}")
        except (TimeoutError, RuntimeError) as exc:     # still say why; the loop's own watchdogs remain
            log.error("quick stop after the supervisor's loss not taken: %s", exc)
        on_fault(FaultEvent("supervisor_lost", None, message))
    return on_token


def start(ctx: ServiceContext) -> list:
    args, session, keys = ctx.args, ctx.session, ctx.keys
    config = load_bridge_config(args.bridge_config)
    interface, channel = args.interface, args.channel
    if args.sim and not interface:
        interface, channel = SIM_INTERFACE, channel or SIM_CHANNEL
    if args.sim:     # in-process simulated drives share the GIL: see sim.tpdo_missed_limit
        cycle = dataclasses.replace(
            config.cycle, tpdo_missed_limit=max(config.cycle.tpdo_missed_limit, config.sim.tpdo_missed_limit),
            heartbeat_timeout_ms=max(config.cycle.heartbeat_timeout_ms, config.sim.heartbeat_timeout_ms),
            stale_hold_cycles=max(config.cycle.stale_hold_cycles, config.sim.stale_hold_cycles))
        config = dataclasses.replace(config, cycle=cycle)
    if interface or channel:
        bus = dataclasses.replace(config.bus, interface=interface or config.bus.interface,
                                  channel=channel or config.bus.channel)
        config = dataclasses.replace(config, bus=bus)
    handles: list = []
    if args.sim:
        from services.motor_bridge.sim import inline_bus
        from services.motor_bridge.sim.drives import SimDrives
        inline_bus.register()
        sims = SimDrives(config, realtime=True, bridge_config_path=args.bridge_config)   # [sim.axes.X.drive] too
        sims.start()
        handles.append(sims)
    hardware = CanHardware(config, can_log=args.can_log)
    counts = hardware.open()      # identities per axis from bridge.toml (any CiA 402 drive by default)
    handles.append(hardware)
    controller = BridgeController(config, ctx.model, counts)
    state_pub = session.declare_publisher(keys.state_joints, encoding=ENCODING)
    fault_pub = session.declare_publisher(keys.fault, encoding=ENCODING)
    stats_pub = session.declare_publisher(keys.bridge_stats, encoding=ENCODING)

    def on_state(stamp_ns: int, cycle: int, out: CycleOutput) -> None:
        latched = controller.fault      # read in the cycle thread, which alone changes it
        state_pub.put(JointState(stamp_ns=stamp_ns, cycle=cycle, position=out.position, velocity=out.velocity,
                                 effort=out.effort, drive_state=out.drive_state,
                                 fault=latched.code if latched else None).to_bytes(), encoding=ENCODING)

    def on_fault(f: FaultEvent) -> None:
        log.warning("fault %s: %s", f.code, f.message)
        fault_pub.put(Fault(stamp_ns=now_ns(), source=NAME, code=f.code, message=f.message,
                            severity=f.severity).to_bytes(), encoding=ENCODING)

    def on_stats(r) -> None:
        msg = BridgeStats(stamp_ns=now_ns(), rate_hz=r.rate_hz, period_p50_us=r.period_p50_us,
                          period_p99_us=r.period_p99_us, period_max_us=r.period_max_us,
                          overruns=r.overruns_total, bus_load=r.bus_load).to_dict()
        msg.update(jitter_p99_us=r.jitter_p99_us, overruns_window=r.overruns, cycles=r.cycles,
                   setpoint_lead_min_ms=r.setpoint_lead_min_ms,      # ours: < 0 means a setpoint came late
                   setpoint_intake_cpu_max_us=r.setpoint_intake_cpu_max_us,
                   setpoints_per_cycle_max=r.setpoints_per_cycle_max,
                   dropped_setpoints=sum(loop.dropped.values()), dropped_setpoints_by_reason=dict(loop.dropped))
        stats_pub.put(pack(msg), encoding=ENCODING)

    setpoint_sub = session.declare_subscriber(keys.cmd_joints, zenoh.handlers.RingChannel(SETPOINT_CAPACITY))

    def setpoint_inbox():       # raw payloads: the loop checks their size before it decodes them
        while (sample := setpoint_sub.try_recv()) is not None:
            yield sample.payload

    drops = DropCounter(NAME, lambda f: fault_pub.put(f.to_bytes(), encoding=ENCODING))
    loop = ControlLoop(hardware, controller, on_state, on_fault, on_stats, setpoint_inbox, drops, keys.cmd_joints)
    loop.start()
    # Closed in reverse: the loop stops before the publishers it uses are undeclared.
    handles += [state_pub, fault_pub, stats_pub, setpoint_sub, loop]
    for what in _DONE:
        handles.append(session.declare_queryable(keys.cmd(what), lambda q, h=_command_handler(loop, what): answer(q, h)))
    homing = _homing_handler(loop, hardware, ctx.model)
    handles.append(session.declare_queryable(keys.cmd("home"), lambda q: answer(q, homing)))
    handles.append(session.liveliness().declare_subscriber(keys.alive("supervisor"), _supervisor_watch(loop, on_fault),
                                                           history=True))
    if args.sim:
        from services.motor_bridge.sim_control import declare_sim_queryables
        handles += declare_sim_queryables(session, keys, sims)
    return handles
