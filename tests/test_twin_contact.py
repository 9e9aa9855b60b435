"""arm/sim/contact's message and which contacts are published (issue 15 item 4), pure: one
message per pair of bodies, validated like the contract's other messages, a pair published when
it starts touching and every REPEAT_S while it lasts."""

from __future__ import annotations

import pytest

from common.errors import MessageError
from hybrid_arm.model.contact import REPEAT_S, ContactMessage, ContactReporter, merge_contacts
from hybrid_arm.model.twin import Contact


def _point(a, b, x, force, depth=0.001):
    return Contact((a, b), (x, 0.2, 0.3), force, depth)


def test_a_contact_message_round_trips_in_the_contracts_form():
    m = ContactMessage(
        stamp_ns=5, bodies=["obstacle_table", "payload"], position=[0.8, 0.2, 0.3], force=12.5,
        depth=0.002,
    )  # fmt: skip
    raw = m.to_bytes()
    assert ContactMessage.from_bytes(raw) == m
    assert set(m.to_dict()) == {"stamp_ns", "bodies", "position", "force", "depth"}
    assert m.names("payload") and not m.names("link2")


@pytest.mark.parametrize(
    "change, field",
    [
        ({"bodies": ["payload"]}, "bodies"),
        ({"bodies": ["payload", 3]}, "bodies[1]"),
        ({"bodies": ["payload", ""]}, "bodies[1]"),
        ({"bodies": ["link2", "link2"]}, "bodies"),
        ({"position": [0.0, 1.0]}, "position"),
        ({"position": [0.0, float("nan"), 1.0]}, "position[1]"),
        ({"force": -1.0}, "force"),
        ({"depth": float("inf")}, "depth"),
        ({"stamp_ns": -1}, "stamp_ns"),
    ],
)
def test_a_bad_contact_message_names_the_field(change, field):
    good = {"stamp_ns": 1, "bodies": ["a", "b"], "position": [0, 0, 0], "force": 1, "depth": 0}
    with pytest.raises(MessageError) as err:
        ContactMessage.from_dict({**good, **change})
    assert err.value.field == field


def test_the_points_of_one_pair_are_one_message():
    points = [
        _point("payload", "obstacle_table", 0.80, 30.0, 0.001),
        _point("obstacle_table", "payload", 0.90, 10.0, 0.003),  # the same pair, either order
        _point("carriage1", "end_stop_home", 0.0, 5.0),
    ]
    messages = merge_contacts(points, stamp_ns=7)
    assert [m.bodies for m in messages] == [
        ("carriage1", "end_stop_home"),
        ("obstacle_table", "payload"),
    ]
    table = messages[1]
    assert table.force == pytest.approx(40.0) and table.depth == pytest.approx(0.003)
    assert table.position[0] == pytest.approx((0.80 * 30 + 0.90 * 10) / 40)  # force-weighted
    assert all(m.stamp_ns == 7 for m in messages)


def test_a_pair_is_published_when_it_starts_touching_and_while_it_lasts():
    reporter = ContactReporter()
    touching = merge_contacts([_point("payload", "obstacle_table", 0.8, 3.0)], 1)
    sent = [reporter.due(touching, k * 0.002) for k in range(200)]  # 0.4 s of 2 ms cycles
    times = [k * 0.002 for k, out in enumerate(sent) if out]
    assert times[0] == 0.0 and len(times) == round(0.4 / REPEAT_S)
    assert reporter.due([], 0.402) == []  # let go ...
    assert reporter.due(touching, 0.404) == touching  # ... and touching again: new again
    assert reporter.published == len(times) + 1
