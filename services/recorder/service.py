"""The recorder: everything published under the root, and the liveliness tokens coming and
going, into MCAP (one channel per key expression, msgpack, a JSON Schema per message type).

Samples wait in a zenoh FIFO channel (queued without the GIL: a Python callback per message
had to win the GIL from the writer, and messages were lost in transit) and one writer thread
drains it and owns the file. A message's log time is the router's timestamp (its arrival at the
router), else the time the writer took it. It flushes every
`flush_period_s` (a SIGKILL loses at most that), rotates by size and duration, counts every
channel (gaps in `seq` and `cycle` are drops, reported on `arm/fault` as warnings: a recording
problem, not a reason to stop the arm) and publishes `arm/recorder/stats`. SIGTERM drains the
queue and finishes the file with its indexes.

Every sample is recorded as it came; only the stamp and counter the index takes from it are
checked (ints in int64; `common.mcaplog.record_fields` fits them to MCAP's fields). A writer
that fails for any reason is fatal: a `recorder_failed` fault on `arm/fault`, the liveliness
token dropped (the process stops itself with SIGTERM), and a non-zero exit (`WRITER_FAILED`),
so `armctl up` or compose restart it and `armctl health recorder` says so.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import socket
import subprocess
import threading
import time
from collections import deque
from importlib import metadata as package_metadata
from pathlib import Path

import zenoh

from common.config import ENV_VAR as ARM_MODEL_ENV
from common.config import load_overlaid_toml
from common.errors import ConfigError
from common.messages import ENCODING, AliveEvent, Fault, RecorderStats, unpack
from common.service import ServiceContext
from services.recorder.config import RecorderConfig, load_recorder_config
from services.recorder.counter import SEQUENCE_FIELD, MessageCounter
from services.recorder.files import RotatingLog

NAME = "recorder"
INBOX_CAPACITY = 200_000  # samples; over a minute of the full stack, were the writer to stall
INT64_MAX = 2**63 - 1
#: Set when the writer failed: the process then exits non-zero (services/recorder/__main__.py).
WRITER_FAILED = threading.Event()
log = logging.getLogger(NAME)
REPO = Path(__file__).resolve().parents[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        metavar="DIR",
        help="directory for the MCAP files (default: recorder.toml output.dir)",
    )
    parser.add_argument(
        "--recorder-config",
        metavar="FILE.toml",
        help="overrides of recorder.toml (or $RECORDER_CONFIG)",
    )


def arrival_ns(sample: zenoh.Sample) -> int:
    """The router's timestamp of the sample (NTP64 since the UNIX epoch) in ns, else now."""
    if sample.timestamp is None:
        return time.time_ns()
    return sample.timestamp.get_time_as_ntp64().as_nanos()


def software_version() -> dict[str, str]:
    out = {"package": "hybrid-arm"}
    try:
        out["version"] = package_metadata.version("hybrid-arm")
    except package_metadata.PackageNotFoundError:
        out["version"] = "unknown"
    try:  # a source checkout also says which commit (a container image may not have git)
        out["commit"] = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def file_metadata(root: str, arm_config: str | None, started_ns: int):
    """Metadata records of every file: the recorder's (root, host, software) and the arm model."""
    model = load_overlaid_toml(
        "common", "arm_model.toml", arm_config or os.environ.get(ARM_MODEL_ENV)
    )
    base = {
        "root": root,
        "host": socket.gethostname(),
        "started_ns": str(started_ns),
        **software_version(),
    }

    def for_part(part: int) -> dict[str, dict[str, str]]:
        return {
            "recorder": {**base, "part": str(part)},
            "arm_model": {"config_json": json.dumps(model)},
        }

    return for_part


