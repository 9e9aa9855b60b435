"""The supervisor service's own events, beside the machine's (machine.py): what its Zenoh
callbacks and action threads post to its inbox (common/actor.py)."""

from __future__ import annotations

from dataclasses import dataclass

import zenoh

from common.messages import Fault
from services.supervisor.machine import Finished, ServiceSeen


@dataclass(frozen=True)
class RequestArrived:
    request: str
    query: zenoh.Query


@dataclass(frozen=True)
class ActionsDone:
    """A request's actions ended (posted by the thread that ran them); `query` is answered
    with the outcome unless it was answered already (home: HOMING at once)."""

    finished: Finished
    query: zenoh.Query | None


@dataclass(frozen=True)
class TokenChanged:
    """A required service's token came or went; `at_s` when it was seen (monotonic clock)."""

    seen: ServiceSeen
    at_s: float


@dataclass(frozen=True)
class LinkClosed:
    """The supervisor's own link to a router closed at `at_s` (monotonic clock)."""

    at_s: float


@dataclass(frozen=True)
class PublishFault:
    """A dropped_inputs warning from a callback: published by the owner."""

    fault: Fault
