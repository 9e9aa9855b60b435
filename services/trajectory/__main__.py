"""python -m services.trajectory --connect tcp/127.0.0.1:7447"""
import sys

from common.service import run_service, service_parser
from services.trajectory.service import NAME, add_arguments, start


def main(args) -> int:
    return run_service(NAME, args, start)


if __name__ == "__main__":
    parser = service_parser(NAME, "Jerk-limited goals (ruckig) and teleop: setpoints on arm/cmd/joints")
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
