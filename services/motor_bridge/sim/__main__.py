"""Run the six simulated drives on a python-can bus until SIGINT/SIGTERM.

python -m services.motor_bridge.sim --interface virtual --channel arm-bus
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading

from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.sim.drives import SimDrives

log = logging.getLogger("motor_bridge.sim")


def run(args: argparse.Namespace) -> None:
    config = load_bridge_config(args.bridge_config)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    watchdog = args.sync_watchdog_ms / 1000 if args.sync_watchdog_ms else None
    with SimDrives(
        config,
        interface=args.interface,
        channel=args.channel,
        bitrate=args.bitrate,
        realtime=True,
        sync_watchdog_s=watchdog,
        bridge_config_path=args.bridge_config,
    ) as drives:
        log.info(
            "drives %s up", ", ".join(f"{d.name}={d.node_id} ({d.variant.name})" for d in drives)
        )
        stop.wait()
    log.info("simulated drives stopped")


def main() -> None:
    parser = argparse.ArgumentParser(
        prog="python -m services.motor_bridge.sim", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--interface", help="python-can interface (default: bridge.toml bus.interface)"
    )
    parser.add_argument("--channel", help="python-can channel (default: bridge.toml bus.channel)")
    parser.add_argument("--bitrate", type=int, help="bit/s (default: bridge.toml bus.bitrate)")
    parser.add_argument(
        "--bridge-config",
        help="TOML overlaid on the packaged bridge.toml "
        "([sim.axes.AXIS.drive] selects a drive variation per axis)",
    )
    parser.add_argument(
        "--sync-watchdog-ms",
        type=float,
        default=0.0,
        metavar="MS",
        help="no SYNC this long while OPERATIONAL and enabled: quick stop (the master "
        "is gone; the simulator's own watchdog, besides 0x1016/0x6007); 0: off (default)",
    )
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args()
    level = logging.getLevelName(args.log_level.upper())
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    logging.getLogger("canopen").setLevel(max(level, logging.WARNING))  # it logs every SDO at INFO
    run(args)


if __name__ == "__main__":
    main()
