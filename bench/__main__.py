"""python -m bench [--only NAME ...] [--json FILE]: run the benchmarks, print a markdown block.

Each benchmark runs in its own process (`python -m bench.<name> --json ...`), so one's memory,
threads and sessions cannot skew the next. The block (machine, one table per benchmark, the
targets) is ready to paste into bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata as md
import json
import logging
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench._util import profile_rows, setup_logging

BENCHMARKS = {
    "ik_batch": "1. In-process batch IK (100k poses)",
    "rtb_compare": "2. Against roboticstoolbox-python `ik_LM` (C++)",
    "zenoh_latency": "3. `arm/ik` single-pose round trip over Zenoh",
    "zenoh_batch": "4. 10k-pose batches over Zenoh",
    "bridge_cycle": "5. Motor bridge cycle, 500 Hz against the simulated drives (issue 3)",
    "tracking": "6. Linear tracking A -> B on the simulated arm, end to end (issue 4)",
    "target_latency": "7. Goal request -> first setpoint (issue 4)",
    "peak_speed": "8. Peak end-point speed along the rail (issue 4)",
    "hold_pose": "9. hold_pose while the base moves at 0.2 m/s (issue 4)",
    "supervisor": "10. A service's death to the drives' quick stop; a frozen link (issue 5)",
    "recorder": "11. Recorder throughput and replay speed (issue 6)",
    "kinematics_load": "12. Kinematics under a maximal allowed request (issue 19)",
    "client": "13. The client library against the same raw Zenoh calls (issue 17)",
    "bridge_flood": "14. Bridge cycle under a flood of malformed setpoints (issue 19)",
    "replay": "15. Replay at rate max on the session log, against a bare put loop (issue 18)",
    "death_to_stop": "16. A service's death -> quick stop by the bridge itself (issue 18)",
    "bridge_load": (
        "17. Bridge cycle under two CPU hogs, its own work without the drives' (issue 18)"
    ),
    "collision": "18. Collision checks against python-fcl (issue 16)",
    "kinematics_stack": "19. arm/ik in the full stack against an echo, interleaved (issue 18)",
    "bridge_twin": "20. The bridge's cycle on the MuJoCo twin against the axes physics (issue 15)",
    "reach": "21. Reach planning over the greenhouse scenes (issue 16)",
}
#: Benchmarks that are cases of a shared module: name -> (module, its arguments).
CASES = {
    name: ("trajectory", ["--case", name])
    for name in ("tracking", "target_latency", "peak_speed", "hold_pose")
}
PACKAGES = (
    "eclipse-zenoh",
    "numpy",
    "msgpack",
    "roboticstoolbox-python",
    "spatialmath-python",
    "scipy",
    "rich",
)
ROOT = Path(__file__).resolve().parent.parent
HEADER = ("metric", "median", "p99", "baseline / ratio / notes", "target", "status")
log = logging.getLogger("bench")


def _sh(*cmd: str) -> str:
    return subprocess.run(cmd, capture_output=True, text=True).stdout.strip()


def machine() -> list[str]:
    with open("/proc/cpuinfo") as f:
        cpu = next(
            (line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "?"
        )
    versions = ", ".join(f"{p} {md.version(p)}" for p in PACKAGES)
    return [
        f"- date: {_sh('date')}",
        f"- machine: `{_sh('uname', '-a')}`",
        f"- CPU: {cpu}; nproc {_sh('nproc')}; load average before the run: "
        f"{os.getloadavg()[0]:.2f}",
        f"- Python {platform.python_version()}; {versions}",
    ]


def table(rows, header=HEADER) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def markdown(env: list[str], results: dict[str, dict], seconds: dict[str, float]) -> str:
    out = ["## Environment", "", *env, f"- wall time of the run: {sum(seconds.values()):.0f} s", ""]
    targets = []
    for name, result in results.items():
        module = importlib.import_module(f"bench.{CASES.get(name, (name,))[0]}")
        rows = module.rows(result)
        out += [f"## {BENCHMARKS[name]}", "", f"Took {seconds[name]:.0f} s.", "", *table(rows), ""]
        if profile_rows(result):
            out += [
                f"{module.PROFILE_TITLE}, top functions by own time (GC off; cProfile inflates "
                "per-call overhead):",
                "",
                *table(profile_rows(result), ("function", "own ms", "cumulative ms", "calls")),
                "",
            ]
        targets += [
            (BENCHMARKS[name].split(".")[0], row[0], row[4], row[5]) for row in rows if row[5]
        ]
    out += [
        "## Targets",
        "",
        *table(
            [(f"{b}: {m}", t, s) for b, m, t, s in targets],
            ("benchmark: metric", "target", "status"),
        ),
    ]
    return "\n".join(out)


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--only", action="append", choices=list(BENCHMARKS), help="run only this one (repeatable)"
    )
    parser.add_argument("--json", metavar="FILE", help="also write the raw numbers to FILE")
    args = parser.parse_args()
    setup_logging()
    env = machine()
    results, seconds = {}, {}
    with tempfile.TemporaryDirectory(prefix="bench-") as tmp:
        for name in args.only or BENCHMARKS:
            log.info("running %s", BENCHMARKS[name])
            out = Path(tmp) / f"{name}.json"
            t0 = time.monotonic()
            module, extra = CASES.get(name, (name, []))
            subprocess.run(
                [sys.executable, "-m", f"bench.{module}", *extra, "--json", str(out)],
                cwd=ROOT,
                check=True,
            )
            seconds[name] = time.monotonic() - t0
            results[name] = json.loads(out.read_text())
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"results": results, "seconds": seconds}, f, indent=1)
    print("\n" + markdown(env, results, seconds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
