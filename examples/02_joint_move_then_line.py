"""Enable and home the arm, move to the paper's point A in joint space, then a straight line to B.

python examples/02_joint_move_then_line.py --connect tcp/127.0.0.1:7447
"""

from _connect import parse

from hybrid_arm.client import Arm

A, B = [0.30, 0.20, 0.40], [0.58, 0.20, 0.40]


def main(connect: str, root: str) -> None:
    with Arm.connect(connect, root=root) as arm:
        arm.enable()
        arm.home()
        park = arm.joints().position  # where homing left the arm
        start = arm.ik(A, pitch=0.0, seed=arm.joints().position).solutions[0]
        arm.move_joint(start, speed_scale=0.5)  # blocks until it ends
        goal = arm.move_linear(B, speed_scale=0.5)
        print(f"line A -> B: {goal.status.state}; tool at {arm.tool().position.round(4)}")
        arm.move_joint(park, speed_scale=0.5)  # park, so the next run can home again
        arm.disable()


if __name__ == "__main__":
    args = parse(__doc__.splitlines()[0])
    main(args.connect, args.root)
