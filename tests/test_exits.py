"""Issue 19: every way out is clean. Every user mistake stops with one line on stderr naming
the thing and exit code 2, before any work and without a traceback; outputs are written as a set
(a failing rerun leaves the previous set whole); training stops cleanly on a signal and resumes
bit-identically. One test (or more) per point of the issue, named ``test_pointN_...``.

The training half (points 3, 4 and train's parts of 5 and 10): a bad ``trainer.resume``
(missing, not a checkpoint, truncated, another format, other network sizes, another env or
controller) is one line naming the path and what is wrong, exit 2; a resume into the same run
dir continues its CSVs; out-of-domain trainer values and a resume target not beyond the
checkpoint are refused naming the key; config errors exit 2; SIGINT / SIGTERM finish the step,
write the last checkpoint and an interrupted ``summary.json`` and exit 130 / 143 without a
traceback; ``keep_checkpoints`` prunes; a run stopped by a signal and resumed is bit-identical
to an uninterrupted one (SAC and PPO). Those runs go through :func:`adaptive_slam.cli.main`
in-process (``debug=smoke``), or the trainer API on the env ``debug=smoke`` composes; signals
are real ones, sent by the test to its own process from inside the loop.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import os
import re
import shutil
import signal
import typing
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from adaptive_slam.trainers import (
    OnlineSacTrainer,
    PpoTrainer,
    RunLogger,
    StaticController,
    builders,
    schemas,
)
from adaptive_slam.trainers.checkpoint import (
    FORMAT_VERSION,
    load_state,
    prune_checkpoints,
    save_state,
)
from hydra import compose, initialize_config_module
from omegaconf import DictConfig, OmegaConf

from adaptive_slam.atomic import MANIFEST, OutputSet
from adaptive_slam.cli import main
from adaptive_slam.errors import ConfigError, InputFormatError, OutputError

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
    monkeypatch.setattr("adaptive_slam.lidar.race_scenario.RaceScenario", refuse)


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

    monkeypatch.setattr("adaptive_slam.apps.icp_ab_experiment.ab_experiment", refuse)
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
    from adaptive_slam.lidar.race_scenario import RaceScenario, ScenarioConfig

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
    with caplog.at_level(logging.WARNING, logger="adaptive_slam.lidar.race_scenario"):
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


# --- the training half (points 3, 4, 5 and 10 for `adaptive-slam train`) ---------------------
schemas.register_configs()

pytestmark = pytest.mark.filterwarnings(
    "ignore:(?s).*is validated against ConfigStore schema with the same name:UserWarning"
)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _train(run_dir: Path, *args: str) -> int:
    return main(
        ["train", "debug=smoke", "trainer.progress=false", f"hydra.run.dir={run_dir}", *args]
    )


def _one_error_line(capsys: Any) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("adaptive-slam train: error: ")
    return lines[0]


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _summary(run_dir: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((run_dir / "summary.json").read_text())
    return data


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished ``debug=smoke`` SAC run (20 steps, checkpoints at 10, 20 and ``last``)."""
    run_dir = tmp_path_factory.mktemp("smoke") / "run"
    assert _train(run_dir) == 0
    return run_dir


@pytest.fixture
def compose_smoke() -> Iterator[Callable[..., DictConfig]]:
    with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
        yield lambda *overrides: compose("config", overrides=["debug=smoke", *overrides])


# --- point 3: a bad trainer.resume ---
def test_point3_resume_missing_dir(tmp_path: Path, capsys: Any) -> None:
    missing = tmp_path / "nowhere"
    assert _train(tmp_path / "run", f"trainer.resume={missing}") == 2
    line = _one_error_line(capsys)
    assert f"{missing}: no such checkpoint directory" in line
    assert not (tmp_path / "run").exists()  # refused before Hydra made the run dir


def test_point3_resume_not_a_checkpoint_dir(smoke_run: Path, tmp_path: Path, capsys: Any) -> None:
    assert _train(tmp_path / "run", f"trainer.resume={smoke_run}") == 2  # the run dir itself
    assert f"{smoke_run}: not a checkpoint directory (no state.pt" in _one_error_line(capsys)


