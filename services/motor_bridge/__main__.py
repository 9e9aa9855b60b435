"""python -m services.motor_bridge --connect tcp/127.0.0.1:7447 [--sim]"""

from common.service import Parts, main
from services.motor_bridge.service import NAME, add_arguments, start

if __name__ == "__main__":
    main(
        NAME,
        "CiA 402 drives over CANopen: the control loop, arm/state/joints, arm/cmd/**",
        Parts.maker(start),
        add_arguments,
    )
