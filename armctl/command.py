"""What every armctl command module shares: the error that ends a command with an exit code,
and `lazy`, so that building the parser (every `armctl ...`, `--help` and the containers'
health checks among them) imports no command's body."""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable

from common.errors import ArmError

Run = Callable[[argparse.Namespace], int]


class CommandError(ArmError):
    """A command's end with one line on stderr (`armctl: MESSAGE`) and `exit_code`: 2 for bad
    input or nothing to talk to, 1 for a request the stack refused."""

    def __init__(self, message: str, exit_code: int = 2):
        super().__init__(message)
        self.exit_code = exit_code


def lazy(module: str, function: str) -> Run:
    """A `run` that imports `module` only when the command runs, then calls its `function`."""

    def run(args: argparse.Namespace) -> int:
        return getattr(importlib.import_module(module), function)(args)

    run.__qualname__ = f"lazy({module}.{function})"
    return run
