"""python -m services.supervisor --connect tcp/127.0.0.1:7447"""

from common.service import main
from services.supervisor.service import NAME, Supervisor, add_arguments

if __name__ == "__main__":
    main(
        NAME,
        "The mode state machine: arm/mode, arm/mode/request, faults and liveliness",
        Supervisor.build,
        add_arguments,
    )
