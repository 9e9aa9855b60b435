"""The core of `armctl replay`: which recorded messages go out, under which key, and when.

No I/O here. A `ReplayPlan` turns a log's messages (anything with `topic`, `schema_name`,
`log_time_ns` and `data`, e.g. `common.mcaplog.LogMessage`) into `Due` items:
`(due_s, key, payload, kind)`, `due_s` being seconds after the start of a pass at the chosen
rate, `key` the (remapped) key expression, `kind` one of

- `put`: publish `payload` on `key`;
- `alive` / `gone`: declare / undeclare the liveliness token `key` (recorded `AliveEvent`s).

A `Pacer` paces the items of one or more passes against a `Clock` (absolute due times: an
oversleep delays one message, never the ones after it) and hands them to a `Sink`; the clock
and the sink are arguments, so the pacing is testable with a fake clock. `rate=math.inf`
(`--rate max`) sends everything as fast as the sink takes it, which is how a benchmark
measures replay speed:

    plan = ReplayPlan(ReplayOptions(rate=math.inf), start_ns, end_ns)
    stats = run(plan, lambda: read_log(path), sink)
    stats.speed          # log seconds replayed per wall second

The options (rate, window, Zenoh key-expression filter, remaps) are hybrid_arm.tools.replay_options,
the plan hybrid_arm.tools.replay_plan, the pacing hybrid_arm.tools.replay_pacer; this module is
where their names are imported from.
"""

from __future__ import annotations

from hybrid_arm.tools.replay_options import (
    OptionError,
    Remapper,
    ReplayOptions,
    TopicFilter,
    canonical_glob,
    check_key,
    glob_match,
    make_options,
    parse_rate,
    parse_remap,
    parse_seconds,
)
from hybrid_arm.tools.replay_pacer import (
    PROGRESS_EVERY_S,
    Clock,
    CountingSink,
    Pacer,
    ReplayStats,
    Sink,
    run,
)
from hybrid_arm.tools.replay_plan import (
    ALIVE,
    ALIVE_SCHEMA,
    GONE,
    PUT,
    Due,
    ReplayPlan,
    alive_state,
    restamp,
)

__all__ = [
    "ALIVE",
    "ALIVE_SCHEMA",
    "GONE",
    "PROGRESS_EVERY_S",
    "PUT",
    "Clock",
    "CountingSink",
    "Due",
    "OptionError",
    "Pacer",
    "Remapper",
    "ReplayOptions",
    "ReplayPlan",
    "ReplayStats",
    "Sink",
    "TopicFilter",
    "alive_state",
    "canonical_glob",
    "check_key",
    "glob_match",
    "make_options",
    "parse_rate",
    "parse_remap",
    "parse_seconds",
    "restamp",
    "run",
]
