"""The twin's contacts on Zenoh: `arm/sim/contact` (CONTRACT.md), one message per pair of
bodies in contact, when it starts touching and every 0.1 s of the twin's time while it lasts
(hybrid_arm.model.contact). Published from the drives' SYNC handler that steps the twin."""

from __future__ import annotations

import logging

from common.keys import Keys
from common.messages import ENCODING, now_ns
from hybrid_arm.model.contact import ContactReporter, merge_contacts

log = logging.getLogger("motor_bridge.sim")
CONTACT_KEY = "contact"  # arm/sim/contact


class ContactPublisher:
    """Publishes a `SharedTwin`'s contacts; `undeclare()` stops it (a Zenoh entity's close)."""

    def __init__(self, session, keys: Keys, shared):
        self.shared = shared
        self.reporter = ContactReporter()
        self.publisher = session.declare_publisher(keys.sim(CONTACT_KEY), encoding=ENCODING)
        shared.on_contacts = self.on_contacts

    def on_contacts(self, contacts, time_s: float) -> None:
        for message in self.reporter.due(merge_contacts(contacts, now_ns()), time_s):
            log.debug("contact %s at %.3f s", " / ".join(message.bodies), time_s)
            self.publisher.put(message.to_bytes())

    def undeclare(self) -> None:
        self.shared.on_contacts = None
        self.publisher.undeclare()


def declare_contact_publisher(session, keys: Keys, shared) -> ContactPublisher:
    return ContactPublisher(session, keys, shared)
