"""python -m services.recorder --connect tcp/127.0.0.1:7447 --out logs"""
import sys

from common.service import run_service, service_parser
from services.recorder.service import NAME, WRITER_FAILED, add_arguments, start

EXIT_WRITER_FAILED = 1


def main(args) -> int:
    code = run_service(NAME, args, start)
    return code or (EXIT_WRITER_FAILED if WRITER_FAILED.is_set() else 0)


if __name__ == "__main__":
    parser = service_parser(NAME, "Records everything under the root (and liveliness) to MCAP")
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
