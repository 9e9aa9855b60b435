"""Keep the end point still in the world while the (simulated) base drives along the rail.

python examples/04_hold_pose_with_odometry.py --connect tcp/127.0.0.1:7447
"""

import threading
import time

import numpy as np
from _connect import parse

from hybrid_arm.client import Arm

BASE_SPEED = (
    -0.05
)  # m/s along the rail (backwards: the carriages move forwards, away from the rail end)
HOLD_S = 1.0


class SimulatedBase:
    """What a mobile base does: publish its odometry at 50 Hz, from its start on."""

    def __init__(self, arm: Arm):
        self.arm, self.speed, self.x = arm, 0.0, 0.0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        last = time.monotonic()
        while not self.stop.wait(0.02):  # the base's own 50 Hz clock
            now = time.monotonic()
            self.x += self.speed * (now - last)
            last = now
            self.arm.base_odom(self.x, self.speed)


def main(connect: str, root: str) -> None:
    with Arm.connect(connect, root=root) as arm:
        base = SimulatedBase(arm)
        arm.enable()
        arm.home()
        park = arm.joints().position  # where homing left the arm
        family = arm.ik([0.45, 0.20, 0.40], pitch=0.0).solutions  # along the rail, every 1 mm
        start = family[
            np.argsort(family[:, 0])[len(family) // 2]
        ]  # mid-family: rail to spare both ways
        arm.move_joint(start, speed_scale=0.5)
        goal = arm.hold_pose()
        base.speed = BASE_SPEED
        try:
            goal.wait(timeout=HOLD_S)  # a hold runs until cancelled
        except TimeoutError:
            goal.cancel()
        final = goal.wait(timeout=5.0)
        base.speed = 0.0
        moved = arm.joints().position[0] - start[0]
        print(
            f"hold: {final.state} {final.reason}; the carriages moved {moved * 1000:.1f} mm "
            "against the base"
        )
        arm.move_joint(park, speed_scale=0.5)  # park, so the next run can home again
        arm.disable()
        base.stop.set()


if __name__ == "__main__":
    args = parse(__doc__.splitlines()[0])
    main(args.connect, args.root)
