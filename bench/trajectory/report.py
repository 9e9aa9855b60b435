"""Running one case, and its rows of the markdown table (python -m bench)."""

from __future__ import annotations

import logging
import time

from bench._util import fmt, met
from bench.trajectory.harness import (
    BASE_SPEED_M_S,
    ECHO_PER_GOAL,
    MAX_NOTES,
    PAPER_LATENCY_MS,
    PAPER_RMSE_MM,
    PAPER_SPEED_M_S,
    RAIL_END,
    RAIL_START,
    TARGET_LATENCY_MS,
    TRANSIENT_S,
)
from bench.trajectory.hold_pose import hold_pose
from bench.trajectory.latency import target_latency
from bench.trajectory.peak_speed import peak_speed
from bench.trajectory.series import SMOOTH
from bench.trajectory.tracking import tracking

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------- tables
def cpu_probe() -> float:
    """Seconds for 10^6 Python additions: how fast this VM is right now (it varies by 3x)."""
    t0, x = time.perf_counter(), 0
    for i in range(1_000_000):
        x += i
    return time.perf_counter() - t0


def run(case: str) -> dict:
    probe = cpu_probe()
    out = {
        "tracking": tracking,
        "target_latency": target_latency,
        "peak_speed": peak_speed,
        "hold_pose": hold_pose,
    }[case]()
    return {**out, "cpu_probe_s": probe, "cpu_probe_after_s": cpu_probe()}


def _mm(x: float) -> str:
    return f"{fmt(x)} mm"


def _info(metric: str, median: str, notes: str, p99: str = "") -> tuple[str, ...]:
    return metric, median, p99, notes, "(info)", ""


def _bridge_row(r: dict) -> tuple[str, ...]:
    nan = float("nan")
    g = lambda k: r.get(k, nan)
    return _info(
        "bridge cycle rate during the case (its 1 s reports)",
        f"{g('bridge_rate_hz_p50'):.1f} Hz",
        f"min {g('bridge_rate_hz_min'):.1f}, max {g('bridge_rate_hz_max'):.1f} Hz over "
        f"{g('bridge_reports'):.0f} reports; {g('bridge_overruns'):.0f} overruns; longest period "
        f"{fmt(g('bridge_period_max_ms'))} ms; the simulated drives step 2 ms per SYNC, so their "
        "time ran at "
        f"~{g('bridge_rate_hz_p50') / 500:.0%} of wall-clock time; load average after "
        f"{g('loadavg'):.2f}; "
        f"10^6 Python additions took {g('cpu_probe_s') * 1e3:.0f} ms before, "
        f"{g('cpu_probe_after_s') * 1e3:.0f} ms after",
    )


def _common_rows(r: dict) -> list[tuple[str, ...]]:
    shown = r.get("notes", [])[:MAX_NOTES]
    notes = "; ".join(shown) + (
        f"; ... ({len(r['notes']) - MAX_NOTES} more in the JSON)"
        if len(r.get("notes", [])) > MAX_NOTES
        else ""
    )
    notes = notes or "none"
    log_lines = r.get("stack_log", [])
    rows = [
        _bridge_row(r),
        _info(
            "arm/fault messages during the case",
            str(len(r.get("all_faults", []))),
            "; ".join(sorted(set(r.get("all_faults", [])))) or "none",
        ),
        _info("faults, retries, refusals", str(len(r.get("notes", []))), notes.replace("|", "\\|")),
        _info(
            "stack WARNING/ERROR lines",
            str(len(log_lines)),
            "<br>".join(log_lines[:6]).replace("|", "\\|") or "none",
        ),
    ]
    if r.get("gave_up"):
        rows.insert(0, ("the case ended early", "", "", r["gave_up"].replace("|", "\\|"), "", ""))
    return rows


def _tracking_rows(r: dict) -> list[tuple[str, ...]]:
    rows = []
    for key, x in r.get("runs", {}).items():
        if "dev_rms_mm" not in x:
            rows.append((f"linear A -> B, speed_scale {key}", "n/a", "", x["outcome"], "", ""))
            continue
        rows += [
            (
                f"linear A -> B, speed_scale {key}: measured end point off the line, RMSE",
                _mm(x["dev_rms_mm"]),
                _mm(x["dev_p99_mm"]),
                f"median {_mm(x['dev_p50_mm'])}, max {_mm(x['dev_max_mm'])}; "
                f"{x['states']:.0f} states ({x['state_rate_hz']:.0f}/s) over {x['window_s']:.2f} "
                "s; planned "
                f"{x['duration_s']:.3f} s; {x['outcome']}",
                f"RMSE <= {PAPER_RMSE_MM} mm (paper)",
                met(x["dev_rms_mm"] <= PAPER_RMSE_MM and not x["faulted"]),
            ),
            _info(
                f"  commanded end point off the line, speed_scale {key}",
                _mm(x["cmd_dev_rms_mm"]),
                f"max {_mm(x['cmd_dev_max_mm'])} over {x['setpoints']:.0f} setpoints (IK every 2 "
                "ms)",
                _mm(x["cmd_dev_p99_mm"]),
            ),
            _info(
                f"  tracking error \\|measured - commanded\\| at the same time, speed_scale {key}",
                _mm(x["lag_p50_mm"]),
                f"max {_mm(x['lag_max_mm'])}; final error at B {_mm(x['final_error_mm'])}",
                _mm(x["lag_p99_mm"]),
            ),
        ]
    return rows


