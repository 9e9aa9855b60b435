"""python -m services.kinematics --connect tcp/127.0.0.1:7447"""

from common.service import main
from services.kinematics.service import NAME, KinematicsService, add_arguments

if __name__ == "__main__":
    main(
        NAME,
        "FK/IK queryables arm/ik and arm/fk; publishes arm/state/tool",
        KinematicsService,
        add_arguments,
    )
