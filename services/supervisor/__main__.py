"""python -m services.supervisor --connect tcp/127.0.0.1:7447"""
import sys

from common.service import run_service, service_parser
from services.supervisor.service import NAME, add_arguments, start


def main(args) -> int:
    return run_service(NAME, args, start)


if __name__ == "__main__":
    parser = service_parser(NAME, "The mode state machine: arm/mode, arm/mode/request, faults and liveliness")
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