def _latency_rows(r: dict) -> list[tuple[str, ...]]:
    ms = lambda v: f"{fmt(v)} ms"
    row = (
        "goal request -> first setpoint at this client",
        ms(r["latency_ms_p50"]),
        ms(r["latency_ms_p99"]),
        f"max {ms(r['latency_ms_max'])}, min {ms(r['latency_ms_min'])}; {r['latency_n']:.0f} joint "
        "goals from "
        f"rest; {r['missed']:.0f} without a setpoint",
    )
    return [
        (
            *row,
            f"p99 <= {PAPER_LATENCY_MS:g} ms (paper's budget)",
            met(r["latency_ms_p99"] <= PAPER_LATENCY_MS),
        ),
        (
            "  the same against our target",
            ms(r["latency_ms_p50"]),
            ms(r["latency_ms_p99"]),
            "",
            f"p99 <= {TARGET_LATENCY_MS:g} ms (ours)",
            met(r["latency_ms_p99"] <= TARGET_LATENCY_MS),
        ),
        (
            "echo queryable round trip on the same router [baseline]",
            ms(r["echo_ms_p50"]),
            ms(r["echo_ms_p99"]),
            f"max {ms(r['echo_ms_max'])}; {r['echo_n']:.0f} round trips, {ECHO_PER_GOAL} before "
            "each goal",
            "",
            "",
        ),
        _info(
            "ratio latency / echo",
            f"{r['ratio_p50']:.2f}x",
            "p50 / p50 and p99 / p99",
            f"{r['ratio_p99']:.2f}x",
        ),
        _info(
            "goal request -> reply (the goal's round trip)",
            ms(r["reply_ms_p50"]),
            f"max {ms(r['reply_ms_max'])}",
            ms(r["reply_ms_p99"]),
        ),
    ]


def _speed_rows(r: dict) -> list[tuple[str, ...]]:
    rows = [
        _info(
            "path along the rail",
            f"{r['length_m'] * 1e3:.0f} mm",
            f"({RAIL_START[0] * 1e3:.0f}, 200, 400) -> ({r['end_x_m'] * 1e3:.0f}, 200, 400) mm; "
            "shrunk from "
            f"x = {RAIL_END[0] * 1e3:.0f} mm: {'; '.join(r['shrunk_because']) or 'not needed'}",
        )
    ]
    for key, x in r.get("runs", {}).items():
        if "cmd_peak_m_s" not in x:
            rows.append((f"speed_scale {key}", "n/a", "", x["outcome"], "", ""))
            continue
        rows += [
            (
                f"speed_scale {key}: peak commanded end-point speed",
                f"{x['cmd_peak_m_s']:.3f} m/s",
                "",
                f"FK of the setpoints, finite differences; J·qd {x['cmd_jacobian_peak_m_s']:.3f} "
                "m/s; planned "
                f"{x['duration_s']:.3f} s; {x['outcome']}",
                f">= {PAPER_SPEED_M_S:g} m/s (paper)",
                met(x["cmd_peak_m_s"] >= PAPER_SPEED_M_S * 0.995),
            ),
            (
                f"speed_scale {key}: peak measured end-point speed",
                f"{x['meas_peak_m_s']:.3f} m/s",
                "",
                f"FK of the measured joints over the state stamps, {SMOOTH}-sample moving average; "
                "raw "
                f"{x['meas_raw_peak_m_s']:.3f} m/s; from the drives' velocities (J·qd) "
                f"{x['meas_drive_velocity_peak_m_s']:.3f} m/s; state interval p50 "
                f"{fmt(x['state_dt_ms_p50'])} ms, "
                f"max {fmt(x['state_dt_ms_max'])} ms",
                f">= {PAPER_SPEED_M_S:g} m/s (paper)",
                met(x["meas_peak_m_s"] >= PAPER_SPEED_M_S * 0.995 and not x["faulted"]),
            ),
        ]
    return rows


def _hold_rows(r: dict) -> list[tuple[str, ...]]:
    if "err_rms_mm" not in r:
        return [("hold_pose", "n/a", "", r.get("outcome", "not run"), "", "")]
    return [
        _info(
            f"world error of the end point after the first {TRANSIENT_S:g} s, RMS",
            _mm(r["err_rms_mm"]),
            f"median {_mm(r['err_p50_mm'])}, max {_mm(r['err_max_mm'])}; {r['states']:.0f} states",
            _mm(r["err_p99_mm"]),
        ),
        _info(
            f"  the transient (first {TRANSIENT_S:g} s, carriages reaching {BASE_SPEED_M_S:g} "
            "m/s), max",
            _mm(r["transient_max_mm"]),
            "",
        ),
        _info(
            "  the same from the setpoints (the plan itself), RMS",
            _mm(r["cmd_err_rms_mm"]),
            f"max {_mm(r['cmd_err_max_mm'])}",
            _mm(r["cmd_err_p99_mm"]),
        ),
        _info(
            "hold duration",
            f"{r['hold_s']:.2f} s",
            f"slider1 {r['slider1_start_m'] * 1e3:.0f} -> "
            f"{r['slider1_end_m'] * 1e3:.0f} mm; first hold_time_left {r['time_left_first_s']:.2f} "
            "s",
        ),
        _info(
            "final status",
            r["state"],
            f"reason {r['reason'] or '-'}; faults: {'; '.join(r['faults']) or 'none'}",
        ),
    ]


def rows(r: dict) -> list[tuple[str, ...]]:
    table = {
        "tracking": _tracking_rows,
        "target_latency": _latency_rows,
        "peak_speed": _speed_rows,
        "hold_pose": _hold_rows,
    }[r["case"]]
    return table(r) + _common_rows(r)