class Recorder:
    """The recorder as a Service (common/service.py): one writer thread owns the file."""

    def __init__(self, ctx: ServiceContext, config: RecorderConfig, out_dir: str):
        self.keys, self.config = ctx.keys, config
        self.files = RotatingLog(
            out_dir,
            ctx.keys.root,
            file_metadata(ctx.keys.root, ctx.args.arm_config, time.time_ns()),
            config.rotate_max_size_mb * 1e6,
            config.rotate_max_duration_s,
        )
        self.counter = MessageCounter()
        self.alive_events: deque[tuple[str, bytes, int]] = deque()  # (key, payload, receive time)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._suffix_at = len(ctx.keys.root) + 1
        self._reported_drops = 0
        self._declared = False

    @classmethod
    def build(cls, ctx: ServiceContext) -> Recorder:
        config = load_recorder_config(ctx.args.recorder_config)
        out_dir = ctx.args.out or config.output_dir
        try:
            return cls(ctx, config, out_dir)
        except OSError as exc:
            raise ConfigError(
                "--out", f"cannot write MCAP files into {out_dir!r}: {exc.strerror or exc}"
            ) from None

    def declare(self, session: zenoh.Session, keys) -> None:
        self.stats_pub = session.declare_publisher(keys.recorder_stats, encoding=ENCODING)
        self.fault_pub = session.declare_publisher(keys.fault, encoding=ENCODING)
        self.sub = session.declare_subscriber(
            keys.everything, zenoh.handlers.FifoChannel(INBOX_CAPACITY)
        )
        self.alive_sub = session.liveliness().declare_subscriber(
            keys.alive("*"), self._on_alive, history=True
        )
        self._declared = True

    def _on_alive(self, sample: zenoh.Sample) -> None:  # rare: a callback that only queues
        now, key = time.time_ns(), str(sample.key_expr)
        event = AliveEvent(stamp_ns=now, key=key, alive=sample.kind == zenoh.SampleKind.PUT)
        self.alive_events.append((key, event.to_bytes(), now))

    # ------------------------------------------------------------ the writer thread
    def on_ready(self) -> None:
        self._thread.start()

    def _write(self, key: str, payload: bytes, received_ns: int) -> None:
        stamp, sequence = None, None
        try:
            data = unpack(payload)
        except Exception:  # not msgpack: recorded as it came
            data = None
        if isinstance(data, dict):
            stamp = _count(data.get("stamp_ns"))
            seq_field = SEQUENCE_FIELD.get(key[self._suffix_at :])
            if seq_field is not None:
                sequence = _count(data.get(seq_field))
        self.counter.observe(key, sequence, received_ns)
        self.files.write(key, payload, received_ns, stamp, sequence or 0)

    def _drain(self) -> None:
        while (sample := self.sub.try_recv()) is not None:
            self._write(str(sample.key_expr), sample.payload.to_bytes(), arrival_ns(sample))
        events = self.alive_events
        while events:
            self._write(*events.popleft())

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # whatever it is, the recorder is no longer recording
            self._fail(exc)

    def _fail(self, exc: BaseException, stop: bool = True) -> None:
        WRITER_FAILED.set()
        message = f"the writer stopped: {type(exc).__name__}: {exc}"
        log.error("%s", message, exc_info=exc)
        try:
            self.fault_pub.put(
                Fault(
                    stamp_ns=time.time_ns(),
                    source=NAME,
                    code="recorder_failed",
                    message=message[:1000],
                    severity="warning",
                ).to_bytes()
            )
        except Exception:
            log.exception("could not publish the recorder_failed fault")
        if stop:
            os.kill(os.getpid(), signal.SIGTERM)  # the runner drops the token and closes in order

    def _loop(self) -> None:
        next_flush = next_report = time.monotonic()
        while not self._stop.is_set():
            self._drain()
            now = time.monotonic()
            if now >= next_flush:
                next_flush = now + self.config.flush_period_s
                self.files.flush()
            if now >= next_report:
                next_report = now + self.config.report_period_s
                self._report()
            self._stop.wait(min(0.01, self.config.flush_period_s / 4))  # pacing: batches of ~10 ms

    def _report(self) -> None:
        c = self.counter
        self.stats_pub.put(
            RecorderStats(
                stamp_ns=time.time_ns(),
                path=self.files.current_path,
                messages=c.received,
                bytes=self.files.bytes_written,
                dropped=c.dropped,
                jumps=c.jumps,
            ).to_bytes()
        )
        if c.dropped > self._reported_drops:
            worst = ", ".join(f"{t} {ch.dropped}" for t, ch in c.channels.items() if ch.dropped)
            missing = c.dropped - self._reported_drops
            message = f"{missing} messages missing since the last report (totals: {worst})"
            log.warning("drops: %s", message)
            self.fault_pub.put(
                Fault(
                    stamp_ns=time.time_ns(),
                    source=NAME,
                    code="recorder_drops",
                    message=message,
                    severity="warning",
                ).to_bytes()
            )
            self._reported_drops = c.dropped

    def close(self) -> None:
        """SIGTERM: stop, write what was queued, finish the file (indexes, summary)."""
        if not self._declared:  # the start failed before everything was declared
            self.files.close()
            return
        self.alive_sub.undeclare()
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(10.0)
        try:
            if not WRITER_FAILED.is_set():
                self._drain()
            self.files.close()
        except Exception as exc:  # a failed writer's file stays as its complete chunks left it
            if not WRITER_FAILED.is_set():
                self._fail(exc, stop=False)  # stopping already
            log.error(
                "could not finish %s: %s: %s", self.files.current_path, type(exc).__name__, exc
            )
        self.sub.undeclare()
        self.stats_pub.undeclare()
        self.fault_pub.undeclare()
        log.info(
            "recorded %d messages (%d missing) into %s",
            self.counter.received,
            self.counter.dropped,
            ", ".join(str(p) for p in self.files.paths) or "no file",
        )


def _count(value) -> int | None:
    """A stamp or counter for the index: an int (not bool) in [0, INT64_MAX], else none."""
    return value if type(value) is int and 0 <= value <= INT64_MAX else None
