"""python -m bench.trajectory --case NAME [--json FILE]: one of benchmarks 6-9."""

from __future__ import annotations

import argparse
import sys

from bench._util import cli
from bench.trajectory.harness import CASES
from bench.trajectory.report import run


def main() -> None:
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--case", choices=CASES, required=True, help="which trajectory benchmark")
    known, sys.argv[1:] = pre.parse_known_args()
    cli(lambda: run(known.case), f"bench.trajectory --case {known.case}")


if __name__ == "__main__":
    main()
