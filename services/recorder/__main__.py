"""python -m services.recorder --connect tcp/127.0.0.1:7447 --out logs"""
import sys

from common.service import run_service, service_parser
from services.recorder.service import NAME, add_arguments, start


def main(args) -> int:
    return run_service(NAME, args, start)


if __name__ == "__main__":
    parser = service_parser(NAME, "Records everything under the root (and liveliness) to MCAP")
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
