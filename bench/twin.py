"""The physics twin's cost (issue 15): per 2 ms bridge cycle, and stepped alone.

* Per cycle: what a bridge cycle with the twin would pay for its physics: six motor torques in
  (a PD hold of a moving target, computed outside the timing), 4 steps at 2 kHz, the state and
  the contacts out. Baseline in the same run: the `axes` physics (six `AxisPhysics.step` of the
  simulated drives, 8 sub-steps each) for the same cycle; and the drives' path on the twin
  (six `TwinAxis.step`, each drive's loop closed at 2 kHz on one `SharedTwin`).
* Stepped alone: `Twin.step` (Python glue per step) against `mujoco.mj_step` in a bare loop on
  the same model, and against `mujoco.rollout` (the loop in C), in steps per second (wall and
  this thread's CPU; `rollout` runs in the calling thread with one MjData).

`python -m bench.twin [--json FILE]`.
"""

from __future__ import annotations

import logging
import math
import time

import mujoco
import numpy as np
from mujoco import rollout

from bench._util import cli, stats_us
from common.config import JOINT_NAMES, load_arm_model
from hybrid_arm.model.dynamics import load_dynamics
from hybrid_arm.model.twin import Twin
from services.motor_bridge.config import load_bridge_config
from services.motor_bridge.sim.physics import AxisParams, AxisPhysics, Drive
from services.motor_bridge.sim.twin import SharedTwin, TwinAxis

log = logging.getLogger("bench.twin")
CYCLE_S = 0.002
CYCLES = 5000
STEPS = 4000
REPEATS = 5
START = np.array([0.40, 0.80, 0.0, 0.0, 0.0, 0.0])


def _target(k: int) -> np.ndarray:
    """A slow sweep of every axis around the start pose (contacts stay away)."""
    phase = 2 * math.pi * k * CYCLE_S / 4.0
    return START + np.array([0.05, -0.05, 0.5, -0.5, 0.4, 1.0]) * math.sin(phase)


def _twin_cycles(twin: Twin) -> tuple[list[int], int]:
    gear = np.array([twin.dyn.axes[n].motor_rad_per_unit for n in JOINT_NAMES])
    kp = np.array([9000.0, 9000.0, 180.0, 90.0, 45.0, 5.4])
    kd = np.array([420.0, 420.0, 8.4, 4.2, 2.1, 0.25])
    twin.set_enabled(True)
    samples, cpu, contacts = [], [], 0
    state = twin.state()
    for k in range(1, CYCLES + 1):
        torques = (kp * (_target(k) - state.positions) - kd * state.velocities) / gear
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        twin.command(torques)
        twin.advance(k * CYCLE_S)
        state = twin.state()
        contacts += len(twin.contacts())
        cpu.append(time.thread_time_ns() - c0)
        samples.append(time.perf_counter_ns() - t0)
    return samples, cpu, contacts


def _params() -> list[AxisParams]:
    config = load_bridge_config()
    out = []
    for name in JOINT_NAMES:
        axis, sim = config.axes[name], config.sim.axes[name]
        out.append(
            AxisParams(
                inertia=sim.inertia,
                viscous=sim.viscous,
                coulomb=sim.coulomb,
                max_force=sim.max_force,
                bandwidth_hz=sim.position_bandwidth_hz,
                backlash=sim.backlash,
                counts_per_unit=axis.counts_per_unit,
                max_velocity=10.0,
                quick_stop_decel=10.0,
            )
        )
    return out


def _axes_cycles(twin: Twin | None = None) -> tuple[list[int], list[int]]:
    """Six drives' physics stepped for one cycle each, as the SYNC handlers step them: the
    `axes` physics, or (with `twin`) six TwinAxis on one SharedTwin, the drives' own loops
    closed at 2 kHz on it."""
    if twin is None:
        axes = [
            AxisPhysics(p, CYCLE_S, seed=n, position=q)
            for p, n, q in zip(_params(), JOINT_NAMES, START)
        ]
    else:
        shared = SharedTwin(twin, CYCLE_S)
        axes = [TwinAxis(n, p, CYCLE_S, shared) for p, n in zip(_params(), JOINT_NAMES)]
    samples, cpu = [], []
    for k in range(1, CYCLES + 1):
        target = _target(k)
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        for axis, q in zip(axes, target):
            axis.step(Drive.POSITION, q)
        cpu.append(time.thread_time_ns() - c0)
        samples.append(time.perf_counter_ns() - t0)
    return samples, cpu


