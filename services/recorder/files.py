"""The recorder's files: one MCAP at a time, named by root and start time, rotated by size and
duration. Each file is complete on its own: its own channels, schemas and metadata."""

from __future__ import annotations

import datetime as dt
import logging
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from common.mcaplog import LogWriter
from common.schemas import message_type, schema_for

log = logging.getLogger("recorder.files")


class RotatingLog:
    def __init__(
        self,
        directory: str | Path,
        root: str,
        metadata: Callable[[int], dict[str, dict[str, str]]],
        max_size_bytes: float,
        max_duration_s: float,
    ):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        # An existing directory may still refuse files (a volume owned by root, a read-only
        # mount): find out now, not in the writer thread at the first message.
        with tempfile.NamedTemporaryFile(dir=self.directory, prefix=".recorder-probe-"):
            pass
        self.root, self.metadata = root, metadata
        self.max_size_bytes, self.max_duration_s = max_size_bytes, max_duration_s
        self.part = 0
        self.paths: list[Path] = []
        self.writer: LogWriter | None = None
        self._opened = 0.0
        self._schemas: dict[str, tuple[str, dict]] = {}

    def _open(self) -> None:
        stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        path = self.directory / f"{self.root.replace('/', '_')}-{stamp}-{self.part:03d}.mcap"
        self.writer = LogWriter(path, self.metadata(self.part))
        self._opened = time.monotonic()
        self.paths.append(path)
        log.info("recording to %s", path)
        self.part += 1

    def write(
        self,
        topic: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int | None,
        sequence: int = 0,
    ) -> None:
        if self.writer is None:
            self._open()
        schema = self._schemas.get(topic)
        if schema is None:
            name = message_type(topic, self.root)
            schema = self._schemas[topic] = (name, schema_for(name))
        self.writer.write(topic, schema[0], schema[1], data, log_time_ns, publish_time_ns, sequence)

    def flush(self) -> None:
        """Hand the chunk in progress to the OS; rotate when the file is full or old enough."""
        if self.writer is None:
            return
        self.writer.flush()
        if (
            self.writer.bytes_written >= self.max_size_bytes
            or time.monotonic() - self._opened >= self.max_duration_s
        ):
            self.close()

    @property
    def current_path(self) -> str:
        return str(self.writer.path) if self.writer is not None else ""

    @property
    def bytes_written(self) -> int:
        return self.writer.bytes_written if self.writer is not None else 0

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            log.info("closed %s (%d messages)", self.writer.path, self.writer.messages)
            self.writer = None
