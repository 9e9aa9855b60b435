"""python -m services.world --connect tcp/127.0.0.1:7447 [--world FILE.toml]"""

from common.service import main
from services.world.service import NAME, WorldService, add_arguments

if __name__ == "__main__":
    main(
        NAME,
        "The obstacles: queryable arm/world, publication arm/world/state",
        WorldService.build,
        add_arguments,
    )
