"""`armctl can check`: each configured axis of bridge.toml against the drive at its node id,
over SDO uploads only, before anything moves: what would block the bridge's start-up.

Levels: `ok`; `info` (shown, harmless); `warn` (the bridge may start, but look: e.g. a unit
the bridge does not assume, no master watchdog object); `block` (the start-up will refuse, or
the axis cannot work: no answer, not CiA 402, another identity than configured, the mode or
the homing method not supported, no heartbeat producer). Any `block`: exit status 1.
"""

from __future__ import annotations

from armctl.can_bus import Master, bus_args, open_bus, probe
from armctl.can_drive_checks import (  # re-exported: the report's parts were defined here
    LEVELS,
    Absent,
    AxisReport,
    DriveChecks,
    Finding,
)
from armctl.can_setting_checks import SettingChecks
from services.motor_bridge.config import load_bridge_config

__all__ = [
    "LEVELS",
    "Absent",
    "AxisCheck",
    "AxisReport",
    "Finding",
    "add_check_parser",
    "run_check",
]


def add_check_parser(csub, flags) -> None:
    check = csub.add_parser(
        "check",
        parents=[flags],
        help="each configured axis against its drive: identity, units, "
        "modes (0x6502), homing methods; what blocks start-up",
    )
    check.add_argument(
        "--axes", help="only these axes, comma separated (default all of bridge.toml)"
    )
    check.add_argument(
        "--timeout",
        type=float,
        default=300.0,
        metavar="MS",
        help="SDO answer timeout (default 300)",
    )


class AxisCheck(DriveChecks, SettingChecks):
    """The checks of one axis, in the order the bridge's start-up meets them."""

    def run(self) -> AxisReport:
        if self.device_type():
            for step in (
                self.identity,
                self.state,
                self.objects,
                self.modes,
                self.homing,
                self.heartbeat,
                self.watchdog,
                self.units,
                self.interpolation_period,
                self.quick_stop,
            ):
                step()
        return self.report


def run_check(args) -> int:
    from armctl.can_cmd import UsageError, emit, timeout_s

    config = load_bridge_config(args.bridge_config)  # a bad file: ConfigError naming the field
    names = list(config.axes)
    if args.axes:
        names = [n.strip() for n in args.axes.split(",")]
        unknown = [n for n in names if n not in config.axes]
        if unknown:
            raise UsageError(
                "--axes",
                f"unknown {', '.join(unknown)}; expected names from {', '.join(config.axes)}",
            )
    where = bus_args(args)
    with Master(open_bus(where), timeout_s(args)) as master:
        found, _ = probe(master, list(range(1, 128)), timeout_s(args))
        reports = [AxisCheck(master, config.axes[n], config).run() for n in names]
    configured = {a.node_id for a in config.axes.values()}
    result = {
        "bus": vars(where),
        "axes": [_as_dict(r) for r in reports],
        "other_nodes": sorted(set(found) - configured),
        "problems": [],
    }
    master_id = getattr(config.cycle, "master_node_id", None)
    if master_id in found:
        result["problems"].append(
            f"node {master_id} answers SDO, but cycle.master_node_id = {master_id} is the "
            f"bridge's own heartbeat id"
        )
    result["blockers"] = sum(r.blocked for r in reports) + len(result["problems"])
    emit(args, result, _print_check)
    return 1 if result["blockers"] else 0


def _as_dict(report: AxisReport) -> dict:
    return {
        "axis": report.axis,
        "node": report.node,
        "ok": not report.blocked,
        "findings": [vars(f) for f in report.findings],
    }


MARKS = {
    "ok": ("ok", "green"),
    "info": ("  ", "dim"),
    "warn": ("!!", "yellow"),
    "block": ("XX", "bold red"),
}


def _print_check(result: dict) -> None:
    from rich.markup import escape

    from armctl.can_cmd import console

    out = console()
    for axis in result["axes"]:
        verdict = "[green]ready[/]" if axis["ok"] else "[bold red]BLOCKED[/]"
        out.print(f"[bold]{axis['axis']}[/] (node {axis['node']}): {verdict}")
        for f in axis["findings"]:
            mark, style = MARKS[f["level"]]
            obj = f"{f['object']:>7} " if f["object"] else " " * 8
            out.print(f"  [{style}]{mark}[/] {obj}{escape(f['message'])}")
    for problem in result["problems"]:
        out.print(f"[bold red]XX[/] {escape(problem)}")
    if result["other_nodes"]:
        out.print(
            "other nodes on the bus, not in bridge.toml: "
            f"{', '.join(map(str, result['other_nodes']))}"
        )
    if result["blockers"]:
        out.print(f"[bold red]{result['blockers']} problem(s) would block the start-up[/]")
    else:
        out.print("[green]nothing blocks the start-up[/] (warnings above are worth a look)")
