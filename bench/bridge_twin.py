"""The motor bridge's cycle on the MuJoCo twin against the `axes` physics, in one run (issue 15).

`bench/bridge_cycle.py`'s measurement (in process, no Zenoh, the `sim-inline` bus `--sim` uses:
the six drives, and so the twin, step inside the cycle thread's `write`; enable, a slow
sinusoid on every joint streamed at 100 Hz), in alternating rounds of `--seconds` per physics,
`axes` first, so the shared machine's load falls on both alike; with the bridge's `--sim`
configuration (`effective_config`: the longer heartbeat and TPDO deadlines of drives that
share its GIL). Per physics over all its rounds:
achieved rate, cycle period p50/p99/max, overruns, the cycle's work (start -> state published)
and its `write` (RPDOs + SYNC, the drives' and the twin's step) p50/p99, process CPU share; and
the twin's work and period p99 over the axes' (the baseline). Target (issue 15): the twin may be
the default when the bridge keeps 500 Hz +- 0.5 % with overruns <= 0.1 %.

    python -m bench.bridge_twin [--seconds 20] [--rounds 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

import numpy as np

from bench._util import cli, met
from bench.bridge_cycle import TARGET_OVERRUN_SHARE, TARGET_RATE_TOL, measure
from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.service import effective_config
from services.motor_bridge.sim import inline_bus

log = logging.getLogger(__name__)
PHYSICS = ("axes", "twin")


def _round(config, physics: str, seconds: float) -> dict:
    """One measured run: its cycle starts' periods, overruns, work and write times (s). A run
    whose drives do not enable in 5 s (a loaded machine) is started again, once, and counted;
    None when that fails too (counted as a failed round)."""
    retried = 0
    while True:
        try:
            probe, cpu, wall = measure(config, seconds, physics=physics)
            break
        except RuntimeError as exc:
            log.warning("%s: %s", physics, exc)
            if retried:
                return None
            retried = 1
    a = np.array(probe.rows, dtype=float)
    return {
        "periods": np.diff(a[:, 0]),
        "overruns": a[:, 1].astype(bool),
        "work": a[:, 8] - a[:, 0],
        "following": a[:, 7].astype(bool),
        "write": a[:, 4] - a[:, 3],
        "rate_hz": (len(a) - 1) / float(a[-1, 0] - a[0, 0]),
        "cpu_share": cpu / wall,
        "faults": len(probe.faults),
        "retried": retried,
    }


def _summary(rounds: list[dict], prefix: str) -> dict:
    periods = np.concatenate([r["periods"] for r in rounds]) * 1e6
    work = np.concatenate([r["work"] for r in rounds]) * 1e6
    write = np.concatenate([r["write"] for r in rounds]) * 1e6
    overruns = np.concatenate([r["overruns"] for r in rounds])
    following = np.concatenate([r["following"] for r in rounds])
    # The cycles that follow the stream (drives enabled): a fault (a heartbeat missed on a loaded
    # machine) leaves the drives disabled for the rest of a round, and the twin then barely steps.
    followed = work[following] if following.any() else np.array([np.nan])
    rates = [r["rate_hz"] for r in rounds]
    out = {
        "rate_hz": float(np.mean(rates)),
        "rate_hz_min": float(min(rates)),
        "cycles": float(len(periods) + len(rounds)),
        "period_us_p50": float(np.median(periods)),
        "period_us_p99": float(np.percentile(periods, 99)),
        "period_us_max": float(periods.max()),
        "overruns": float(overruns.sum()),
        "overrun_share": float(overruns.mean()),
        "work_us_p50": float(np.median(work)),
        "work_us_p99": float(np.percentile(work, 99)),
        "following_share": float(following.mean()),
        "work_following_us_p50": float(np.median(followed)),
        "work_following_us_p99": float(np.percentile(followed, 99)),
        "write_us_p50": float(np.median(write)),
        "write_us_p99": float(np.percentile(write, 99)),
        "cpu_share": float(np.mean([r["cpu_share"] for r in rounds])),
        "faults": float(sum(r["faults"] for r in rounds)),
        "retried": float(sum(r["retried"] for r in rounds)),
    }
    return {f"{prefix}_{k}": v for k, v in out.items()}


def run(seconds: float = 20.0, rounds: int = 3) -> dict:
    logging.getLogger("canopen").setLevel(logging.WARNING)
    inline_bus.register()
    # The bridge's own --sim configuration: its margins for drives that share its GIL.
    sim_args = argparse.Namespace(
        sim=True, interface=inline_bus.INTERFACE, channel=f"bench-twin-{os.getpid()}"
    )
    config = effective_config(sim_args, load_bridge_config())
    out: dict = {
        "loadavg_before": os.getloadavg()[0],
        "seconds": seconds,
        "rounds": float(rounds),
        "rate_nominal_hz": config.cycle.rate_hz,
    }
    runs: dict[str, list[dict]] = {p: [] for p in PHYSICS}
    failed = dict.fromkeys(PHYSICS, 0)
    for k in range(rounds):
        for physics in PHYSICS:
            result = _round(config, physics, seconds)
            if result is None:
                failed[physics] += 1
                continue
            runs[physics].append(result)
            log.info("round %d %s: %.1f Hz", k + 1, physics, result["rate_hz"])
    for physics in PHYSICS:
        out.update(_summary(runs[physics], physics))
        out[f"{physics}_failed_rounds"] = float(failed[physics])
    out["loadavg_after"] = os.getloadavg()[0]
    out["work_p50_ratio"] = out["twin_work_following_us_p50"] / out["axes_work_following_us_p50"]
    out["period_p99_ratio"] = out["twin_period_us_p99"] / out["axes_period_us_p99"]
    log.info(
        "bridge on axes %.1f Hz (p99 %.0f us, %d overruns), on the twin %.1f Hz (p99 %.0f us, "
        "%d overruns); work per cycle twin / axes %.2f",
        out["axes_rate_hz"],
        out["axes_period_us_p99"],
        out["axes_overruns"],
        out["twin_rate_hz"],
        out["twin_period_us_p99"],
        out["twin_overruns"],
        out["work_p50_ratio"],
    )
    return out


def holds_rate(r: dict, physics: str) -> bool:
    nominal = r["rate_nominal_hz"]
    rate_ok = abs(r[f"{physics}_rate_hz"] - nominal) <= TARGET_RATE_TOL * nominal
    return rate_ok and r[f"{physics}_overrun_share"] <= TARGET_OVERRUN_SHARE


def rows(r: dict) -> list[tuple[str, ...]]:
    def ms(us: float) -> str:
        return f"{us / 1e3:.3f} ms"

    out = []
    for physics in PHYSICS:
        p = f"{physics}_"
        label = "[baseline]" if physics == "axes" else ""
        out += [
            (
                f"{physics}: achieved rate {label}".strip(),
                f"{r[p + 'rate_hz']:.1f} Hz",
                "",
                f"lowest round {r[p + 'rate_hz_min']:.1f} Hz; {r[p + 'cycles']:,.0f} cycles; "
                f"overruns {r[p + 'overruns']:.0f} ({r[p + 'overrun_share']:.2%}); "
                f"faults {r[p + 'faults']:.0f}; CPU {r[p + 'cpu_share']:.0%} of a core; "
                f"rounds started again {r[p + 'retried']:.0f}, not enabled twice (left out) "
                f"{r[p + 'failed_rounds']:.0f}",
                f"{r['rate_nominal_hz']:g} Hz ± 0.5%, overruns <= 0.1%",
                met(holds_rate(r, physics)),
            ),
            (f"{physics}: cycle period", ms(r[p + "period_us_p50"]), ms(r[p + "period_us_p99"]),
             f"max {ms(r[p + 'period_us_max'])}", "", ""),
            (f"{physics}: work per cycle (start -> state published)", ms(r[p + "work_us_p50"]),
             ms(r[p + "work_us_p99"]),
             f"of which write (RPDOs + SYNC + the drives' step) {ms(r[p + 'write_us_p50'])} "
             f"p50, {ms(r[p + 'write_us_p99'])} p99; following the stream (drives enabled) "
             f"{r[p + 'following_share']:.0%} of cycles, their work "
             f"{ms(r[p + 'work_following_us_p50'])} p50, {ms(r[p + 'work_following_us_p99'])} p99",
             "", ""),
        ]  # fmt: skip
    out.append(
        (
            "twin / axes",
            f"work p50 (following) {r['work_p50_ratio']:.2f}x",
            f"period p99 {r['period_p99_ratio']:.2f}x",
            f"load average {r['loadavg_before']:.1f} before, {r['loadavg_after']:.1f} after",
            "",
            "",
        )
    )
    return out


if __name__ == "__main__":
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--seconds", type=float, default=20.0, help="per round and physics")
    pre.add_argument("--rounds", type=int, default=3, help="rounds of axes then twin")
    known, sys.argv[1:] = pre.parse_known_args()
    cli(lambda: run(known.seconds, known.rounds), __spec__.name)
