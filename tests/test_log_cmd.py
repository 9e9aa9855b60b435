"""`armctl log info|recover|plot|export-foxglove` on real MCAP files written with LogWriter from
real messages: a short straight-line move, the measured joints following the setpoints."""

from __future__ import annotations

import importlib.util
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from common.mcaplog import LogWriter, is_complete, read_log, read_metadata, read_schemas
from common.messages import AliveEvent, JointCommand, JointState, ModeState
from common.schemas import schema_for
from tests.conftest import run_armctl

T0_NS = 1_700_000_000_000_000_000
PERIOD_NS = 2_000_000  # the bridge's 500 Hz
LEAD_NS = 10_000_000  # setpoints are stamped for when the arm should be there
LAG_S = 0.004  # the measured joints trail the plan
MOVE_S = 0.8
TRAVEL_M = 0.1  # both carriages together: the end point moves along x
START = np.array([0.1518, 0.7423, *np.radians([-156.8, -113.2, 90.0, 0.0])])  # the paper's point A
MODE_EVERY = 100  # cycles between arm/mode messages (5 Hz)


def planned(t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Smoothstep from START over MOVE_S: position, velocity."""
    s = min(max(t_s / MOVE_S, 0.0), 1.0)
    direction = np.array([TRAVEL_M, TRAVEL_M, 0, 0, 0, 0])
    return START + direction * s * s * (3 - 2 * s), direction * 6 * s * (1 - s) / MOVE_S


@dataclass
class Written:
    root: str
    metadata: dict
    # (topic, log_time_ns, publish_time_ns, data, sequence)
    messages: list = field(default_factory=list)
    offsets: list = field(default_factory=list)  # bytes written at each flush

    def counts(self, upto: int | None = None) -> dict[str, int]:
        out: dict[str, int] = {}
        for topic, *_ in self.messages[:upto]:
            out[topic] = out.get(topic, 0) + 1
        return out


def write_move(
    path: Path,
    cycles: int = 500,
    root: str = "arm",
    flush_every: int | None = None,
    joints: bool = True,
) -> Written:
    metadata = {"recorder": {"root": root, "host": "test"}, "arm_model": {"d1_m": "0.393"}}
    done = Written(root, metadata)
    writer = LogWriter(path, metadata)

    def put(key: str, message, log_time_ns: int, sequence: int = 0) -> None:
        name = type(message).__name__
        writer.write(
            key, name, schema_for(name), message.to_bytes(), log_time_ns, message.stamp_ns, sequence
        )
        done.messages.append((key, log_time_ns, message.stamp_ns, message.to_bytes(), sequence))

    alive = AliveEvent(stamp_ns=T0_NS, key=f"{root}/alive/kinematics", alive=True)
    put(f"{root}/alive/kinematics", alive, T0_NS)
    for k in range(cycles):
        now_ns = T0_NS + k * PERIOD_NS
        if joints:
            position, velocity = planned((now_ns + LEAD_NS - T0_NS) / 1e9)
            put(
                f"{root}/cmd/joints",
                JointCommand(
                    stamp_ns=now_ns + LEAD_NS,
                    seq=k,
                    position=tuple(position),
                    velocity=tuple(velocity),
                ),
                now_ns,
                k,
            )
            position, velocity = planned(k * PERIOD_NS / 1e9 - LAG_S)
            put(
                f"{root}/state/joints",
                JointState(
                    stamp_ns=now_ns,
                    cycle=k,
                    position=tuple(position),
                    velocity=tuple(velocity),
                    effort=(0.0,) * 6,
                    drive_state=("OPERATION ENABLED",) * 6,
                ),
                now_ns,
                k,
            )
        if k % MODE_EVERY == 0:
            put(f"{root}/mode", ModeState(stamp_ns=now_ns, mode="MOVING", since_ns=T0_NS), now_ns)
        if flush_every and (k + 1) % flush_every == 0:
            writer.flush()
            done.offsets.append((len(done.messages), writer.bytes_written))
    writer.close()
    return done


def cut_inside_last_chunk(full: Path, cut: Path, written: Written) -> int:
    """Copy `full` up to the middle of the bytes its last flush wrote (a writer killed while
    writing its last chunk); returns how many messages the complete chunks before it hold."""
    (kept, start), (_, end) = written.offsets[-2], written.offsets[-1]
    cut.write_bytes(full.read_bytes()[: start + (end - start) // 2])
    return kept


def info(path: Path) -> dict:
    done = run_armctl("log", "info", str(path), "--json")
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_info_reports_counts_rates_span_and_metadata(tmp_path):
    path = tmp_path / "move.mcap"
    written = write_move(path)
    report = info(path)
    assert report["complete"] is True
    assert report["messages"] == len(written.messages)
    assert {t: c["count"] for t, c in report["channels"].items()} == written.counts()
    channels = report["channels"]
    assert channels["arm/state/joints"]["schema"] == "JointState"
    assert channels["arm/cmd/joints"]["schema"] == "JointCommand"
    assert channels["arm/alive/kinematics"]["schema"] == "AliveEvent"
    assert channels["arm/state/joints"]["rate_hz"] == pytest.approx(500.0)
    assert channels["arm/mode"]["rate_hz"] == pytest.approx(1e9 / (MODE_EVERY * PERIOD_NS))
    assert report["start_ns"] == T0_NS and report["end_ns"] == T0_NS + 499 * PERIOD_NS
    assert report["duration_s"] == pytest.approx(499 * PERIOD_NS / 1e9)
    assert report["metadata"] == written.metadata

    human = run_armctl("log", "info", str(path))
    assert human.returncode == 0, human.stderr
    for text in ("arm/state/joints", "JointState", "500.0", "complete: yes", "recorder", "0.998 s"):
        assert text in human.stdout


def test_cut_off_log_is_reported_and_recovered_with_its_complete_chunks(tmp_path):
    full, cut, fixed = tmp_path / "full.mcap", tmp_path / "cut.mcap", tmp_path / "fixed.mcap"
    written = write_move(full, flush_every=250)
    kept = cut_inside_last_chunk(full, cut, written)
    assert 0 < kept < len(written.messages)

    report = info(cut)
    assert report["complete"] is False
    assert {t: c["count"] for t, c in report["channels"].items()} == written.counts(kept)
    assert report["end_ns"] == written.messages[kept - 1][1]
    assert report["metadata"] == written.metadata
    human = run_armctl("log", "info", str(cut))
    assert human.returncode == 0, human.stderr
    assert "cut off" in human.stdout and "armctl log recover" in human.stdout

    done = run_armctl("log", "recover", str(cut), str(fixed))
    assert done.returncode == 0, done.stderr
    assert "cut off" in done.stdout
    for topic, count in written.counts(kept).items():
        assert topic in done.stdout and f"{count:,} messages kept" in done.stdout
    assert is_complete(fixed) and not is_complete(cut)
    recovered = [
        (m.topic, m.log_time_ns, m.publish_time_ns, m.data, m.sequence) for m in read_log(fixed)
    ]
    assert sorted(recovered) == sorted(written.messages[:kept])
    assert read_schemas(fixed) == read_schemas(full)
    assert read_metadata(fixed) == written.metadata


def test_recover_refuses_in_as_out_and_an_existing_out_unless_forced(tmp_path):
    src, dst = tmp_path / "in.mcap", tmp_path / "out.mcap"
    written = write_move(src, cycles=20)
    same = run_armctl("log", "recover", str(src), str(tmp_path / "." / "in.mcap"))
    assert same.returncode == 2 and "in.mcap" in same.stderr and "Traceback" not in same.stderr
    dst.write_bytes(b"keep me")
    refused = run_armctl("log", "recover", str(src), str(dst))
    assert refused.returncode == 2 and "out.mcap" in refused.stderr and "--force" in refused.stderr
    assert dst.read_bytes() == b"keep me"
    forced = run_armctl("log", "recover", str(src), str(dst), "--force", "--json")
    assert forced.returncode == 0, forced.stderr
    report = json.loads(forced.stdout)
    assert report["complete"] and report["in_complete"] and report["channels"] == written.counts()
    assert is_complete(dst) and not (tmp_path / "out.mcap.partial").exists()


def _colour_fraction(img: np.ndarray, rgb: tuple[float, float, float]) -> float:
    return float(np.mean(np.all(np.abs(img[..., :3] - rgb) < 0.12, axis=-1)))


def test_plot_of_a_cut_off_log_under_another_root_writes_a_png_next_to_it(tmp_path):
    from matplotlib.image import imread

    full, cut = tmp_path / "full.mcap", tmp_path / "cut.mcap"
    written = write_move(full, root="robot7/arm", flush_every=250)
    cut_inside_last_chunk(full, cut, written)
    done = run_armctl("log", "plot", str(cut))  # the root comes from the recorder's metadata
    assert done.returncode == 0, done.stderr
    png = tmp_path / "cut.png"
    assert "cut.png" in done.stdout and "cut off" in done.stdout
    assert 30_000 < png.stat().st_size < 5_000_000
    img = imread(png)
    assert img.shape[0] >= 800 and img.shape[1] >= 1000
    assert np.mean(img[..., :3] < 0.9) > 0.02  # not a blank page
    assert _colour_fraction(img, (0.12, 0.47, 0.71)) > 1e-3  # measured lines (C0)
    assert _colour_fraction(img, (1.0, 0.50, 0.05)) > 2e-4  # commanded lines (C1)


def test_plot_names_the_missing_channel(tmp_path):
    path = tmp_path / "idle.mcap"
    write_move(path, cycles=200, joints=False)
    done = run_armctl("log", "plot", str(path), "--out", str(tmp_path / "x.png"))
    assert done.returncode == 2
    assert (
        "arm/state/joints" in done.stderr
        and "idle.mcap" in done.stderr
        and "Traceback" not in done.stderr
    )
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("command", [("info",), ("recover", "OUT")])
def test_a_missing_file_is_a_one_line_error(tmp_path, command):
    missing = tmp_path / "nope.mcap"
    args = [str(tmp_path / a) if a == "OUT" else a for a in command[1:]]
    done = run_armctl("log", command[0], str(missing), *args)
    assert done.returncode == 2
    assert (
        "nope.mcap" in done.stderr
        and "no such file" in done.stderr
        and "Traceback" not in done.stderr
    )


def test_a_file_that_is_not_mcap_is_refused(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("not a log\n")
    done = run_armctl("log", "info", str(text))
    assert (
        done.returncode == 2 and "notes.mcap" in done.stderr and "not an MCAP file" in done.stderr
    )
    done = run_armctl("log", "info", str(tmp_path))
    assert done.returncode == 2 and str(tmp_path) in done.stderr and "not a file" in done.stderr


def test_export_foxglove_runs_the_exporter_or_says_it_is_missing(tmp_path):
    src, dst = tmp_path / "in.mcap", tmp_path / "fox.mcap"
    write_move(src, cycles=20)
    done = run_armctl("log", "export-foxglove", str(src), str(dst))
    if importlib.util.find_spec("hybrid_arm.tools.foxglove_export") is None:
        assert done.returncode == 2 and "exporter is not available" in done.stderr
    else:
        assert done.returncode == 0, done.stderr
        assert dst.is_file() and "fox.mcap" in done.stdout
    same = run_armctl("log", "export-foxglove", str(src), str(src))
    assert same.returncode == 2 and "in.mcap" in same.stderr
