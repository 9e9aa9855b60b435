"""python -m services.trajectory --connect tcp/127.0.0.1:7447"""

from common.service import Parts, main
from services.trajectory.service import NAME, add_arguments, start

if __name__ == "__main__":
    main(
        NAME,
        "Jerk-limited goals (ruckig) and teleop: setpoints on arm/cmd/joints",
        Parts.maker(start),
        add_arguments,
    )
