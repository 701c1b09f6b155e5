"""Issue 19, the non-training exit paths: every user mistake stops with one line on stderr naming
the thing and exit code 2, before any work and without a traceback; outputs are written as a set
(a failing rerun leaves the previous set whole). One test per point of the issue (1, 2, 5–10;
points 3, 4 and train's part of 5 and 10 are in ``test_exits_train.py``)."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import typing
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from adaptive_slam.atomic import MANIFEST, OutputSet
from adaptive_slam.cli import main
from adaptive_slam.errors import InputFormatError, OutputError

ROOT = Path(__file__).resolve().parents[1]
SLAM2D = ["slam2d", "--log", "sim:room", "--no-progress", "--no-loop-closure"]


def one_error_line(capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    """stderr holds exactly one line, the project's error, containing every needle."""
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("adaptive-slam: error: "), err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def no_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make the SLAM and the race scenario fail loudly if a command reaches them."""

    def refuse(*_: Any, **__: Any) -> None:
        raise AssertionError("the command started its work before refusing its input")

    monkeypatch.setattr("adaptive_slam.slam2d.run.run_slam2d", refuse)
    monkeypatch.setattr("adaptive_slam.lidar.race.RaceScenario", refuse)


def leftovers(folder: Path) -> list[str]:
    """Hidden staging or backup folders of an output set left beside or inside ``folder``."""
    found = [p.name for p in folder.parent.iterdir() if p.name.startswith(f".{folder.name}.")]
    if folder.is_dir():
        found += [p.name for p in folder.iterdir() if p.name.startswith(".") and p.name != MANIFEST]
    return found


def stadium_csv(path: Path) -> Path:
    from test_localizer import stadium_csv as make

    return make(path)


LOCALIZE_SMALL = [
    "scenario.line=centre",
    "scenario.world.sections=[walled]",
    "scenario.world.section_length_m=100",
    "scenario.world.runoff_width_m=40",
    "scenario.survey.spacing_m=20",
    "max_scans=3",
]


# --- 1: a bad --out is refused before any work ----------------------------------------------------
@pytest.mark.parametrize("command", ["slam2d", "localize"])
def test_point1_out_that_is_a_file_or_under_a_file(
    command: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    no_work(monkeypatch)
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder\n")
    argv = SLAM2D if command == "slam2d" else ["localize", "--no-progress"]
    for out in (blocker, blocker / "sub"):
        assert main([*argv, "--out", str(out)]) == 2
        one_error_line(capsys, str(out))
    assert blocker.read_text() == "not a folder\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
def test_point1_out_not_writable(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    no_work(monkeypatch)
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o555)
    try:
        assert main([*SLAM2D, "--out", str(locked / "run")]) == 2
        one_error_line(capsys, str(locked / "run"))
        assert main([*SLAM2D, "--out", str(locked)]) == 2
        one_error_line(capsys, str(locked))
    finally:
        locked.chmod(0o755)


def test_point1_out_refusing_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """What root's tests cannot make (a folder root may not write in): the write probe fails."""
    no_work(monkeypatch)

    def denied(*_: Any, dir: Any = None, **__: Any) -> Any:  # noqa: A002 (tempfile's name)
        raise PermissionError(13, "Permission denied", str(dir))

    monkeypatch.setattr("adaptive_slam.atomic.tempfile.mkstemp", denied)
    for argv in (SLAM2D, ["localize", "--no-progress"]):
        assert main([*argv, "--out", str(tmp_path / "run")]) == 2
        one_error_line(capsys, str(tmp_path / "run"), "Permission denied")
    assert list(tmp_path.iterdir()) == []