def _steps_per_s(fn, steps: int) -> tuple[float, float]:
    """(steps per wall second, steps per CPU second of this thread): on a shared machine the
    CPU figure is the one that says what the code costs."""
    t0, c0 = time.perf_counter(), time.thread_time()
    fn(steps)
    return steps / (time.perf_counter() - t0), steps / (time.thread_time() - c0)


def _stepped_alone(arm, dyn) -> dict:
    """Each way of stepping from the same state (the arm enabled at START with its holding
    torques, so it stands still), REPEATS times; the median rate of each."""
    twin = Twin(arm, dyn, joints=START)
    twin.set_enabled(True)
    hold = _holding_torques(twin)
    model, data = twin.model, twin.data
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, state0, spec)
    control = np.broadcast_to(hold, (1, STEPS, model.nu)).copy()

    def bare(n):
        for _ in range(n):
            mujoco.mj_step(model, data)

    ways = dict(
        twin_step=twin.step,
        mj_step_loop=bare,
        rollout=lambda n: rollout.rollout(model, data, state0[None], control),
    )
    rates = {}
    for name, fn in ways.items():
        runs = []
        for _ in range(REPEATS):
            mujoco.mj_setState(model, data, state0, spec)
            twin.command(hold)
            runs.append(_steps_per_s(fn, STEPS))
        rates[name] = np.median(runs, axis=0)
    braked = Twin(arm, dyn, joints=START)  # disabled: the brakes' slip check
    rates["twin_step_braked"] = _steps_per_s(braked.step, STEPS)
    return {
        f"{k}{suffix}": float(v[i])
        for k, v in rates.items()
        for i, suffix in ((0, ""), (1, "_cpu"))
    }


def _holding_torques(twin: Twin) -> np.ndarray:
    """The motor torques that hold the arm at rest where it stands (from a 1 s PD-I hold)."""
    gear = np.array([twin.dyn.axes[n].motor_rad_per_unit for n in JOINT_NAMES])
    target = twin.state().positions
    kp = np.array([9000.0, 9000.0, 180.0, 90.0, 45.0, 5.4])
    kd, ki = kp / 20, kp * 5
    integral = np.zeros(6)
    for _ in range(2000):
        s = twin.state()
        integral += (target - s.positions) * twin.timestep_s
        twin.command((kp * (target - s.positions) + ki * integral - kd * s.velocities) / gear)
        twin.step()
    return twin.state().motor_torques_nm


def run() -> dict:
    arm = load_arm_model()
    dyn = load_dynamics(arm)
    twin_samples, twin_cpu, contacts = _twin_cycles(Twin(arm, dyn, joints=START))
    axes_samples, axes_cpu = _axes_cycles()
    drives_samples, drives_cpu = _axes_cycles(Twin(arm, dyn, joints=START))
    alone = _stepped_alone(arm, dyn)
    twin_med, twin_p99 = stats_us(twin_samples)
    axes_med, axes_p99 = stats_us(axes_samples)
    result = dict(
        cycles=CYCLES,
        twin_cycle_median_us=twin_med,
        twin_cycle_p99_us=twin_p99,
        twin_cycle_max_us=max(twin_samples) / 1e3,
        contacts_seen=contacts,
        twin_cycle_cpu_median_us=stats_us(twin_cpu)[0],
        twin_cycle_cpu_p99_us=stats_us(twin_cpu)[1],
        axes_cycle_median_us=axes_med,
        axes_cycle_p99_us=axes_p99,
        axes_cycle_cpu_median_us=stats_us(axes_cpu)[0],
        axes_cycle_cpu_p99_us=stats_us(axes_cpu)[1],
        twin_drives_cycle_median_us=stats_us(drives_samples)[0],
        twin_drives_cycle_p99_us=stats_us(drives_samples)[1],
        twin_drives_cycle_cpu_median_us=stats_us(drives_cpu)[0],
        twin_drives_cycle_cpu_p99_us=stats_us(drives_cpu)[1],
        ratio_median=twin_med / axes_med,
        ratio_p99=twin_p99 / axes_p99,
        budget_share_median=twin_med / (CYCLE_S * 1e6),
        **{f"steps_per_s_{k}": v for k, v in alone.items()},
    )
    for key, value in result.items():
        log.info("%s = %s", key, f"{value:,.3f}" if isinstance(value, float) else value)
    return result


if __name__ == "__main__":
    cli(run, "bench.twin")
