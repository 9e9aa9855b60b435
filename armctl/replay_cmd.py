"""`armctl replay FILE`: publish an MCAP log back onto Zenoh with its original timing.

The timing and filtering are `hybrid_arm.tools.replay` (no I/O), the file and the publishing
`hybrid_arm.tools.replay_log`; this module checks the options, warns about command keys, draws
the progress bar and prints the summary.
"""

from __future__ import annotations

import argparse
import gc
import math
import signal
import sys
from typing import TYPE_CHECKING

from armctl.command import lazy
from common.session import add_session_args

if TYPE_CHECKING:
    from hybrid_arm.tools.replay import ReplayOptions, ReplayPlan, ReplayStats

PACED_SWITCH_INTERVAL_S = 0.001


def add_parser(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="publish an MCAP log back onto Zenoh with its original timing",
        description="Publish the messages of an MCAP log (as `armctl up --record` writes it) on "
        "their recorded keys with their recorded spacing; recorded liveliness "
        "(AliveEvent channels) comes back as liveliness tokens.",
    )
    add_session_args(p)
    p.add_argument("file", metavar="FILE", help="the MCAP log")
    p.add_argument(
        "--rate",
        default="1",
        metavar="R",
        help="speed as a multiple of real time, > 0, or 'max' for as fast as possible (default 1)",
    )
    p.add_argument("--loop", action="store_true", help="replay again and again until Ctrl-C")
    p.add_argument(
        "-t",
        "--topics",
        action="append",
        metavar="GLOB",
        help="only keys matching this key-expression glob ('*' one chunk, '**' any number), "
        "repeatable (default: every key)",
    )
    p.add_argument("--start", metavar="S", help="start S seconds after the log's start (default 0)")
    p.add_argument(
        "--end", metavar="S", help="stop S seconds after the log's start (default: its end)"
    )
    p.add_argument(
        "--remap",
        action="append",
        metavar="OLD=NEW",
        help="publish keys under the prefix OLD under NEW instead, e.g. arm=replay/arm; repeatable",
    )
    p.add_argument(
        "--restamp",
        action="store_true",
        help="move each payload's stamp_ns to the time it is replayed at (default: as recorded)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=lazy("armctl.replay_cmd", "run_replay"))


# ---------------------------------------------------------------------------- the command
class _Progress:
    def __init__(self, plan: ReplayPlan, loop: bool):
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self.total, self.loop = plan.duration_s, loop
        self.progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            TextColumn("{task.fields[text]}"),
            TimeElapsedColumn(),
            transient=False,
        )
        self.task = self.progress.add_task(
            "replay", total=max(self.total, 1e-9), text=self._text(0.0)
        )

    def _text(self, offset: float) -> str:
        return f"{offset:.1f} / {self.total:.1f} s"

    def __call__(self, offset: float, pass_index: int) -> None:
        self.progress.update(
            self.task,
            completed=offset,
            text=self._text(offset),
            description=f"replay (pass {pass_index + 1})" if self.loop else "replay",
        )

    def __enter__(self):
        self.progress.start()
        return self

    def __exit__(self, *exc):
        self.progress.stop()


def _raise_interrupt(*_):
    raise KeyboardInterrupt


def summary_line(stats: ReplayStats, options: ReplayOptions) -> str:
    rate = "max" if math.isinf(options.rate) else f"{options.rate:g}"
    speed = "inf" if math.isinf(stats.speed) else f"{stats.speed:.2f}"
    text = (
        f"published {stats.published} messages and {stats.liveliness} liveliness changes in "
        f"{stats.wall_s:.2f} s: {stats.replayed_s:.2f} s of log, {speed}x real time (--rate {rate})"
    )
    if options.loop:
        text += f", {stats.passes} full pass{'es' * (stats.passes != 1)}"
    if not math.isinf(options.rate):
        text += f"; at most {stats.late_max_s * 1e3:.1f} ms behind schedule"
    if stats.skipped:
        text += f"; {stats.skipped} undecodable AliveEvents skipped"
    if stats.interrupted:
        text += " (interrupted)"
    return text


def run_replay(args: argparse.Namespace) -> int:
    from hybrid_arm.tools.replay import OptionError, ReplayStats, make_options
    from hybrid_arm.tools.replay_log import LogFileError, command_keys, inspect_log, plan_for

    try:
        options = make_options(
            args.rate, args.start, args.end, args.topics, args.remap, args.loop, args.restamp
        )
        info = inspect_log(args.file)
        plan_for(info, options)  # the window and the filter, before any connection
    except (OptionError, LogFileError) as exc:
        print(f"armctl replay: {exc}", file=sys.stderr)
        return 2
    commands = command_keys(info, options)
    if commands:
        print(
            f"armctl replay: warning: replaying {', '.join(commands)}: a motor bridge on this "
            "network acts on these (setpoints, drive commands); --remap or --topics keeps them "
            "off the live keys",
            file=sys.stderr,
        )
    stats = ReplayStats()
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    if not math.isinf(options.rate):
        # this process only replays: the imports' objects leave the garbage collector's view (a
        # full collection then takes ~1 ms, not tens), and the pacing loop waits at most 1 ms
        # for the GIL while the reader thread parses a chunk (Python's default is 5 ms)
        gc.freeze()
        sys.setswitchinterval(PACED_SWITCH_INTERVAL_S)
    try:
        code = _publish(args, info, options, stats)
    finally:
        signal.signal(signal.SIGTERM, previous)
    if code:
        return code
    print(summary_line(stats, options), flush=True)
    return 130 if stats.interrupted and not options.loop else 0


def _publish(args, info, options, stats) -> int:
    """Replay onto a session from the command's flags: 0, or 1 when publishing failed."""
    import zenoh

    from armctl.connect import session_for
    from hybrid_arm.tools.replay_log import plan_for, replay_file

    show = not args.quiet and sys.stdout.isatty()
    with session_for(args) as session:
        try:
            if show:
                plan, _ = plan_for(info, options)
                with _Progress(plan, options.loop) as bar:
                    replay_file(
                        session, info.path, options, on_progress=bar, stats=stats, info=info
                    )
            else:
                replay_file(session, info.path, options, stats=stats, info=info)
        except KeyboardInterrupt:
            stats.interrupted = True
        except zenoh.ZError as exc:
            print(f"armctl replay: publishing failed: {exc}", file=sys.stderr)
            return 1
    return 0
