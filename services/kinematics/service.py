"""The kinematics service: queryables arm/ik and arm/fk, and arm/state/tool from arm/state/joints.

No work runs on Zenoh's threads, and none of them ever waits for the GIL (a callback that
holds its thread, or waits for the GIL behind a long request, stalls the session: a 3.7 s
request cost the service its lease). Queries come through FIFO channels and a dispatcher
thread puts each in one of two lanes, each
a bounded queue and a worker thread: the quick lane takes small payloads and requests whose
cost (`budget.py`, known before any work) is small, the bulk lane the rest, so a small request
is not stuck behind a maximal one. A full lane answers `busy` at once. arm/state/tool is
published by a child process (tool.py), so the 500 Hz joint states never reach this one.
"""

from __future__ import annotations

import gc
import logging
import queue
import threading
from collections.abc import Callable
from contextlib import ExitStack

import zenoh

from common.errors import MessageError
from common.service import ServiceContext, answer, reply_error
from services.kinematics.budget import RequestCaps
from services.kinematics.handlers import KinematicsHandlers
from services.kinematics.tool import TOOL_RATE_HZ, ToolProcess, child_argv

log = logging.getLogger("kinematics")
NAME = "kinematics"

QUICK_PAYLOAD_BYTES = 4096  # a request this small is costed in the quick lane
QUICK_QUEUE, BULK_QUEUE = 64, 4  # queries waiting per lane; more are answered busy
DISPATCH_QUEUE = 256  # queries Zenoh holds for a dispatcher (routing them takes microseconds)
STOP_TIMEOUT_S = 5.0


def add_arguments(parser) -> None:
    caps = RequestCaps()
    parser.add_argument(
        "--tool-rate",
        type=float,
        default=TOOL_RATE_HZ,
        metavar="HZ",
        help=f"most arm/state/tool per second (default {TOOL_RATE_HZ:g}; 0: every joint state)",
    )
    parser.add_argument(
        "--max-candidates",
        type=int,
        default=caps.max_candidates,
        metavar="N",
        help=f"IK candidates per arm/ik request (default {caps.max_candidates:,}); more: too_large",
    )
    parser.add_argument(
        "--max-solutions",
        type=int,
        default=caps.max_solutions,
        metavar="N",
        help=f"solutions per arm/ik reply (default {caps.max_solutions:,}); more: too_large",
    )


class _Lane:
    """A bounded queue of work and the thread that does it, in order."""

    def __init__(self, name: str, capacity: int, work: Callable):
        self.name, self.work = name, work
        self.queue: queue.Queue = queue.Queue(capacity)
        self.thread = threading.Thread(target=self._run, name=f"kinematics-{name}", daemon=True)
        self.thread.start()

    def offer(self, item) -> bool:
        try:
            self.queue.put_nowait(item)
            return True
        except queue.Full:
            return False

    def _run(self) -> None:
        while (item := self.queue.get()) is not None:
            try:
                self.work(item)
            except Exception:  # answer() never raises; this is a bug, not a reason to stop
                log.exception("%s lane", self.name)

    def stop(self) -> None:
        try:
            self.queue.put(None, timeout=STOP_TIMEOUT_S)
        except queue.Full:
            pass
        self.thread.join(STOP_TIMEOUT_S)


def _busy(query: zenoh.Query, lane: str) -> None:
    reply_error(query, "busy", f"the {lane} lane is full; try again")
    query.drop()


def _finish(query: zenoh.Query, handle: Callable[[bytes], bytes]) -> None:
    # Replies keep Zenoh's default congestion control (drop). With BLOCK, a 24 MB reply on a
    # congested link waited past Zenoh's 5 s block limit, which closes the transport: the
    # service lost its session (and the supervisor would fault the arm) instead of one reply.
    answer(query, handle)
    query.drop()  # the final reply goes now, not when the object is collected


