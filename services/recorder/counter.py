"""Counting what arrives, per channel, and the gaps in the contract's `seq` and `cycle`. Pure.

A counter that goes backwards is a restarted publisher (its count starts again), not a loss.
"""
from __future__ import annotations

from dataclasses import dataclass, field

#: The fields that count up by one per message, by key suffix under the root.
SEQUENCE_FIELD = {"state/joints": "cycle", "cmd/joints": "seq"}


@dataclass
class ChannelCount:
    received: int = 0
    dropped: int = 0          # missing sequence numbers
    restarts: int = 0
    last: int | None = None


@dataclass
class MessageCounter:
    channels: dict[str, ChannelCount] = field(default_factory=dict)

    def observe(self, topic: str, sequence: int | None = None) -> int:
        """Count one message; returns how many were missing just before it."""
        ch = self.channels.setdefault(topic, ChannelCount())
        ch.received += 1
        missing = 0
        if sequence is not None:
            if ch.last is not None and sequence > ch.last:
                missing = sequence - ch.last - 1
            elif ch.last is not None:
                ch.restarts += 1
            ch.last = sequence
        ch.dropped += missing
        return missing

    @property
    def received(self) -> int:
        return sum(c.received for c in self.channels.values())

    @property
    def dropped(self) -> int:
        return sum(c.dropped for c in self.channels.values())
