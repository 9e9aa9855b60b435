"""The recorder's configuration (`recorder.toml`): packaged defaults overlaid with
`--recorder-config FILE` or $RECORDER_CONFIG. Problems are ConfigErrors naming the field.
Every value comes from the file (the packaged one holds them all)."""

from __future__ import annotations

import os
from dataclasses import dataclass

from common.config import load_overlaid_toml
from common.errors import ConfigError
from common.fields import config_positive, config_value, text

ENV_VAR = "RECORDER_CONFIG"


@dataclass(frozen=True)
class RecorderConfig:
    output_dir: str
    flush_period_s: float
    rotate_max_size_mb: float
    rotate_max_duration_s: float
    report_period_s: float


_POSITIVE = {
    "flush_period_s": "flush.period_s",
    "rotate_max_size_mb": "rotate.max_size_mb",
    "rotate_max_duration_s": "rotate.max_duration_s",
    "report_period_s": "report.period_s",
}
_path = text(error=ConfigError)


def recorder_config_from_dict(data: dict) -> RecorderConfig:
    out = config_value(data, "output.dir", _path)
    if not out:
        raise ConfigError("output.dir", "expected a directory path, got ''")
    values = {name: config_value(data, path, config_positive) for name, path in _POSITIVE.items()}
    return RecorderConfig(output_dir=out, **values)


def load_recorder_config(path: str | os.PathLike | None = None) -> RecorderConfig:
    data = load_overlaid_toml("services.recorder", "recorder.toml", path or os.environ.get(ENV_VAR))
    return recorder_config_from_dict(data)
