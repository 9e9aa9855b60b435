"""Ask the stack for inverse kinematics from another host, and check one answer with FK.

python examples/01_ik_from_another_host.py --connect tcp/ROBOT-PC:7447
"""

import numpy as np
from _connect import parse

from hybrid_arm.client import Arm


def main(connect: str, root: str) -> None:
    with Arm.connect(connect, root=root) as arm:
        fruit = [0.30, 0.20, 0.40]  # m, frame A
        result = arm.ik(fruit, pitch=0.0, max_solutions=5)
        print(f"{len(result.solutions)} solutions for {fruit} (pitch 0)")
        best = result.solutions[0]
        pose = arm.fk(best)
        print("best:", np.round(best, 4), "reaches", np.round(pose.position, 6))


if __name__ == "__main__":
    args = parse(__doc__.splitlines()[0])
    main(args.connect, args.root)
