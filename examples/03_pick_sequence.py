"""A pick: approach above the fruit, straight down, hold, retreat; the joints streamed to a CSV.

python examples/03_pick_sequence.py --connect tcp/127.0.0.1:7447 --csv pick.csv
"""

import csv
import threading

import numpy as np
from _connect import parse

from hybrid_arm.client import Arm

FRUIT = [0.45, 0.20, 0.35]
ABOVE = [FRUIT[0], FRUIT[1], FRUIT[2] + 0.05]


def record(stream, path: str, stop: threading.Event) -> None:
    with open(path, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["stamp_ns", "slider1", "slider2", "joint1", "joint2", "joint3", "joint4"])
        while not stop.is_set():
            try:
                state = stream.get(timeout=0.5)
            except (TimeoutError, StopIteration):
                continue
            out.writerow([state.stamp_ns, *state.position])


def main(connect: str, root: str, csv_path: str) -> None:
    with Arm.connect(connect, root=root) as arm:
        arm.enable()
        arm.home()
        park = arm.joints().position  # where homing left the arm
        stop = threading.Event()
        with arm.stream_joints(maxsize=10_000) as stream:
            writer = threading.Thread(target=record, args=(stream, csv_path, stop))
            writer.start()
            family = arm.ik(ABOVE, pitch=0.0).solutions  # along the rail, every 1 mm
            approach = family[
                np.argsort(family[:, 0])[len(family) // 2]
            ]  # mid-family: rail to spare
            arm.move_joint(approach, speed_scale=0.5)
            arm.move_linear(FRUIT, speed_scale=0.2)  # straight down, keeping the orientation
            print("at the fruit:", arm.tool().position.round(4))  # a gripper would close here
            arm.move_linear(ABOVE, speed_scale=0.2)  # retreat
            stop.set()
            writer.join()
            print(f"{stream.received} joint states, {stream.dropped} dropped, in {csv_path}")
        arm.move_joint(park, speed_scale=0.5)  # park, so the next run can home again
        arm.disable()


if __name__ == "__main__":
    args = parse(
        __doc__.splitlines()[0], ("--csv", {"default": "pick.csv", "help": "where the joints go"})
    )
    main(args.connect, args.root, args.csv)
