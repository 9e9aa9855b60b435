"""`arm/sim/contact`: the twin's contacts as the contract's message, and which of them to publish.

One message per pair of bodies in contact (CONTRACT.md: `{"stamp_ns", "bodies": [2 str],
"position": [3], "force": N, "depth": m}`): MuJoCo gives several contact points for one pair
(a box on a box has four), which are summed into one: the total normal force, the points'
centre weighted by their forces, the deepest penetration. A pair is published when it starts
touching and again every `repeat_s` while it lasts, in the twin's own time. Pure: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

from common.errors import MessageError
from common.fields import integer, number, text_list, vector
from common.message_base import Message, spec

#: A body name of the twin (an arm body, or a world geom such as obstacle_<id>) at most this long.
MAX_BODY_NAME = 128
#: A pair still in contact is published again this often (s of the twin's time).
REPEAT_S = 0.1


@dataclass(frozen=True)
class ContactMessage(Message):
    """One pair of bodies in contact: `bodies` sorted, `position` in frame A (m), `force` the
    total normal force (N), `depth` the deepest penetration (m)."""

    stamp_ns: int = spec(integer(0))
    bodies: tuple[str, ...] = spec(text_list(2))
    position: tuple[float, ...] = spec(vector(3))
    force: float = spec(number(0.0))
    depth: float = spec(number(0.0))

    def validate(self) -> None:
        for i, name in enumerate(self.bodies):
            if not name or len(name) > MAX_BODY_NAME:
                raise MessageError(
                    f"bodies[{i}]", f"expected a body name of 1-{MAX_BODY_NAME} characters"
                )
        if self.bodies[0] == self.bodies[1]:
            raise MessageError("bodies", f"a body is not in contact with itself: {self.bodies[0]}")

    def names(self, body: str) -> bool:
        return body in self.bodies


def merge_contacts(contacts, stamp_ns: int) -> list[ContactMessage]:
    """The twin's contact points (hybrid_arm.model.twin.Contact) as one message per pair."""
    pairs: dict[tuple[str, str], list] = {}
    for c in contacts:
        a, b = c.bodies
        pairs.setdefault((a, b) if a <= b else (b, a), []).append(c)
    out = []
    for pair, points in sorted(pairs.items()):
        force = sum(max(p.force_n, 0.0) for p in points)
        weights = [max(p.force_n, 0.0) for p in points] if force > 0 else [1.0] * len(points)
        total = sum(weights)
        centre = [
            sum(w * p.position_m[k] for w, p in zip(weights, points)) / total for k in range(3)
        ]
        out.append(
            ContactMessage(
                stamp_ns=stamp_ns,
                bodies=pair,
                position=tuple(centre),
                force=force,
                depth=max(p.depth_m for p in points),
            )
        )
    return out


class ContactReporter:
    """Which pairs to publish now: a pair that starts touching at once, one that lasts every
    `repeat_s` of the twin's time; a pair that lets go and touches again is new again."""

    def __init__(self, repeat_s: float = REPEAT_S):
        self.repeat_s = repeat_s
        self._last_sent: dict[tuple[str, ...], float] = {}
        self.published = 0

    def due(self, messages: list[ContactMessage], time_s: float) -> list[ContactMessage]:
        touching = {m.bodies for m in messages}
        self._last_sent = {p: t for p, t in self._last_sent.items() if p in touching}
        out = []
        for m in messages:
            sent = self._last_sent.get(m.bodies)
            if sent is None or time_s - sent >= self.repeat_s - 1e-9:
                self._last_sent[m.bodies] = time_s
                out.append(m)
        self.published += len(out)
        return out
