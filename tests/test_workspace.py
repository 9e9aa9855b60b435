"""Monte Carlo workspace: metrics on known solids, the three arms' samplers, `armctl workspace`."""

import json
import math

import numpy as np
import pytest

from armctl.cli import build_parser
from armctl.workspace_cmd import VIEWS, run_workspace
from common.errors import ArmError
from hybrid_arm.kinematics import workspace as ws
from hybrid_arm.kinematics.core import ArmKinematics

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def kin(model):
    return ArmKinematics(model)


def uniform_ball(n: int, radius: float, rng: np.random.Generator) -> np.ndarray:
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return direction * radius * np.cbrt(rng.uniform(0, 1, (n, 1)))


def uniform_box(n: int, upper, rng: np.random.Generator, lower=(0.0, 0.0, 0.0)) -> np.ndarray:
    return rng.uniform(lower, upper, size=(n, 3))


# ---------------------------------------------------------------------- metrics on known solids


def test_voxel_volume_of_a_ball_approaches_its_volume_as_the_voxel_shrinks():
    r = 0.1
    true = 4 / 3 * math.pi * r**3
    points = uniform_ball(400_000, r, np.random.default_rng(1))  # ~12 samples per r/20 voxel
    coarse = ws.voxel_volume(points, r / 10) / true - 1
    fine = ws.voxel_volume(points, r / 20) / true - 1
    assert abs(fine) < 0.08  # boundary voxels count whole: about +2 voxel/r at most
    assert abs(fine) < abs(coarse)


def test_voxel_volume_leaves_the_gap_between_two_cubes_empty():
    rng = np.random.default_rng(2)
    edge = 0.125  # binary-exact, so the cubes sit exactly on voxel faces
    cubes = np.concatenate(
        [
            uniform_box(20_000, (0.5, 0.5, 0.5), rng),
            uniform_box(20_000, (1.5, 0.5, 0.5), rng, lower=(1.0, 0.0, 0.0)),
        ]
    )
    assert ws.voxel_volume(cubes, edge) == pytest.approx(2 * 0.5**3)  # a convex hull: 1.5 * 0.25


def test_cross_section_is_the_largest_vertical_slice_in_either_direction():
    rng = np.random.default_rng(3)
    long_in_x = uniform_box(20_000, (1.0, 0.5, 0.25), rng)
    long_in_y = long_in_x[:, [1, 0, 2]]
    for box in (long_in_x, long_in_y):
        assert ws.max_vertical_cross_section(box, 0.125) == pytest.approx(1.0 * 0.25)


def test_horizontal_radius_is_from_the_z_axis_or_perpendicular_to_the_rail():
    points = np.array([[3.0, 4.0, 7.0], [-1.0, 0.5, 0.0]])
    assert ws.max_horizontal_radius(points) == pytest.approx(5.0)
    assert ws.max_horizontal_radius(points, rail_y=1.0) == pytest.approx(3.0)


def test_metrics_report_the_envelope_and_the_sample_count():
    rng = np.random.default_rng(4)
    m = ws.workspace_metrics(
        uniform_box(10_000, (0.4, 0.3, 0.2), rng, lower=(-0.1, 0.0, 0.1)), 0.05
    )
    assert m.n_points == 10_000
    np.testing.assert_allclose(m.lower_m, (-0.1, 0.0, 0.1), atol=2e-3)
    np.testing.assert_allclose(m.upper_m, (0.4, 0.3, 0.2), atol=2e-3)


# ---------------------------------------------------------------------- the three arms


def test_hybrid_samples_respect_limits_and_carriage_constraints_and_cover_them(kin):
    joints = ws.sample_hybrid_joints(kin, 50_000, np.random.default_rng(5))
    assert joints.shape == (50_000, 6)
    assert kin.within_limits(joints).all()
    spacing = joints[:, 1] - joints[:, 0]
    assert spacing.min() == pytest.approx(kin.model.min_carriage_spacing_m, abs=5e-3)
    assert spacing.max() == pytest.approx(kin.model.max_carriage_spacing_m, abs=5e-3)
    # slider2 can only come as close to the home end as slider1 lets it, and vice versa
    feasible_lower = kin.lower + [0, kin.model.min_carriage_spacing_m, 0, 0, 0, 0]
    feasible_upper = kin.upper - [kin.model.min_carriage_spacing_m, 0, 0, 0, 0, 0]
    np.testing.assert_allclose(joints.min(axis=0), feasible_lower, atol=0.02)
    np.testing.assert_allclose(joints.max(axis=0), feasible_upper, atol=0.02)


def test_hybrid_chunks_add_up_to_the_requested_finite_points(kin):
    chunks = list(ws.hybrid_point_chunks(kin, 25_000, np.random.default_rng(6), chunk=10_000))
    assert [len(c) for c in chunks] == [10_000, 10_000, 5_000]
    assert all(np.isfinite(c).all() for c in chunks)


