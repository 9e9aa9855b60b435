"""The one command-line helper the examples share: where the router is."""

import argparse


def parse(description: str, *extra: tuple[str, dict]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument(
        "--connect", default="tcp/127.0.0.1:7447", metavar="ENDPOINT", help="the stack's router"
    )
    parser.add_argument("--root", default="arm", help="the arm's key root")
    for flag, options in extra:
        parser.add_argument(flag, **options)
    return parser.parse_args()
