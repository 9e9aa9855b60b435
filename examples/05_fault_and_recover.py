"""React to a fault and recover: a simulated drive error (only with `armctl up --sim`), the
supervisor's FAULT, then reset, enable and home again.

    python examples/05_fault_and_recover.py --connect tcp/127.0.0.1:7447
"""

from _connect import parse

from hybrid_arm.client import Arm


def main(connect: str, root: str) -> None:
    with Arm.connect(connect, root=root) as arm:
        arm.enable()
        with arm.faults() as faults:
            # 0x2310 is "continuous over-current" in the simulator.
            arm.sim("emcy", axis="joint3", code=0x2310)
            fault = next(f for f in faults if f.severity in ("error", "fatal"))
        print(f"fault from {fault.source}: {fault.code}: {fault.message}")
        print("mode:", arm.wait_mode(lambda m: m.mode == "FAULT", timeout_s=5.0).mode)
        arm.reset()
        arm.enable()
        arm.home()
        print("recovered:", arm.mode.mode)
        arm.disable()


if __name__ == "__main__":
    args = parse(__doc__.splitlines()[0])
    main(args.connect, args.root)
