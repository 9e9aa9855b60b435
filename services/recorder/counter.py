"""Counting what arrives, per channel, and the gaps in the contract's `seq` and `cycle`. Pure.

A counter that goes backwards is a restarted publisher (its count starts again), not a loss.
A forward gap larger than its publisher could have sent since the previous message (at most
`MAX_RATE_HZ` over the time between them, plus `SLACK_S`) is a jump (a publisher restarted
with another count, or a bad counter), not losses: a jump to 2^32 is not four billion
missing messages.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: The fields that count up by one per message, by key suffix under the root.
SEQUENCE_FIELD = {"state/joints": "cycle", "cmd/joints": "seq"}
#: No publisher of a counted key sends faster than this (the bridge and the trajectory: 500 Hz).
MAX_RATE_HZ = 2000.0
SLACK_S = 1.0


@dataclass
class ChannelCount:
    received: int = 0
    dropped: int = 0  # missing sequence numbers
    restarts: int = 0  # the counter went backwards (or repeated)
    jumps: int = 0  # the counter leapt further than its publisher could have sent
    last: int | None = None
    last_ns: int | None = None


def plausible_missing(elapsed_ns: int) -> float:
    """How many messages a publisher could have sent, and we lost, in `elapsed_ns`."""
    return (max(elapsed_ns, 0) / 1e9 + SLACK_S) * MAX_RATE_HZ


@dataclass
class MessageCounter:
    channels: dict[str, ChannelCount] = field(default_factory=dict)

    def observe(
        self, topic: str, sequence: int | None = None, received_ns: int | None = None
    ) -> int:
        """Count one message received at `received_ns`; how many were missing just before it."""
        ch = self.channels.setdefault(topic, ChannelCount())
        ch.received += 1
        missing = 0
        if sequence is not None:
            if ch.last is not None and sequence > ch.last:
                gap = sequence - ch.last - 1
                elapsed = (
                    0 if received_ns is None or ch.last_ns is None else received_ns - ch.last_ns
                )
                if gap <= plausible_missing(elapsed):
                    missing = gap
                else:
                    ch.jumps += 1
            elif ch.last is not None:
                ch.restarts += 1
            ch.last = sequence
            ch.last_ns = received_ns
        ch.dropped += missing
        return missing

    @property
    def received(self) -> int:
        return sum(c.received for c in self.channels.values())

    @property
    def dropped(self) -> int:
        return sum(c.dropped for c in self.channels.values())

    @property
    def jumps(self) -> int:
        """Restarts and jumps of every counter: what was not counted as losses."""
        return sum(c.restarts + c.jumps for c in self.channels.values())