class _Queries:
    """arm/ik and arm/fk through the two lanes. Each queryable hands its queries to a FIFO
    channel (Zenoh's threads never wait for the GIL, which a worker may hold through a long
    numpy or msgpack call: a Python callback there stalled the session's keep-alives), and a
    dispatcher thread puts them in a lane."""

    def __init__(self, handlers: KinematicsHandlers):
        self.handlers = handlers
        self.bulk = _Lane("bulk", BULK_QUEUE, self._bulk)
        self.quick = _Lane("quick", QUICK_QUEUE, self._quick)
        self._dispatchers: list[threading.Thread] = []

    def declare(self, session: zenoh.Session, key: str, kind: str) -> zenoh.Queryable:
        queryable = session.declare_queryable(key, zenoh.handlers.FifoChannel(DISPATCH_QUEUE))
        thread = threading.Thread(
            target=self._dispatch, args=(queryable, kind), name=f"kinematics-{kind}", daemon=True
        )
        self._dispatchers.append(thread)
        return queryable

    def on_ready(self) -> None:
        for thread in self._dispatchers:
            thread.start()

    def _dispatch(self, queryable: zenoh.Queryable, kind: str) -> None:
        while True:
            try:
                query = queryable.recv()  # waits without the GIL
            except zenoh.ZError:  # the session closed: the service is stopping
                return
            size = len(query.payload) if query.payload is not None else 0
            lane = self.quick if size <= QUICK_PAYLOAD_BYTES else self.bulk
            job = None
            if kind == "ik" and lane is self.quick and self.quick.queue.empty():
                job = self._parsed(query)
                if job is not None and job.reply is not None:
                    _finish(query, lambda _, reply=job.reply: reply)
                    continue
            if not lane.offer((kind, query, job)):
                _busy(query, lane.name)

    def _parsed(self, query: zenoh.Query):
        """A small arm/ik parsed and costed on the dispatcher while the quick lane has nothing
        waiting; one full pose is solved while parsing (~0.1 ms) and answered here, a thread
        hop less than through a lane (in the loaded stack, a hop cost 1.3 ms at the median).
        None when it is bad (the lane answers, naming the field)."""
        try:
            return self.handlers.ik_job(
                query.payload.to_bytes() if query.payload is not None else b""
            )
        except MessageError:
            return None

    def _quick(self, item) -> None:
        kind, query, job = item
        if kind == "ik":
            if job is None:
                job = self._parsed(query)
            if (
                job is not None
                and job.reply is None
                and job.cost.candidates > self.handlers.caps.quick_candidates
            ):
                if not self.bulk.offer((kind, query, job)):
                    _busy(query, "bulk")
                return
            if job is not None:
                return _finish(query, lambda _: self.handlers.run(job))
        self._bulk(item)

    def _bulk(self, item) -> None:
        kind, query, job = item
        if job is not None:
            _finish(query, lambda _: self.handlers.run(job))
        else:
            _finish(query, self.handlers.ik if kind == "ik" else self.handlers.fk)

    def stop(self) -> None:
        self.quick.stop()
        self.bulk.stop()


class KinematicsService:
    """The service (common/service.py): the handlers built from the model and the flags, then
    the two queryables and the tool publisher."""

    def __init__(self, ctx: ServiceContext):
        # A 10k-pose batch makes ~10^5 short-lived objects and no reference cycles: collecting
        # less often saves ~10% of its time.
        gc.set_threshold(50_000, 20, 20)
        args = ctx.args
        caps = RequestCaps(
            max_candidates=getattr(args, "max_candidates", RequestCaps.max_candidates),
            max_solutions=getattr(args, "max_solutions", RequestCaps.max_solutions),
        )
        self.handlers = KinematicsHandlers(ctx.model, caps)
        self.tool = ToolProcess(child_argv(args))
        self._stack = ExitStack()

    def declare(self, session: zenoh.Session, keys) -> None:
        # Its own process and session (tool.py): started now, so that the token means it is on.
        self.tool.start()
        self._stack.callback(self.tool.close)
        self.queries = _Queries(self.handlers)
        self._stack.callback(self.queries.stop)
        # The queryables stay declared until the session closes (undeclaring one while its
        # dispatcher waits in recv() fails); stopping drains the lanes.
        self.queries.declare(session, keys.ik, "ik")
        self.queries.declare(session, keys.fk, "fk")

    def on_ready(self) -> None:
        self.queries.on_ready()

    def close(self) -> None:
        self._stack.close()