def test_point3_resume_truncated_state(smoke_run: Path, tmp_path: Path, capsys: Any) -> None:
    ckpt = tmp_path / "ckpt"
    shutil.copytree(smoke_run / "checkpoints" / "last", ckpt)
    data = (ckpt / "state.pt").read_bytes()
    (ckpt / "state.pt").write_bytes(data[: len(data) // 2])
    assert _train(tmp_path / "run", f"trainer.resume={ckpt}") == 2
    line = _one_error_line(capsys)
    assert f"{ckpt / 'state.pt'}: cannot be read, truncated or not a checkpoint" in line


def test_point3_resume_unversioned_checkpoint(smoke_run: Path, tmp_path: Path, capsys: Any) -> None:
    ckpt = tmp_path / "ckpt"
    shutil.copytree(smoke_run / "checkpoints" / "last", ckpt)
    state = load_state(ckpt)
    del state["format"]  # as every checkpoint written before the format version
    save_state(ckpt, state)
    assert _train(tmp_path / "run", f"trainer.resume={ckpt}", "trainer.total_steps=30") == 2
    line = _one_error_line(capsys)
    assert "checkpoint format none (written before checkpoints were versioned), this " in line
    assert f"reads {FORMAT_VERSION}" in line


def test_point3_resume_other_network_sizes(smoke_run: Path, tmp_path: Path, capsys: Any) -> None:
    ckpt = smoke_run / "checkpoints" / "last"
    args = (
        f"trainer.resume={ckpt}",
        "trainer.total_steps=30",
        "controller.algorithm.hidden=[32,32]",
    )
    assert _train(tmp_path / "run", *args) == 2
    line = _one_error_line(capsys)
    assert str(ckpt) in line
    assert "hidden=[16, 16], this run has controller.algorithm.hidden=[32, 32]" in line
    assert not (tmp_path / "run").exists()


def test_point3_resume_other_env_or_controller(
    smoke_run: Path, tmp_path: Path, capsys: Any
) -> None:
    ckpt = smoke_run / "checkpoints" / "last"
    # eigen_context is SAC on another state score: found once the env gives its specs
    args = (f"trainer.resume={ckpt}", "trainer.total_steps=30", "controller=eigen_context")
    assert _train(tmp_path / "eigen", *args) == 2
    line = _one_error_line(capsys)
    assert f"{ckpt}: checkpoint of context='constrainability'" in line
    assert "this run has context='eigenvalues'" in line
    assert not (tmp_path / "eigen" / "steps.csv").exists()  # nothing ran
    # PPO cannot resume a SAC checkpoint: refused before any work
    args = (f"trainer.resume={ckpt}", "trainer.total_frames=64", "experiment=multitask_ppo_2d")
    assert _train(tmp_path / "ppo", *args) == 2
    line = _one_error_line(capsys)
    assert f"{ckpt}: checkpoint of algorithm='sac_online'" in line
    assert not (tmp_path / "ppo").exists()


# --- point 4: a resume into the same run dir continues its CSVs ---
def test_point4_resume_into_the_same_run_dir_appends(smoke_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    before = {name: _rows(run / name) for name in ("steps.csv", "episodes.csv", "updates.csv")}
    assert len(before["steps.csv"]) == 20
    args = (f"trainer.resume={run / 'checkpoints' / 'last'}", "trainer.total_steps=30")
    assert _train(run, *args) == 0
    steps = _rows(run / "steps.csv")
    assert [int(r["step"]) for r in steps] == list(range(1, 31))
    assert steps[:20] == before["steps.csv"]  # the old rows, unchanged, then the new ones
    updates = _rows(run / "updates.csv")
    assert updates[: len(before["updates.csv"])] == before["updates.csv"]
    assert len(updates) == len(before["updates.csv"]) + 10
    # the partial episode the first run closed (complete 0) is continued and logged whole
    episodes = _rows(run / "episodes.csv")
    assert [int(e["n_steps"]) for e in before["episodes.csv"]] == [8, 8, 4]
    assert episodes[:2] == before["episodes.csv"][:2]
    assert [int(e["n_steps"]) for e in episodes] == [8, 8, 8, 6]
    assert _summary(run)["steps"] == 30


def test_point4_resume_from_an_older_checkpoint_keeps_the_later_rows(
    smoke_run: Path, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    before = _rows(run / "steps.csv")
    args = (f"trainer.resume={run / 'checkpoints' / 'step_0000010'}", "trainer.total_steps=25")
    assert _train(run, *args) == 0
    steps = _rows(run / "steps.csv")
    assert [int(r["step"]) for r in steps] == list(range(1, 26))
    assert steps[:10] == before[:10]
    # the 10 rows after the checkpoint are not continued, but nothing is lost
    assert _rows(run / "steps.before_resume_10.csv") == before


# --- point 5: values outside their domain ---
def test_point5_negative_total_steps_is_refused(tmp_path: Path, capsys: Any) -> None:
    assert _train(tmp_path / "run", "trainer.total_steps=-5") == 2
    assert _one_error_line(capsys).endswith("trainer.total_steps=-5: must be >= 1")
    assert not (tmp_path / "run").exists()


def test_point5_resume_target_not_beyond_the_checkpoint(
    smoke_run: Path, tmp_path: Path, capsys: Any
) -> None:
    ckpt = smoke_run / "checkpoints" / "last"
    for target in (10, 20):
        assert (
            _train(tmp_path / "run", f"trainer.resume={ckpt}", f"trainer.total_steps={target}") == 2
        )
        line = _one_error_line(capsys)
        assert f"trainer.total_steps={target}: the checkpoint {ckpt} is at total_steps 20" in line
    assert not (tmp_path / "run").exists()


#: The train schemas whose numbers are the trainer's own settings.
TRAINER_SCHEMAS = {
    "trainer": schemas.OnlineTrainerSchema,
    "controller.algorithm": schemas.SacAlgorithmSchema,
    "encoder": schemas.SharedTemporalEncoderSchema,
    "logger": schemas.CsvLoggerSchema,
}


def _out_of_domain(domain: dict[str, Any]) -> float | None:
    if domain.get("ge") is not None:
        return float(domain["ge"]) - 1
    if domain.get("gt") is not None:
        return float(domain["gt"])
    if domain.get("le") is not None:
        return float(domain["le"]) + 1
    return None


def _trainer_numeric_fields(schema: type) -> list[dataclasses.Field[Any]]:
    return [
        f
        for f in dataclasses.fields(schema)
        if any(t in str(f.type) for t in ("int", "float")) and not f.name.startswith("_")
    ]


@pytest.mark.parametrize(
    "schema", [*TRAINER_SCHEMAS.values(), schemas.PpoTrainerSchema, schemas.PpoAlgorithmSchema]
)
def test_point5_every_numeric_trainer_setting_has_a_domain(schema: type) -> None:
    fields = _trainer_numeric_fields(schema)
    assert fields
    for f in fields:
        assert "domain" in f.metadata, f"{schema.__name__}.{f.name} has no domain"


@pytest.mark.parametrize("prefix", list(TRAINER_SCHEMAS))
def test_point5_out_of_domain_values_name_the_key(
    compose_smoke: Callable[..., DictConfig], prefix: str
) -> None:
    base = compose_smoke()
    builders.validate(base)
    for f in _trainer_numeric_fields(TRAINER_SCHEMAS[prefix]):
        bad = _out_of_domain(f.metadata["domain"])
        values: list[float] = [] if bad is None else [bad]
        if "float" in str(f.type):
            values += [math.nan, math.inf]
        assert values, f"{prefix}.{f.name}: no value outside its domain to try"
        for value in values:
            cfg = base.copy()
            item = int(value) if "int" in str(f.type) and math.isfinite(value) else value
            OmegaConf.update(cfg, f"{prefix}.{f.name}", [item] if "list" in str(f.type) else item)
            with pytest.raises(ConfigError, match="^" + re.escape(f"{prefix}.{f.name}=")):
                builders.validate(cfg)


# --- point 10: config errors, signals, pruning ---
def test_point10_config_errors_exit_2(tmp_path: Path, capsys: Any) -> None:
    assert _train(tmp_path / "run", "trainer.total_steps=many") == 2
    line = _one_error_line(capsys)
    assert "trainer.total_steps=many" in line and "full_key: trainer.total_steps" in line
    assert _train(tmp_path / "run", "+trainer.total_step=5") == 2
    assert "unknown config key 'trainer.total_step'" in _one_error_line(capsys)
    assert not (tmp_path / "run").exists()


def test_point10_sweep_config_errors_exit_2(tmp_path: Path, capsys: Any) -> None:
    # every job of a -m sweep is composed and checked before the first one starts
    sweep = tmp_path / "sweep"
    args = ["-m", f"hydra.sweep.dir={sweep}", "controller.algorithm.tau=0.5,2"]
    assert main(["train", "debug=smoke", *args]) == 2
    line = _one_error_line(capsys)
    assert "controller.algorithm.tau=2.0: must be <= 1 (sweep job " in line
    assert line.endswith("controller.algorithm.tau=2)")
    assert not sweep.exists()


def _signal_at(
    monkeypatch: pytest.MonkeyPatch, target: Any, count: str, at: int, sig: signal.Signals
) -> None:
    """Send ``sig`` to this process (a real signal, to the trainer's real handler) right after
    the ``collect`` call of ``target`` (a trainer class, or one trainer) that brings its counter
    ``count`` to ``at``."""
    original = target.collect

    def collect(*args: Any, **kwargs: Any) -> Any:
        out = original(*args, **kwargs)
        trainer = args[0] if isinstance(target, type) else target
        if getattr(trainer, count) == at:
            os.kill(os.getpid(), sig)
        return out

    monkeypatch.setattr(target, "collect", collect)


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_point10_signal_writes_last_checkpoint_and_summary(
    tmp_path: Path, capsys: Any, monkeypatch: pytest.MonkeyPatch, sig: signal.Signals, code: int
) -> None:
    _signal_at(monkeypatch, OnlineSacTrainer, "total_steps", 13, sig)
    run = tmp_path / "run"
    assert _train(run, "trainer.total_steps=1000") == code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().splitlines() == [
        f"adaptive-slam train: stopped by {sig.name}: summary.json marked interrupted; "
        f"resume with trainer.resume={run / 'checkpoints' / 'last'}"
    ]
    summary = _summary(run)
    assert summary["interrupted"] is True and summary["signal"] == sig.name
    # the step under way when the signal came was finished, and nothing after it
    assert summary["total_steps"] == 13 and len(_rows(run / "steps.csv")) == 13
    assert load_state(run / "checkpoints" / "last")["counters"]["total_steps"] == 13
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers restored


def test_point10_signal_stops_a_static_run_with_its_summary(
    tmp_path: Path, capsys: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = []
    original = StaticController.act

    def act(self: StaticController, td: Any) -> Any:
        calls.append(1)
        out = original(self, td)
        if len(calls) == 5:
            os.kill(os.getpid(), signal.SIGINT)
        return out

    monkeypatch.setattr(StaticController, "act", act)
    run = tmp_path / "run"
    assert _train(run, "controller=static", "trainer.total_steps=1000") == 130
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().splitlines() == [
        "adaptive-slam train: stopped by SIGINT: summary.json marked interrupted"
    ]
    summary = _summary(run)
    assert summary["interrupted"] is True and summary["steps"] == 5 == len(calls)


def test_point10_keep_checkpoints_prunes(tmp_path: Path) -> None:
    run = tmp_path / "run"
    args = ("trainer.checkpoint_every=2", "trainer.keep_checkpoints=2")
    assert _train(run, *args) == 0
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [
        "last",
        "step_0000018",
        "step_0000020",
    ]
    assert prune_checkpoints(run / "checkpoints", None) == []  # null keeps them all
    assert [p.name for p in prune_checkpoints(run / "checkpoints", 0)] == [
        "step_0000018",
        "step_0000020",
    ]
    assert [p.name for p in (run / "checkpoints").iterdir()] == ["last"]


# --- resume after a signal is bit-identical ---
def _resume_matches(
    make: Callable[[Path | None, RunLogger], Any],
    load: Callable[[Path, RunLogger], Any],
    run: Callable[[Any], dict[str, Any]],
    stop: Callable[[Any], None],
    tmp_path: Path,
    action_keys: Callable[[str], bool],
) -> Any:
    """An uninterrupted run, and one stopped by SIGINT (``stop(trainer)`` arms it) then resumed
    into its own run dir: their logged actions, rewards and update rows must be equal bit for
    bit. Returns the uninterrupted and the resumed trainer."""
    whole = make(None, RunLogger(tmp_path / "whole", plots=False))
    run(whole)
    stopped = make(tmp_path / "split" / "checkpoints", RunLogger(tmp_path / "split", plots=False))
    stop(stopped)
    summary = run(stopped)
    assert summary["interrupted"] is True and summary["signal"] == "SIGINT"
    resumed = load(
        tmp_path / "split" / "checkpoints" / "last", RunLogger(tmp_path / "split", plots=False)
    )
    assert run(resumed)["interrupted"] is False
    a, b = _rows(tmp_path / "whole" / "steps.csv"), _rows(tmp_path / "split" / "steps.csv")
    assert len(a) == len(b)
    keys = [k for k in a[0] if action_keys(k) or k in ("reward", "step", "episode")]
    assert [{k: r[k] for k in keys} for r in a] == [{k: r[k] for k in keys} for r in b]
    ua, ub = _rows(tmp_path / "whole" / "updates.csv"), _rows(tmp_path / "split" / "updates.csv")
    loss_keys = [k for k in ua[0] if k.startswith("loss_")]
    assert [{k: r[k] for k in loss_keys} for r in ua] == [{k: r[k] for k in loss_keys} for r in ub]
    return whole, resumed


def test_point10_sac_resume_after_sigint_is_bit_identical(
    compose_smoke: Callable[..., DictConfig], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = compose_smoke()
    sac = builders.make_algorithm(cfg.controller, seed=0, device="cpu")

    def make(ckpt: Path | None, logger: RunLogger) -> OnlineSacTrainer:
        return OnlineSacTrainer(builders.make_env(cfg.env), sac, logger, ckpt)

    def load(path: Path, logger: RunLogger) -> OnlineSacTrainer:
        return OnlineSacTrainer.load(path, builders.make_env(cfg.env), sac, logger, path.parent)

    # scan 13: five steps into the second 8-step episode, between two gradient steps
    def stop(trainer: OnlineSacTrainer) -> None:
        _signal_at(monkeypatch, trainer, "total_steps", 13, signal.SIGINT)

    whole, resumed = _resume_matches(
        make,
        load,
        lambda t: t.run(26),
        stop,
        tmp_path,
        lambda k: k.startswith(("action", "params.")),
    )
    assert resumed.grad_steps == whole.grad_steps
    for (name, p), (_, q) in zip(
        whole.loss.named_parameters(), resumed.loss.named_parameters(), strict=True
    ):
        assert torch.equal(p, q), name


def test_point10_ppo_resume_after_sigint_is_bit_identical(
    compose_smoke: Callable[..., DictConfig], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = compose_smoke("experiment=multitask_ppo_2d", "env.max_steps=10")
    ppo = builders.make_algorithm(cfg.controller, seed=0, device="cpu")

    def make(ckpt: Path | None, logger: RunLogger) -> PpoTrainer:
        return PpoTrainer(builders.make_env(cfg.env), ppo, logger, ckpt)

    def load(path: Path, logger: RunLogger) -> PpoTrainer:
        return PpoTrainer.load(path, builders.make_env(cfg.env), ppo, logger, path.parent)

    # after the first 16-frame batch: six frames into the second 10-step episode
    def stop(trainer: PpoTrainer) -> None:
        _signal_at(monkeypatch, trainer, "frames", 16, signal.SIGINT)

    whole, resumed = _resume_matches(
        make, load, lambda t: t.run(48), stop, tmp_path, lambda k: k.startswith("p_")
    )
    assert resumed.optim_steps == whole.optim_steps
    for p, q in zip(whole.loss.parameters(), resumed.loss.parameters(), strict=True):
        assert torch.equal(p, q)