def test_hybrid_radius_perpendicular_to_the_rail_reaches_the_serial_links(kin, model):
    points = np.concatenate(list(ws.hybrid_point_chunks(kin, 100_000, np.random.default_rng(7))))
    links = model.d2_m + model.d3_m + model.d4_m
    radius = ws.max_horizontal_radius(points, rail_y=model.e4_m)
    assert 0.98 * links <= radius <= links + 1e-12


def test_ur3_zero_pose_matches_its_dh_parameters_by_hand():
    # All joints zero: the arm lies straight out along -x, with d4 and d6 offsetting along -y.
    d1, a2, a3, d4, d5, d6 = 0.1519, -0.24365, -0.21325, 0.11235, 0.08535, 0.0819
    np.testing.assert_allclose(
        ws.ur3_flange_positions(np.zeros(6))[0], [a2 + a3, -(d4 + d6), d1 - d5], atol=1e-12
    )


def test_ur3_sampled_radius_approaches_its_reach_from_below():
    # The flange's horizontal reach: shoulder-to-wrist stretched out horizontally, d5 and d6
    # turned for the most radius; d6 splits into a part along the arm and a part along d4.
    a, d4, d5, d6 = 0.24365 + 0.21325, 0.11235, 0.08535, 0.0819
    beta = np.linspace(0, math.pi, 100_001)
    reach = np.hypot(a + np.hypot(d5, d6 * np.sin(beta)), d4 + d6 * np.cos(beta)).max()
    assert reach < a + d4 + d5 + d6  # sum of the link lengths
    points = np.concatenate(list(ws.ur3_point_chunks(100_000, np.random.default_rng(8))))
    assert reach - 0.01 <= ws.max_horizontal_radius(points) <= reach + 1e-9


def test_irb360_points_fill_its_published_cylinder():
    points = np.concatenate(list(ws.irb360_point_chunks(200_000, np.random.default_rng(9))))
    radius = ws.IRB360_800_DIAMETER_M / 2
    m = ws.workspace_metrics(points, 0.02)
    assert m.max_horizontal_radius_m == pytest.approx(radius, abs=2e-3)
    assert m.lower_m[2] >= -ws.IRB360_800_HEIGHT_M and m.upper_m[2] <= 0.0
    assert m.volume_m3 == pytest.approx(math.pi * radius**2 * ws.IRB360_800_HEIGHT_M, rel=0.08)


# ---------------------------------------------------------------------- armctl workspace


def workspace_args(tmp_path, *extra):
    return build_parser().parse_args(
        ["workspace", "--samples", "20000", "--out", str(tmp_path), *extra]
    )


def table_row(text: str, label: str) -> list[str]:
    line = next(ln for ln in text.splitlines() if ln.strip().startswith(label))
    return line.strip()[len(label) :].split()


def test_cli_prints_table_ii_beside_the_measured_values_and_writes_the_views(tmp_path, capsys):
    assert run_workspace(workspace_args(tmp_path / "figs")) == 0
    out = capsys.readouterr().out
    # columns: ours measured, ours paper, UR3 measured, UR3 paper, IRB measured, IRB paper
    assert table_row(out, "Radius [mm]")[1::2] == ["574", "500", "480"]
    assert table_row(out, "Cross-section [mm^2]")[1::2] == ["6e5", "4e5", "1e5"]
    assert table_row(out, "Volume [mm^3]")[1::2] == ["1.4e9", "5e8", "1e8"]
    assert "voxel edge 20 mm" in out
    for file_name, *_ in VIEWS:
        path = tmp_path / "figs" / file_name
        assert path.read_bytes()[:8] == PNG_MAGIC and path.stat().st_size > 10_000
        assert f"wrote {path}" in out


def test_cli_json_has_the_si_metrics_matching_the_table(tmp_path, capsys):
    assert run_workspace(workspace_args(tmp_path, "--json", "--voxel", "25")) == 0
    reply = json.loads(capsys.readouterr().out)
    assert reply["voxel_m"] == pytest.approx(0.025) and reply["samples_per_arm"] == 20_000
    assert set(reply["arms"]) == {"ours", "ur3", "irb360"}
    ours = reply["arms"]["ours"]
    assert ours["paper"]["max_horizontal_radius_m"] == pytest.approx(0.574)
    assert 0 < ours["volume_m3_half_samples"] <= ours["volume_m3"]
    assert ours["lower_m"][0] < ours["upper_m"][0]

    run_workspace(workspace_args(tmp_path))  # same seed, as a table
    shown = table_row(capsys.readouterr().out, "Radius [mm]")[0]
    assert shown == f"{ours['max_horizontal_radius_m'] * 1000:.0f}"


@pytest.mark.parametrize("flag, value", [("--samples", "0"), ("--voxel", "0")])
def test_cli_refuses_empty_runs(tmp_path, flag, value):
    with pytest.raises(ArmError, match=flag):
        run_workspace(workspace_args(tmp_path, flag, value))  # the last --samples wins
    assert not list(tmp_path.iterdir())
