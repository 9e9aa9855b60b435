"""`armctl foxglove`: a live Foxglove WebSocket server (foxglove-sdk) showing the arm in 3D.

It subscribes to the arm's keys over Zenoh and republishes them with Foxglove's built-in
schemas (channels: hybrid_arm/tools/foxglove_export.py). Zenoh callbacks only keep the newest
payload of each key (faults are queued: none may be lost); one loop at `--rate` Hz decodes the
newest and publishes it, so the 500 Hz joint state costs one decode per frame drawn.

Loopback only by default: the server has no authentication, and anyone who can reach it sees
the arm's state live. `--host 0.0.0.0` exposes it deliberately (see docs/recording.md).
"""

from __future__ import annotations

import argparse
import collections
import logging
import signal
import sys
import threading
import time

import foxglove
from foxglove.websocket import ServerListener

from armctl.connect import session_for
from common.config import load_arm_model
from common.errors import ArmError
from common.keys import Keys
from common.messages import BaseOdom, Fault, JointCommand, JointState, ModeState, ToolState
from common.world_messages import WorldState
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.tools.foxglove_export import (
    INPUTS,
    TOPIC_SCENE,
    TOPIC_SCENE_CMD,
    TOPIC_WORLD,
    ArmChannels,
)

log = logging.getLogger("armctl.foxglove")
LOOPBACK = ("127.0.0.1", "localhost", "::1")


class Newest:
    """The newest payload of one key and whether it has been taken yet."""

    def __init__(self):
        self._item = None  # (payload bytes, arrival ns); replaced whole, so no lock is needed
        self._taken = None

    def on_sample(self, sample) -> None:  # a Zenoh thread: no decoding here
        self._item = (sample.payload.to_bytes(), time.time_ns())

    def take(self):
        item = self._item
        if item is None or item is self._taken:
            return None
        self._taken = item
        return item


class LiveFeed:
    """Zenoh subscriptions to the keys the channels draw."""

    def __init__(self, session, keys: Keys):
        self.newest = {
            "state/joints": (Newest(), JointState, ArmChannels.joint_state),
            "cmd/joints": (Newest(), JointCommand, ArmChannels.command),
            "state/tool": (Newest(), ToolState, ArmChannels.tool_state),
            "mode": (Newest(), ModeState, ArmChannels.mode_state),
            "world/state": (Newest(), WorldState, INPUTS["world/state"][1]),
            "base/odom": (Newest(), BaseOdom, INPUTS["base/odom"][1]),
        }
        self.faults: collections.deque = collections.deque()  # append/popleft are thread-safe
        self.bad = collections.Counter()
        self.subs = [
            session.declare_subscriber(f"{keys.root}/{name}", slot.on_sample)
            for name, (slot, _, _) in self.newest.items()
        ]
        self.subs.append(session.declare_subscriber(keys.fault, self._on_fault))

    def _on_fault(self, sample) -> None:
        self.faults.append((sample.payload.to_bytes(), time.time_ns()))

    def publish(self, channels: ArmChannels) -> None:
        """Decode and publish what arrived since the last call."""
        for name, (slot, cls, feed) in self.newest.items():
            item = slot.take()
            if item is not None:
                self._feed(name, cls, feed, channels, item)
        while self.faults:
            self._feed("fault", Fault, ArmChannels.fault, channels, self.faults.popleft())
        channels.tick(time.time_ns())

    def _feed(self, name, cls, feed, channels, item) -> None:
        payload, arrived_ns = item
        try:
            message = cls.from_bytes(payload)
        except Exception as exc:  # MessageError, or anything a hostile payload provokes
            self.bad[name] += 1
            log.debug("%s: bad payload skipped: %s", name, exc)
            return
        feed(channels, message, arrived_ns)

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


class SceneOnSubscribe(ServerListener):
    """A client that subscribes to a scene topic gets the scene at once, not up to 1 s later."""

    def __init__(self):
        self.channels: ArmChannels | None = None

    def on_subscribe(self, client, channel) -> None:
        if self.channels is not None and channel.topic in (
            TOPIC_SCENE,
            TOPIC_SCENE_CMD,
            TOPIC_WORLD,
        ):
            self.channels.request_scene()


def _start_server(args, context, listener):
    try:
        return foxglove.start_server(
            name="hybrid-arm",
            host=args.host,
            port=args.port,
            context=context,
            server_listener=listener,
        )
    except (RuntimeError, OSError, ValueError) as exc:  # the SDK raises RuntimeError("...bind...")
        raise ArmError(
            f"cannot serve Foxglove on {args.host}:{args.port}: {exc} "
            "(another `armctl foxglove`? pick one with --port)"
        ) from None


def run_foxglove(args: argparse.Namespace) -> int:
    try:
        keys = Keys(args.root)
    except ValueError as exc:
        raise ArmError(str(exc)) from None
    if not args.rate > 0:
        raise ArmError(
            f"--rate: expected a positive number of updates per second, got {args.rate:g}"
        )
    if not 0 <= args.port <= 65535:
        raise ArmError(f"--port: expected 0..65535, got {args.port}")
    kin = ArmKinematics(load_arm_model())
    context, listener = foxglove.Context(), SceneOnSubscribe()
    # The server first: a taken port fails before any Zenoh wait.
    server = _start_server(args, context, listener)
    try:
        with session_for(args) as session:
            # The loop is the throttle (newest sample per tick), so the channels take every call.
            channels = ArmChannels(context, kin, transform_rate_hz=0)
            listener.channels = channels
            feed = LiveFeed(session, keys)
            try:
                return _serve(args, server, feed, channels)
            finally:
                feed.close()
    finally:
        server.stop()


def _serve(args, server, feed: LiveFeed, channels: ArmChannels) -> int:
    url = f"ws://{args.host}:{server.port}"
    if args.host not in LOOPBACK:
        log.warning(
            "serving on %s: anyone who can reach this host sees the arm's state (no "
            "authentication)",
            args.host,
        )
    print(
        f"Foxglove: open {url} (Open connection > Foxglove WebSocket), or {server.app_url()}",
        flush=True,
    )
    print(f"showing {feed_keys(feed)}; Ctrl-C stops", flush=True)
    stop = threading.Event()
    # A supervisor's stop is as clean as Ctrl-C.
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    period = 1.0 / args.rate
    try:
        while not stop.wait(period):
            feed.publish(channels)
    except KeyboardInterrupt:
        log.debug("interrupted: stopping the Foxglove server")
    finally:
        signal.signal(signal.SIGTERM, previous)
    if feed.bad:
        print(f"armctl: skipped payloads that did not decode: {dict(feed.bad)}", file=sys.stderr)
    return 0


def feed_keys(feed: LiveFeed) -> str:
    return ", ".join(str(sub.key_expr) for sub in feed.subs)
