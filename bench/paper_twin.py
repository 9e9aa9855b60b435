"""The paper's experiments on the MuJoCo twin against the `axes` physics, side by side (issue 15
item 5), in simulated time (bench/paper_sim.py: the trajectory's Executor, the bridge's
controller and CAN interface, the simulated drives stepping the physics; no wall clock).

* Tracking: a linear goal from A (300, 200, 400) mm to B (580, 200, 400) mm, the tool approaching
  along +y (bench/trajectory's pose), at speed_scale 1.0 and 0.3, with 0 and 3 kg on the twin
  (the `axes` physics has no payload: one run per speed). The RMSE, p99 and max of the end point
  off the segment while the goal streams, the end point taken two ways: FK of the measured joints
  (the encoders: what the stack and the paper's 0.38 mm can see) and, on the twin, its tool site
  (where the tool really is, through the linkage's soft constraints); "off the line" is the
  distance to the line through A and B (the vertical part of it too), a run past B is reported
  apart. Also the peak end-point speed (the fastest straight move here: this one at 1.0).
* Static sag: holding A before the goal (0.4 s after enabling) and B 1.6 s after it, the end
  point's offset from the commanded point, per physics and payload; and the offset 0.4 s after
  the goal (the carriages' PID running on past B).

`python -m bench.paper_twin [--json FILE]`; figure docs/figures/twin_tracking.png. The torque
each motor needs over the workspace against its rated torque is bench/twin_statics.py's map.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

import numpy as np

from bench._util import cli
from bench.paper_sim import KIN, LockstepBridge, end_point
from bench.trajectory.harness import TOOL, A, B
from common.config import JOINT_NAMES
from common.messages import MotionGoal
from hybrid_arm.kinematics.rotations import matrix_to_quat
from services.trajectory.config import load_trajectory_config
from services.trajectory.executor import Executor

log = logging.getLogger("bench.paper_twin")
FIGURE = Path(__file__).resolve().parents[1] / "docs" / "figures" / "twin_tracking.png"
SPEEDS = (1.0, 0.3)
PAYLOADS_KG = (0.0, 3.0)
PAPER_RMSE_MM = 0.38
SETTLE_S = 0.4  # held before the goal (the sag at A is read then) and after it (overshoot)
HOLD_B_S = 1.6  # then held on at B until the sag there is read
MAX_GOAL_S = 5.0


@dataclasses.dataclass
class Trace:
    t: list = dataclasses.field(default_factory=list)
    fk: list = dataclasses.field(default_factory=list)  # FK of the measured joints (m)
    site: list = dataclasses.field(default_factory=list)  # the twin's tool site (m)

    def add(self, bridge: LockstepBridge, t_s: float) -> None:
        self.t.append(t_s)
        self.fk.append(end_point(bridge.measured))
        self.site.append(bridge.tool_point())

    def arrays(self):
        return np.array(self.t), np.array(self.fk), np.array(self.site)


def _hold(bridge: LockstepBridge, ex: Executor, seconds: float) -> None:
    for _ in range(int(seconds / bridge.dt_s)):
        _step(bridge, ex)


def _step(bridge: LockstepBridge, ex: Executor):
    now = bridge.now_ns
    ex.on_joint_state(bridge.joint_state(), now)
    sp = ex.tick(now)
    if sp is not None:
        refused = bridge.push(sp.stamp_ns, sp.seq, sp.position, sp.velocity)
        if refused is not None:
            raise RuntimeError(f"setpoint refused: {refused}")
    bridge.cycle()
    return sp


def _sag_mm(bridge: LockstepBridge, target: np.ndarray) -> dict:
    """The end point held at `target` (m): its offset, by the encoders and by the twin."""
    return {
        "fk_mm": float(np.linalg.norm(end_point(bridge.measured) - target) * 1e3),
        "site_mm": float(np.linalg.norm(bridge.tool_point() - target) * 1e3),
        "site_dz_mm": float((bridge.tool_point() - target)[2] * 1e3),
    }


def line_run(
    physics: str, speed: float, payload_kg: float, a: np.ndarray = A, b: np.ndarray = B
) -> tuple[dict, dict]:
    """One straight run from a to b: (numbers, series to plot)."""
    qa = KIN.ik_pose(a, TOOL).joints[0]
    config = dataclasses.replace(load_trajectory_config(), supervisor_required=False)
    cpu0 = time.process_time()
    with LockstepBridge(physics, payload_kg, dict(zip(JOINT_NAMES, qa.tolist()))) as bridge:
        ex = Executor(KIN, config)
        bridge.enable()
        _hold(bridge, ex, SETTLE_S)
        sag_a = _sag_mm(bridge, a)
        quat = [float(v) for v in matrix_to_quat(TOOL)]
        goal = MotionGoal(type="linear", position=b.tolist(), orientation=quat, speed_scale=speed)
        ex.on_joint_state(bridge.joint_state(), bridge.now_ns)
        reply = ex.submit(goal, bridge.now_ns)
        if not reply.goal_id:
            raise RuntimeError(f"the linear goal was refused: {reply.reason} {reply.message}")
        trace = Trace()
        t0 = bridge.now_ns
        for _ in range(int(MAX_GOAL_S / bridge.dt_s)):
            _step(bridge, ex)
            trace.add(bridge, (bridge.now_ns - t0) / 1e9)
            if ex.motion is None:
                break
        _hold(bridge, ex, SETTLE_S)
        after_goal = _sag_mm(bridge, b)
        _hold(bridge, ex, HOLD_B_S - SETTLE_S)
        sag_b = _sag_mm(bridge, b)
        faults = [f.code for f in bridge.faults]
        cycles = bridge.cycles
    t, fk, site = trace.arrays()
    out = {
        "physics": physics,
        "speed_scale": speed,
        "payload_kg": payload_kg if physics == "twin" else 0.0,
        "duration_s": float(reply.duration or 0.0),
        "faults": faults,
        "cpu_s": time.process_time() - cpu0,
        "cycles": float(cycles),
        "sag_a": sag_a,
        "sag_b": sag_b,
        "after_goal": after_goal,  # SETTLE_S after the goal ended: the carriages' overshoot
        "end_error_mm": float(np.linalg.norm(fk[-1] - b) * 1e3),  # as the goal ends
        "length_m": float(np.linalg.norm(b - a)),
    }
    series = {"t": t}
    along = (b - a) / np.linalg.norm(b - a)
    for name, p in (("fk", fk), ("site", site)):
        off = (p - a) - np.outer((p - a) @ along, along)  # off the line, not along it
        dev = np.linalg.norm(off, axis=1) * 1e3
        out[f"{name}_rmse_z_mm"] = float(np.sqrt(np.mean(off[:, 2] ** 2)) * 1e3)
        out[f"{name}_past_b_mm"] = float(max(0.0, ((p - b) @ along).max()) * 1e3)
        v = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)
        out[f"{name}_rmse_mm"] = float(np.sqrt(np.mean(dev**2)))
        out[f"{name}_p99_mm"] = float(np.percentile(dev, 99))
        out[f"{name}_max_mm"] = float(dev.max())
        out[f"{name}_peak_speed_m_s"] = float(v.max())
        series[name] = dev
    return out, series


def run() -> dict:
    logging.getLogger("canopen").setLevel(logging.WARNING)
    cases = [("axes", s, 0.0) for s in SPEEDS]
    cases += [("twin", s, kg) for s in SPEEDS for kg in PAYLOADS_KG]
    out: dict = {"runs": [], "paper_rmse_mm": PAPER_RMSE_MM}
    series = {}
    for physics, speed, kg in cases:
        numbers, s = line_run(physics, speed, kg)
        label = f"{physics} s={speed:g}" + (f" {kg:g} kg" if physics == "twin" else "")
        log.info(
            "%s: RMSE %.4f mm (FK) %.4f mm (site), peak %.2f m/s, faults %s, %.0f s CPU",
            label,
            numbers["fk_rmse_mm"],
            numbers["site_rmse_mm"],
            numbers["fk_peak_speed_m_s"],
            numbers["faults"],
            numbers["cpu_s"],
        )
        out["runs"].append(numbers)
        series[label] = s
    out["figure"] = _plot(series)
    out["fastest"] = fastest()
    return out


def fastest() -> list[dict]:
    """The fastest straight move: bench/trajectory's peak-speed case (a linear goal along the
    rail at full speed from (250, 200, 400) mm to the farthest end the planner takes), 3 kg."""
    from bench.trajectory.harness import RAIL_START
    from bench.trajectory.peak_speed import rail_end

    q0 = KIN.ik_pose(RAIL_START, TOOL).joints[0]
    end, _ = rail_end(KIN, q0, 1.0)
    runs = []
    for physics in ("axes", "twin"):
        numbers, _ = line_run(physics, 1.0, 3.0, RAIL_START, end)
        log.info(
            "fastest on %s: %.0f mm in %.2f s, peak %.2f m/s (FK), off the line %.3f mm RMSE",
            physics,
            numbers["length_m"] * 1e3,
            numbers["duration_s"],
            numbers["fk_peak_speed_m_s"],
            numbers["fk_rmse_mm"],
        )
        runs.append(numbers)
    return runs


def _plot(series: dict) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    for ax, physics in zip(axes, ("axes", "twin")):
        for label, s in series.items():
            if label.startswith(physics):
                ax.plot(s["t"], s["fk"], label=f"{label} (FK of encoders)")
                if physics == "twin":
                    ax.plot(s["t"], s["site"], ":", label=f"{label} (tool site)")
        ax.set_title(f"A -> B on the {physics} physics")
        ax.set_xlabel("time since the goal (s)")
        ax.axhline(PAPER_RMSE_MM, color="k", lw=0.8, ls="--", label="paper's RMSE 0.38 mm")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("end point off the line A-B (mm)")
    fig.suptitle("The paper's straight line, in simulated time (bench/paper_twin.py)")
    fig.tight_layout()
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=110)
    plt.close(fig)
    return str(FIGURE.relative_to(FIGURE.parents[2]))


if __name__ == "__main__":
    cli(run, "bench.paper_twin")
