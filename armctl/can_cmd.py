"""`armctl can ...`: bring-up tools for a real CAN bus, used before anything moves.

    armctl can scan                      which nodes answer: device type, identity, name
    armctl can sdo read NODE INDEX[:SUB] [--type T]
    armctl can sdo write NODE INDEX[:SUB] VALUE --type T
    armctl can monitor [--duration S]    heartbeats (NMT states) and EMCYs, live
    armctl can record FILE [--duration S] [--count N]    the bus into a python-can log file
    armctl can check [--bridge-config FILE]              what would block the bridge's start-up

Every command is read-only except `sdo write`; none sends NMT, SYNC or PDOs, none enables a
drive. Exit status: 0 done, 1 the bus or a drive said no (or `check` found a blocker), 2 bad
input or no bus.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

import canopen

from armctl.can_bus import Master, bus_args, open_bus, probe
from armctl.can_codec import (
    TYPES,
    UsageError,
    decode_value,
    device_type_text,
    encode_value,
    nmt_state_name,
    parse_address,
    parse_node,
    parse_nodes,
    show_value,
)

log = logging.getLogger("armctl.can")
DEFAULT_SDO_TIMEOUT_MS = 300.0
IDENTITY_FIELDS = ("vendor_id", "product_code", "revision", "serial")
TEXT_OBJECTS = ((0x1008, "name"), (0x1009, "hardware_version"), (0x100A, "software_version"))


def _bus_flags() -> argparse.ArgumentParser:
    flags = argparse.ArgumentParser(add_help=False)
    g = flags.add_argument_group("bus (python-can names; defaults from bridge.toml [bus])")
    g.add_argument("--interface", help="python-can interface, e.g. socketcan, pcan, kvaser, remote")
    g.add_argument("--channel", help="e.g. can0")
    g.add_argument("--bitrate", type=int, metavar="BIT/S")
    g.add_argument(
        "--bridge-config", metavar="FILE", help="TOML overlaid on the packaged bridge.toml"
    )
    flags.add_argument("--json", action="store_true", help="machine-readable output")
    return flags


def add_parser(sub) -> None:
    flags = _bus_flags()
    can = sub.add_parser(
        "can",
        help="bring-up tools on a real CAN bus (read-only except `sdo write`; "
        "nothing enables a drive)",
    )
    csub = can.add_subparsers(dest="can_command", required=True)
    scan = csub.add_parser(
        "scan", parents=[flags], help="node ids that answer: 0x1000, 0x1018, 0x1008"
    )
    scan.add_argument(
        "--nodes", default="1-127", help="node ids to probe, e.g. 1-6,10 (default 1-127)"
    )
    scan.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_SDO_TIMEOUT_MS,
        metavar="MS",
        help="how long to wait for answers (default 300 ms)",
    )
    sdo = csub.add_parser("sdo", help="read or write one object of one node")
    ssub = sdo.add_subparsers(dest="sdo_command", required=True)
    for name in ("read", "write"):
        p = ssub.add_parser(
            name, parents=[flags], help=f"SDO {'upload' if name == 'read' else 'download'}"
        )
        p.add_argument("node", metavar="NODE", help="node id 1..127")
        p.add_argument("address", metavar="INDEX[:SUB]", help="hexadecimal, e.g. 6041 or 1018:1")
        if name == "write":
            p.add_argument(
                "value", metavar="VALUE", help="decimal or 0x-hex; text for str; bytes for hex"
            )
        p.add_argument(
            "--type",
            choices=tuple(TYPES),
            required=name == "write",
            help="how to encode/decode the value (read default: by length)",
        )
        p.add_argument("--timeout", type=float, default=DEFAULT_SDO_TIMEOUT_MS, metavar="MS")
    from armctl.can_monitor import add_monitor_parsers

    add_monitor_parsers(csub, flags)
    from armctl.can_check import add_check_parser

    add_check_parser(csub, flags)
    can.set_defaults(run=run_can)


def run_can(args: argparse.Namespace) -> int:
    # canopen logs every transfer, and each timeout it aborts; the tool reports those itself.
    logging.getLogger("canopen").setLevel(logging.CRITICAL)
    try:
        if args.can_command == "scan":
            return run_scan(args)
        if args.can_command == "sdo":
            return run_sdo(args)
        if args.can_command in ("monitor", "record"):
            from armctl.can_monitor import run_monitor, run_record

            return (run_monitor if args.can_command == "monitor" else run_record)(args)
        if args.can_command == "check":
            from armctl.can_check import run_check

            return run_check(args)
    except UsageError as exc:
        sub = f" {args.sdo_command}" if args.can_command == "sdo" else ""
        print(f"armctl can {args.can_command}{sub}: {exc}", file=sys.stderr)
        return 2
    return 2


def timeout_s(args, argument: str = "--timeout") -> float:
    if not 0 < args.timeout <= 60_000:
        raise UsageError(argument, f"expected 0 < MS <= 60000, got {args.timeout:g}")
    return args.timeout / 1000


def emit(args, data, human) -> None:
    """--json: one JSON document on stdout; otherwise the human form."""
    if args.json:
        print(json.dumps(data), flush=True)
    else:
        human(data)


def console():
    from rich.console import Console

    return Console(width=None if sys.stdout.isatty() else 120, highlight=False)


# ------------------------------------------------------------------ scan
def read_optional(master: Master, node_id: int, index: int, sub: int) -> bytes | None:
    """An object that a node may lack: None when it aborts or stays silent."""
    try:
        return master.upload(node_id, index, sub)
    except (canopen.SdoAbortedError, canopen.SdoCommunicationError):
        return None


def describe_node(master: Master, node_id: int, device_type: int | None) -> dict:
    """Identity (0x1018 sub 1..4, as many as sub 0 says) and the text objects that exist."""
    out: dict = {
        "node": node_id,
        "device_type": device_type,
        "device": device_type_text(device_type) if device_type is not None else "no 0x1000",
    }
    count = read_optional(master, node_id, 0x1018, 0)
    subs = min(count[0], 4) if count else 0
    for sub, field in enumerate(IDENTITY_FIELDS[:subs], start=1):
        data = read_optional(master, node_id, 0x1018, sub)
        out[field] = int.from_bytes(data[:4], "little") if data else None
    for index, field in TEXT_OBJECTS:
        data = read_optional(master, node_id, index, 0)
        if data is not None:
            out[field] = decode_value(data, "str")
    return out


def run_scan(args) -> int:
    nodes = parse_nodes(args.nodes)
    window_s = timeout_s(args)
    where = bus_args(args)
    started = time.monotonic()
    with Master(open_bus(where), window_s) as master:
        found, heartbeats = probe(master, nodes, window_s)
        result = [describe_node(master, nid, dtype) for nid, dtype in found.items()]
    for entry in result:
        if entry["node"] in heartbeats:
            entry["nmt_state"] = nmt_state_name(heartbeats[entry["node"]])
    report = {
        "bus": vars(where),
        "probed": len(nodes),
        "nodes": result,
        "scan_s": round(time.monotonic() - started, 3),
    }
    emit(args, report, _print_scan)
    return 0 if result else 1


def _hex(value) -> str:
    return "-" if value is None else f"0x{value:X}"


def _print_scan(report: dict) -> None:
    from rich.table import Table

    out = console()
    bus = report["bus"]
    if not report["nodes"]:
        out.print(
            f"no node answered on {bus['interface']}/{bus['channel']} ({report['probed']} probed"
            f" in {report['scan_s']:.2f} s): check wiring, termination (120 ohm at both ends),"
            " bit rate, power"
        )
        return
    table = Table(
        title=f"{len(report['nodes'])} node(s) on {bus['interface']}/{bus['channel']}, "
        f"{report['scan_s']:.2f} s"
    )
    for col in ("node", "device", "vendor", "product", "revision", "serial", "name", "NMT"):
        table.add_column(col, no_wrap=True)
    for n in report["nodes"]:
        table.add_row(
            str(n["node"]),
            n["device"],
            _hex(n.get("vendor_id")),
            _hex(n.get("product_code")),
            _hex(n.get("revision")),
            _hex(n.get("serial")),
            n.get("name", "-"),
            n.get("nmt_state", "no heartbeat"),
        )
    out.print(table)


# ------------------------------------------------------------------ sdo read / write
def run_sdo(args) -> int:
    node_id = parse_node(args.node)
    index, sub = parse_address(args.address)
    data = encode_value(args.value, args.type) if args.sdo_command == "write" else None
    sdo_timeout = timeout_s(args)
    where = f"node {node_id} 0x{index:04X}:{sub:02X}"
    back = None
    with Master(open_bus(bus_args(args)), sdo_timeout) as master:
        try:
            if data is not None:
                master.download(node_id, index, sub, data)
                back = read_optional(master, node_id, index, sub)  # drives may clamp or ignore
            else:
                data = master.upload(node_id, index, sub)
        except canopen.SdoAbortedError as exc:
            print(
                f"armctl can sdo {args.sdo_command}: {where}: the drive refused: {exc}",
                file=sys.stderr,
            )
            return 1
        except canopen.SdoCommunicationError as exc:
            print(
                f"armctl can sdo {args.sdo_command}: {where}: no valid answer within "
                f"{args.timeout:g} ms ({exc})",
                file=sys.stderr,
            )
            return 1
    try:
        value = decode_value(data, args.type)
    except ValueError as exc:
        print(f"armctl can sdo read: {where}: {exc}", file=sys.stderr)
        return 1
    report = {
        "node": node_id,
        "index": index,
        "subindex": sub,
        "type": args.type,
        "value": value,
        "raw": data.hex(),
        "written": args.sdo_command == "write",
    }
    if back is not None:
        report["reads_back"] = back.hex()
    emit(args, report, lambda r: _print_sdo(where, r, value, data, back))
    return 0


def _print_sdo(where: str, report: dict, value, data: bytes, back: bytes | None) -> None:
    line = f"{where} {'<-' if report['written'] else '='} {show_value(value, data)}"
    line += f"  [{data.hex(' ')}]" if isinstance(value, int) else ""
    if back is not None and back != data:
        line += f"; reads back [{back.hex(' ')}]: the drive changed it"
    print(line)
