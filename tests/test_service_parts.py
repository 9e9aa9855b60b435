"""common.service.Parts: a service made by a start function that says what each piece is
(a Zenoh entity, a part with on_ready/close, a callback): parts start in order once the
service is ready, everything is undone last first, also after a start that failed half way.
Pure: stand-ins that record the calls (no session is opened)."""

from __future__ import annotations

import argparse

import pytest

from common.keys import Keys
from common.service import Parts, ServiceContext


class Entity:
    def __init__(self, name, calls):
        self.name, self.calls = name, calls

    def undeclare(self):
        self.calls.append(f"undeclare {self.name}")


class Piece:
    def __init__(self, name, calls):
        self.name, self.calls = name, calls

    def on_ready(self):
        self.calls.append(f"ready {self.name}")

    def close(self):
        self.calls.append(f"close {self.name}")


def context() -> ServiceContext:
    return ServiceContext("test", None, Keys("arm"), None, argparse.Namespace())


def test_parts_start_in_order_and_everything_is_undone_last_first():
    calls: list[str] = []

    def start(ctx, parts):
        parts.entity(Entity("publisher", calls))
        parts.on_close(lambda: calls.append("stop drives"))
        parts.part(Piece("loop", calls))
        parts.part(Piece("planner", calls))
        parts.entity(Entity("queryable", calls))

    service = Parts.maker(start)(context())
    service.declare(None, Keys("arm"))
    assert calls == []  # nothing starts before the runner says the service is ready
    service.on_ready()
    assert calls == ["ready loop", "ready planner"]
    service.close()
    assert calls[2:] == [
        "undeclare queryable",
        "close planner",
        "close loop",
        "stop drives",
        "undeclare publisher",
    ]


def test_a_start_that_fails_half_way_undoes_only_what_it_made():
    calls: list[str] = []

    def start(ctx, parts):
        parts.entity(Entity("publisher", calls))
        parts.part(Piece("loop", calls))
        raise RuntimeError("the CAN interface does not open")

    service = Parts(context(), start)
    with pytest.raises(RuntimeError, match="CAN interface"):
        service.declare(None, Keys("arm"))
    service.close()
    assert calls == ["close loop", "undeclare publisher"]
