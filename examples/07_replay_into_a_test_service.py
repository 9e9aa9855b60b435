r"""Replay a recorded log into a test service: the log's joint states go out under another root
(`replay/arm`, so nothing of the live arm hears them) and a small "service" here measures the
carriages' peak speed from them, as it would from the live arm.

    python examples/07_replay_into_a_test_service.py --connect tcp/127.0.0.1:7447 \
        --log tests/data/session.mcap
"""

import subprocess
import sys

import numpy as np
from _connect import parse

from hybrid_arm.client import Arm


def main(connect: str, log: str) -> None:
    with Arm.connect(connect, root="replay/arm", check_version=False) as replayed:
        with replayed.stream_joints(maxsize=100_000) as stream:
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "armctl",
                    "replay",
                    log,
                    "--rate",
                    "max",
                    "-q",
                    "--topics",
                    "arm/state/joints",
                    "--remap",
                    "arm=replay/arm",
                    "--connect",
                    connect,
                ],
                check=True,
            )
            speeds = []
            while True:
                try:
                    speeds.append(np.abs(stream.get(timeout=1.0).velocity[:2]).max())
                except TimeoutError:
                    break  # the replay is over
        print(
            f"{len(speeds)} joint states replayed; peak carriage speed "
            f"{max(speeds, default=0):.3f} m/s"
        )


if __name__ == "__main__":
    args = parse(__doc__.splitlines()[0], ("--log", {"default": "tests/data/session.mcap"}))
    main(args.connect, args.log)
