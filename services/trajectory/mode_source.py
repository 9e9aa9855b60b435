"""arm/mode only from the supervisor's session (issue 19.14), without relying on the ACL.

Who the supervisor is: the session whose `arm/info` reply says `"service": "supervisor"`
(every service answers arm/info; the reply names the replier's session, `Reply.replier_id`).
Asked at start, whenever the supervisor's liveliness token appears, and when a mode sample
comes from another session (at most once a second). Two sessions claiming to be the
supervisor is ambiguous: no mode is taken from anyone (goals and jogs are then not_ready, the
safe side).

Which sample is the supervisor's: its zenoh source info (`Sample.source_info`, the publishing
session's id), which the supervisor attaches to its arm/mode puts. A sample from any other
session is dropped and counted. A supervisor that attaches none cannot be told from anyone
else: such samples are taken (a warning, once) until the first signed one arrives, unsigned
ones are dropped from then on. Source info is asserted by the sender: this stops a mistaken
or misconfigured publisher, not a host that forges it (that is the ACL's job,
docs/deployment.md).
"""

from __future__ import annotations

import logging
import threading

import zenoh

from common.errors import MessageError
from common.keys import Keys
from common.messages import ModeState, ServiceInfo

log = logging.getLogger("trajectory")
PROBE_TIMEOUT_S = 2.0  # replies are taken as they come: only a silent service costs this
PROBE_MIN_INTERVAL_S = 1.0  # after finding the supervisor, at most one probe a second
RETRY_INTERVAL_S = 0.25  # while it is not found (a loaded machine's reply came late)
SUPERVISOR = "supervisor"  # its service name in arm/info


def sample_zid(sample: zenoh.Sample) -> str | None:
    info = sample.source_info
    return None if info is None else str(info.source_id.zid)


class ModeSource:
    def __init__(self, session: zenoh.Session, keys: Keys, check: bool = True):
        self.session, self.keys, self.check = session, keys, check
        self.supervisor_zid: str | None = None
        self.signed = False  # the supervisor's arm/mode has carried source info
        self.ambiguous = False  # more than one session answers arm/mode/request
        self._warned_unsigned = False
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, name="trajectory-mode-source", daemon=True
        )
        self._alive = (
            session.liveliness().declare_subscriber(
                keys.alive("supervisor"), self._on_alive, history=True
            )
            if check
            else None
        )

    def subscription(self, handle):
        """(message type, handler, accept) for TrajectoryService.subscriber."""
        return ModeState, handle, self.accept

    def accept(self, sample: zenoh.Sample) -> str | None:
        """None to take the sample, else why it is dropped."""
        if not self.check:
            return None
        zid, supervisor = sample_zid(sample), self.supervisor_zid
        if self.ambiguous:
            return "more than one session says it is the supervisor: no mode is taken"
        if zid is None:
            if self.signed:
                return "no source info (the supervisor's arm/mode carries it)"
            if not self._warned_unsigned:
                self._warned_unsigned = True
                log.warning(
                    "arm/mode carries no source info: the supervisor's cannot be told from anyone's"
                )
            return None
        if zid != supervisor:
            self._wake.set()  # maybe a new supervisor: ask again
            return f"from session {zid}, not the supervisor's ({supervisor or 'unknown'})"
        self.signed = True
        return None

    def _on_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._wake.set()

    def on_ready(self) -> None:
        if self.check:
            self._wake.set()
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2 * PROBE_TIMEOUT_S)
        if self._alive is not None:
            self._alive.undeclare()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait()
            if self._stop.is_set():
                return
            self._wake.clear()
            found = self.probe()
            self._stop.wait(PROBE_MIN_INTERVAL_S if found else RETRY_INTERVAL_S)

    def probe(self) -> str | None:
        """Ask arm/info who the supervisor is; sets (and returns) its session's id."""
        repliers = set()
        try:
            for reply in self.session.get(
                self.keys.info,
                target=zenoh.QueryTarget.ALL,
                timeout=PROBE_TIMEOUT_S,
                consolidation=zenoh.ConsolidationMode.NONE,
            ):
                if reply.ok is None or reply.replier_id is None:
                    continue
                try:
                    info = ServiceInfo.from_bytes(reply.ok.payload.to_bytes())
                except MessageError:
                    continue
                if info.service == SUPERVISOR:
                    repliers.add(str(reply.replier_id.zid))
        except zenoh.ZError as exc:
            log.warning("could not ask who the supervisor is: %s", exc)
            return self.supervisor_zid
        found = next(iter(repliers)) if len(repliers) == 1 else None
        if len(repliers) > 1:
            log.warning(
                "%d sessions say they are the supervisor on %s (%s): arm/mode is taken from none "
                "of them",
                len(repliers),
                self.keys.info,
                ", ".join(sorted(repliers)),
            )
        if found != self.supervisor_zid:
            log.info("the supervisor's session: %s", found or "none")
        self.supervisor_zid, self.ambiguous = found, len(repliers) > 1
        return found