def test_point1_icp_ab_out_checked_before_the_experiment(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("x")

    def refuse(*_: Any, **__: Any) -> None:
        raise AssertionError("the experiment ran before the output was checked")

    monkeypatch.setattr("adaptive_slam.icp2d.experiment.ab_experiment", refuse)
    assert main(["icp-ab", "--repeats", "1", "--out", str(blocker)]) == 2
    one_error_line(capsys, str(blocker))


# --- 2: outputs as a set --------------------------------------------------------------------------
@pytest.fixture
def previous_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> tuple[Path, dict[str, bytes]]:
    out = tmp_path / "run"
    assert main([*SLAM2D, "--out", str(out), "--mode", "scan2scan"]) == 0
    capsys.readouterr()
    files = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert {"metrics.json", "trajectory.tum", "map.npy", "map.png", MANIFEST} <= set(files)
    return out, files


def test_point2_blocked_output_leaves_previous_set_whole(
    previous_run: tuple[Path, dict[str, bytes]], capsys: pytest.CaptureFixture[str]
) -> None:
    out, before = previous_run
    (out / "map.png").unlink()
    (out / "map.png").mkdir()  # the case: map.png cannot be written
    assert main([*SLAM2D, "--out", str(out)]) == 2  # scan2map: a different trajectory and map
    one_error_line(capsys, str(out / "map.png"))
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert after == {k: v for k, v in before.items() if k != "map.png"}
    assert leftovers(out) == []


def test_point2_failure_while_writing_leaves_previous_set_whole(
    previous_run: tuple[Path, dict[str, bytes]],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    out, before = previous_run

    def disk_full(self: Any, path: Path) -> None:
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr("adaptive_slam.slam2d.viewer.SlamViewer.save", disk_full)
    assert main([*SLAM2D, "--out", str(out)]) == 2
    one_error_line(capsys, "No space left on device", str(out / "map.png"))
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert leftovers(out) == []


def test_point2_interrupt_leaves_previous_set_whole(
    previous_run: tuple[Path, dict[str, bytes]],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    out, before = previous_run

    def interrupted(*_: Any, **__: Any) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr("adaptive_slam.slam2d.run.run_slam2d", interrupted)
    assert main([*SLAM2D, "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert err.strip() == "adaptive-slam: slam2d interrupted; nothing written"
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert leftovers(out) == []


def test_point2_commit_that_fails_midway_is_rolled_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "set"
    with OutputSet(out) as first:
        for name in ("a.txt", "b.txt", "metrics.json"):
            first.path(name).write_text(f"old {name}")
        first.commit()
    before = {p.name: p.read_text() for p in out.iterdir()}
    real_replace = os.replace
    failed: list[Path] = []

    def failing_replace(src: Any, dst: Any) -> None:
        if Path(src).name == "b.txt" and Path(dst).parent == out and not failed:
            failed.append(Path(src))  # moving the new b.txt in fails, once
            raise OSError(5, "Input/output error", str(dst))
        real_replace(src, dst)

    with OutputSet(out) as second:
        for name in ("a.txt", "b.txt", "metrics.json", "c.txt"):
            second.path(name).write_text(f"new {name}")
        monkeypatch.setattr(os, "replace", failing_replace)
        with pytest.raises(OutputError, match="b.txt"):
            second.commit()
        monkeypatch.setattr(os, "replace", real_replace)
    assert {p.name: p.read_text() for p in out.iterdir()} == before
    assert leftovers(out) == []


def test_point2_files_of_the_previous_set_do_not_outlive_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main([*SLAM2D, "--out", str(out), "--snapshot-every", "50"]) == 0
    assert (out / "snapshots").is_dir()
    assert main([*SLAM2D, "--out", str(out)]) == 0
    capsys.readouterr()
    assert not (out / "snapshots").exists()  # not beside a metrics.json of another run
    names = json.loads((out / MANIFEST).read_text())
    assert sorted(p.name for p in out.iterdir() if p.name != MANIFEST) == sorted(names)
    assert names[-1] == "metrics.json"


# --- 5: every numeric setting has a domain; a run that processes nothing is an error --------------
@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--max-range", "-5"], "slam.scan_filter.max_range_m"),
        (["--max-range", "nan"], "slam.scan_filter.max_range_m"),
        (["slam.tracking.local_map_voxel_m=-1"], "slam.tracking.local_map_voxel_m"),
        (["slam.scan_filter.min_range_m=2", "--max-range", "1"], "max_range_m"),
        (["slam.pose_graph.odom_sigma_xy_m=0"], "slam.pose_graph.odom_sigma_xy_m"),
        (["relations_time_tolerance_s=-1"], "relations_time_tolerance_s"),
    ],
)
def test_point5_slam2d_values_out_of_range(
    args: list[str],
    needle: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    no_work(monkeypatch)
    out = tmp_path / "run"
    assert main([*SLAM2D, "--out", str(out), *args]) == 2
    one_error_line(capsys, needle)
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["max_scans=-3"], "max_scans"),
        (["max_scans=0"], "max_scans"),
        (["--laps", "0"], "laps"),
        (["frontend.params.voxel_size_m=nan"], "frontend.params.voxel_size_m"),
        (["scenario.survey.voxel_m=-0.4"], "scenario.survey.voxel_m"),
        (["scenario.drive.rate_hz=0"], "scenario.drive.rate_hz"),
        (["scenario.world.catch_fence_prob=2"], "scenario.world.catch_fence_prob"),
    ],
)
def test_point5_localize_values_out_of_range(
    args: list[str],
    needle: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    no_work(monkeypatch)
    out = tmp_path / "run"
    assert main(["localize", "--no-progress", "--out", str(out), *args]) == 2
    one_error_line(capsys, needle)
    assert not out.exists()


def test_point5_run_that_processes_no_scan_is_an_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    # a valid window that no beam of the simulated room falls into: every scan is skipped
    assert main([*SLAM2D, "--out", str(out), "--max-range", "0.11"]) == 2
    one_error_line(capsys, "no scan was processed", "outside the range window [0.1, 0.11)")
    assert not out.exists()


def _numeric_fields(obj: Any, prefix: str = "") -> list[tuple[str, type, str, Any]]:
    """(dotted key, owner class, field name, value) of every int/float field under the config
    instance ``obj`` (a nested config whose default is ``None`` is walked through its type)."""
    found = []
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        hint = hints[f.name]
        kinds = [a for a in typing.get_args(hint) if a is not type(None)] or [hint]
        value = getattr(obj, f.name)
        key = f"{prefix}.{f.name}" if prefix else f.name
        if dataclasses.is_dataclass(kinds[0]) and isinstance(kinds[0], type):
            found += _numeric_fields(value if value is not None else kinds[0](), key)
        elif kinds[0] in (int, float):
            found.append((key, type(obj), f.name, value))
    return found


def test_point5_every_numeric_setting_has_a_domain() -> None:
    from adaptive_slam.config_build import field_domains
    from adaptive_slam.lidar.localize_config import LocalizeCommandConfig
    from adaptive_slam.slam2d.config import Slam2DCommandConfig

    fields = _numeric_fields(Slam2DCommandConfig()) + _numeric_fields(LocalizeCommandConfig())
    assert len(fields) > 140  # 145 when written: the walk reaches every schema
    assert [key for key, cls, name, _ in fields if name not in field_domains(cls)] == []
    outside = [
        key
        for key, cls, name, value in fields
        if value is not None and value not in field_domains(cls)[name]
    ]
    assert outside == []  # every default lies in its domain


# --- 6: wrong types before any work ---------------------------------------------------------------
@pytest.mark.parametrize(
    ("arg", "needle"),
    [
        ("frontend.params.voxel_size_m=abc", "frontend.params.voxel_size_m"),
        ("max_scans=abc", "max_scans"),
        ("frontend.params.map_update_interval=2.5", "frontend.params.map_update_interval"),
        ("frontend.params.voxel=2", "frontend.params.voxel"),
    ],
)
def test_point6_localize_wrong_type_before_the_prior_map(
    arg: str,
    needle: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    no_work(monkeypatch)
    assert main(["localize", "--no-progress", "--out", str(tmp_path / "run"), arg]) == 2
    one_error_line(capsys, needle)


# --- 7: a degenerate track file is refused when it is read ----------------------------------------
def _track_file(path: Path, xy: np.ndarray) -> Path:
    rows = "\n".join(f"{x:.4f},{y:.4f},6.0,6.0" for x, y in xy)
    path.write_text(f"# x_m,y_m,w_tr_right_m,w_tr_left_m\n{rows}\n")
    return path


@pytest.mark.parametrize("shape", ["collinear", "tiny_loop", "turns_back"])
def test_point7_degenerate_track(
    shape: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    if shape == "collinear":
        xy = np.column_stack([np.arange(0.0, 200.0, 2.0), np.zeros(100)])
    elif shape == "tiny_loop":  # 0.5 m around
        xy = np.column_stack([0.08 * np.cos(a), 0.08 * np.sin(a)])
    else:  # a spike: out to (60, 0) and straight back to (40, 0), in an otherwise fine loop
        xy = np.column_stack([40.0 * np.cos(a), 40.0 * np.sin(a)])
        xy = np.insert(xy, 1, [[60.0, 0.0], xy[0]], axis=0)
    track = _track_file(tmp_path / f"{shape}.csv", xy)
    assert (
        main(["localize", "--no-progress", "--track", str(track), "--out", str(tmp_path / "o")])
        == 2
    )
    one_error_line(capsys, str(track))
    assert not (tmp_path / "o").exists()


# --- 8: a damaged prior-map cache heals -----------------------------------------------------------
def test_point8_truncated_prior_map_cache_is_rebuilt(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from adaptive_slam.config_build import build_dataclass
    from adaptive_slam.lidar.prior_map import PriorMap
    from adaptive_slam.lidar.race import RaceScenario, ScenarioConfig

    values = {
        "track": str(stadium_csv(tmp_path / "stadium.csv")),
        "line": "centre",
        "world": {"sections": ["walled"], "section_length_m": 100.0, "runoff_width_m": 40.0},
        "survey": {"spacing_m": 25.0},
    }
    cfg = build_dataclass(ScenarioConfig, values, "scenario")
    first = RaceScenario(cfg, map_cache=tmp_path / "maps").prior_map()
    (cache,) = (tmp_path / "maps").glob("*.npz")
    blob = cache.read_bytes()
    cache.write_bytes(blob[: len(blob) // 3])
    with pytest.raises(InputFormatError, match=str(cache)):
        PriorMap.load(cache)
    with caplog.at_level(logging.WARNING, logger="adaptive_slam.lidar.race"):
        again = RaceScenario(cfg, map_cache=tmp_path / "maps").prior_map()
    assert any("rebuilding the prior map" in r.getMessage() for r in caplog.records)
    assert np.array_equal(again.points, first.points)
    assert np.array_equal(PriorMap.load(cache).points, first.points.astype(np.float32))


# --- 9: summarize reports a bad job and goes on ---------------------------------------------------
def _job(root: Path, name: str, summary: bytes | None) -> None:
    (root / name / ".hydra").mkdir(parents=True)
    (root / name / ".hydra" / "overrides.yaml").write_text(f"- seed={name}\n")
    if summary is not None:
        (root / name / "summary.json").write_bytes(summary)


def test_point9_summarize_bad_jobs_are_rows(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sweep = tmp_path / "sweep"
    _job(sweep, "0", json.dumps({"steps": 5, "mean_reward": 1.5}).encode())
    _job(sweep, "1", b"[1, 2, 3]\n")
    _job(sweep, "2", b'{"steps": "\xff\xfe"}')
    _job(sweep, "3", b'{"steps": 7}')
    assert main(["summarize", str(sweep)]) == 0
    capsys.readouterr()
    import csv

    with open(sweep / "summary.csv", newline="") as fh:
        rows = {r["job"]: r for r in csv.DictReader(fh)}
    assert rows["0"]["status"] == "ok" and rows["0"]["steps"] == "5"
    assert rows["3"]["status"] == "ok" and rows["3"]["steps"] == "7"
    assert (
        rows["1"]["status"].startswith("error: ")
        and "expected a JSON object" in rows["1"]["status"]
    )
    assert rows["2"]["status"].startswith("error: ") and "not UTF-8" in rows["2"]["status"]
    assert str(sweep / "1" / "summary.json") in rows["1"]["status"]


def test_point9_summarize_out_is_a_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sweep = tmp_path / "sweep"
    _job(sweep, "0", b'{"steps": 5}')
    assert main(["summarize", str(sweep), "--out", str(tmp_path)]) == 2
    one_error_line(capsys, str(tmp_path), "is a directory")


# --- 10: slam2d refuses new top-level keys and counts what it drops -------------------------------
@pytest.mark.parametrize("arg", ["+key=1", "+slam.tracking.extra=2", "mode=scan2scan"])
def test_point10_slam2d_unknown_key(
    arg: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    no_work(monkeypatch)
    assert main([*SLAM2D, "--out", str(tmp_path / "run"), arg]) == 2
    one_error_line(capsys, arg.lstrip("+").split("=")[0].split(".")[-1])


def test_point10_out_of_range_beams_in_metrics(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from adaptive_slam.cli import load_log

    out = tmp_path / "run"
    assert main([*SLAM2D, "--out", str(out), "--max-range", "4", "--mode", "scan2scan"]) == 0
    capsys.readouterr()
    metrics = json.loads((out / "metrics.json").read_text())
    expected = 0
    for scan in load_log("sim:room").scans:  # counted here from the log itself
        r = scan.ranges[np.isfinite(scan.ranges) & np.isfinite(scan.angles)]
        expected += int(((r < 0.1) | (r >= min(4.0, scan.max_range_m))).sum())
    assert expected > 0
    assert metrics["n_out_of_range_beams"] == expected
    assert metrics["n_low_quality_beams"] == 0


def test_point10_command_schemas_cover_the_whole_yaml() -> None:
    """Every top-level key of conf/slam2d.yaml and conf/localize.yaml is a field of its command
    schema (so a new one is refused), and slam2d's YAML spells out the schema's defaults."""
    from adaptive_slam.cli import _compose
    from adaptive_slam.config_build import build_dataclass
    from adaptive_slam.lidar.localize_config import LocalizeCommandConfig
    from adaptive_slam.slam2d.config import Slam2DCommandConfig

    slam2d = build_dataclass(Slam2DCommandConfig, _compose("slam2d", []))
    assert slam2d == Slam2DCommandConfig()
    localize = build_dataclass(LocalizeCommandConfig, _compose("localize", []))
    assert localize.scenario == LocalizeCommandConfig().scenario
    assert localize.frontend.params["max_range_m"] == 40.0  # initial_tuned
