"""python -m services.motor_bridge --connect tcp/127.0.0.1:7447 [--sim]"""
import sys

from common.service import run_service, service_parser
from services.motor_bridge.service import NAME, add_arguments, start


def main(args) -> int:
    return run_service(NAME, args, start)


if __name__ == "__main__":
    parser = service_parser(NAME, "CiA 402 drives over CANopen: the control loop, arm/state/joints, arm/cmd/**")
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
