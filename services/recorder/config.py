"""The recorder's configuration (`recorder.toml`): packaged defaults overlaid with
`--recorder-config FILE` or $RECORDER_CONFIG. Problems are ConfigErrors naming the field."""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

from common.config import load_overlaid_toml
from common.errors import ConfigError

ENV_VAR = "RECORDER_CONFIG"


@dataclass(frozen=True)
class RecorderConfig:
    output_dir: str = "logs"
    flush_period_s: float = 0.05
    rotate_max_size_mb: float = 512.0
    rotate_max_duration_s: float = 3600.0
    report_period_s: float = 1.0


def _positive(data: dict, table: str, key: str) -> float:
    value = data.get(table, {}).get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{table}.{key}", f"expected a number > 0, got {value!r}")
    return float(value)


def recorder_config_from_dict(data: dict) -> RecorderConfig:
    out = data.get("output", {}).get("dir")
    if not isinstance(out, str) or not out:
        raise ConfigError("output.dir", f"expected a directory path, got {out!r}")
    return RecorderConfig(out, _positive(data, "flush", "period_s"), _positive(data, "rotate", "max_size_mb"),
                          _positive(data, "rotate", "max_duration_s"), _positive(data, "report", "period_s"))


def load_recorder_config(path: str | os.PathLike | None = None) -> RecorderConfig:
    data = load_overlaid_toml("services.recorder", "recorder.toml", path or os.environ.get(ENV_VAR))
    return recorder_config_from_dict(data)
