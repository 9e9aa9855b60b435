"""The torque each motor needs to hold the arm with 3 kg, over the workspace, against its rated
torque (issue 15): where the arm would overload.

Statics on the twin (`Twin.static_motor_torques`: gravity through the closed linkage by virtual
work, checked against a PID hold in tests/test_twin.py). Two views:

* a map over the split (carriage spacing: the platform's height) and joint 3's pitch (0: the
  tool hangs down, pi/2: straight out), joints 1, 2, 4 at zero, the carriages centred on the rail:
  docs/figures/twin_torque_map.png, one panel per motor, |torque| / rated, the rated line drawn;
* random poses over the whole joint space (within limits and carriage spacing): the share of
  poses where each motor needs more than its rated torque, and the worst.

No "sag" figure: the twin's bodies are rigid; what sags in it is only the closed chain's and the
brakes' constraint softness (~10 um), which says nothing about the real arm's deflection.

`python -m bench.twin_statics [--json FILE]`.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from bench._util import SEED, cli, random_joints
from common.config import JOINT_NAMES, load_arm_model
from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.model.dynamics import load_dynamics
from hybrid_arm.model.twin import Twin

log = logging.getLogger("bench.twin_statics")
FIGURE = Path(__file__).resolve().parents[1] / "docs" / "figures" / "twin_torque_map.png"
PAYLOAD_KG = 3.0
GRID = 60
SAMPLES = 20000


def _ratio(twin: Twin, rated: np.ndarray, joints) -> np.ndarray:
    return np.abs(twin.static_motor_torques(joints)) / rated


def _map(twin: Twin, arm, rated):
    spacing = np.linspace(arm.min_carriage_spacing_m, arm.max_carriage_spacing_m, GRID)
    pitch = np.linspace(0.0, np.pi / 2, GRID)
    mid = arm.rail_length_m / 2
    out = np.zeros((6, GRID, GRID))
    for i, s in enumerate(spacing):
        for j, p in enumerate(pitch):
            out[:, j, i] = _ratio(twin, rated, (mid - s / 2, mid + s / 2, 0.0, 0.0, p, 0.0))
    return spacing, pitch, out


def _plot(spacing, pitch, ratio) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), sharex=True, sharey=True)
    extent = (spacing[0] * 1e3, spacing[-1] * 1e3, 0, 90)
    top = max(1.2, float(ratio.max()))
    for k, ax in enumerate(axes.flat):
        image = ax.imshow(
            ratio[k], origin="lower", aspect="auto", extent=extent, vmin=0, vmax=top, cmap="magma"
        )
        if ratio[k].max() >= 1.0:
            ax.contour(spacing * 1e3, np.degrees(pitch), ratio[k], levels=[1.0], colors="cyan")
        ax.set_title(f"{JOINT_NAMES[k]}: max {ratio[k].max():.2f} x rated")
        if k >= 3:
            ax.set_xlabel("carriage spacing (mm)")
        if k % 3 == 0:
            ax.set_ylabel("joint 3 pitch (deg): 0 down, 90 out")
    fig.colorbar(image, ax=axes, label="|static motor torque| / rated (cyan line: 1)")
    fig.suptitle(
        f"Torque to hold the arm with {PAYLOAD_KG:g} kg (twin statics; joints 1, 2, 4 "
        "at 0; a wider spacing lowers the platform)"
    )
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=100)
    plt.close(fig)


def run() -> dict:
    arm = load_arm_model()
    dyn = load_dynamics(arm).with_payload(PAYLOAD_KG)
    twin = Twin(arm, dyn)
    rated = np.array([dyn.axes[n].rated_torque_nm for n in JOINT_NAMES])
    spacing, pitch, ratio = _map(twin, arm, rated)
    _plot(spacing, pitch, ratio)
    joints = random_joints(ArmKinematics(arm), SAMPLES, np.random.default_rng(SEED))
    sampled = np.array([_ratio(twin, rated, q) for q in joints])
    worst = sampled.argmax(axis=0)
    result = dict(payload_kg=PAYLOAD_KG, figure=str(FIGURE.name), samples=SAMPLES)
    for k, name in enumerate(JOINT_NAMES):
        result[f"{name}_map_max_ratio"] = float(ratio[k].max())
        result[f"{name}_over_rated_share"] = float((sampled[:, k] > 1.0).mean())
        result[f"{name}_worst_ratio"] = float(sampled[worst[k], k])
        result[f"{name}_worst_pose"] = [round(float(v), 3) for v in joints[worst[k]]]
    for key, value in result.items():
        log.info("%s = %s", key, value)
    return result


if __name__ == "__main__":
    cli(run, "bench.twin_statics")
