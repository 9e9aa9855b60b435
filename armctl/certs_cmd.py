"""`armctl certs`: a CA and certificates for a lab setup (a stub: being built)."""
from __future__ import annotations

import argparse


def add_certs_parser(sub) -> None:
    sub.add_parser("certs", help="make a CA and TLS certificates for the router and clients (lab setups)")


def run_certs(args: argparse.Namespace) -> int:
    raise NotImplementedError
