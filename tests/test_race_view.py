"""Issue 14 E: the rerun view of the racing front-end (``adaptive-slam localize --view /
--record``), tested headless: a short localize run records its view to a ``.rrd`` file, which is
read back with rerun's own reader (``rerun.chunk.RrdReader``) and checked against the run's own
CSV: the entity paths, one row per scan in every time series, finite values, c in [0, 1], the
parameters and the estimated trajectory as the CSV has them, the scan's feature classes and
unit normals. Bad ``--record`` / ``--view`` input is refused with one line before any work."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_exits import LOCALIZE_SMALL, no_work, one_error_line, stadium_csv

from adaptive_slam.apps.race_view import C_AXES, TRAIL_BLOCK, RaceView
from adaptive_slam.cli import main
from adaptive_slam.lidar.localizer import PARAM_SPACE

N_SCANS = 4
SMALL = [arg for arg in LOCALIZE_SMALL if not arg.startswith("max_scans=")] + [
    f"max_scans={N_SCANS}"
]


def _read(path: Path) -> dict[tuple[str, bool], list[dict[str, Any]]]:
    """Rows of the recording's data store by (entity path, static), each a dict of columns,
    gathered over all chunks (rerun may split an entity's rows into several)."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    rows: dict[tuple[str, bool], list[dict[str, Any]]] = defaultdict(list)
    for chunk in reader.stream():
        table = chunk.to_record_batch().to_pylist()
        assert len(table) == chunk.num_rows
        rows[(chunk.entity_path, chunk.is_static)].extend(table)
    for key, entries in rows.items():
        if not key[1]:
            entries.sort(key=lambda r: r["scan"])
    return rows


def _blueprint_views(path: Path) -> set[str]:
    """The views of the layout stored with the recording (its blueprint store)."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    (store,) = reader.blueprints()
    paths = {chunk.entity_path for chunk in reader.stream(store=store)}
    return {p for p in paths if p.startswith("/view/") and p.count("/") == 2}


def _scalars(rows: list[dict[str, Any]]) -> np.ndarray:
    values = [r["Scalars:scalars"] for r in rows]
    assert all(len(v) == 1 for v in values)
    return np.array([v[0] for v in values], dtype=np.float64)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, str]]]:
    """One short localize run with ``--record`` (into a folder that does not exist yet)."""
    tmp = tmp_path_factory.mktemp("race_view")
    out, rrd = tmp / "out", tmp / "views" / "run.rrd"
    argv = ["localize", "--no-progress", "--track", str(stadium_csv(tmp / "stadium.csv"))]
    argv += ["--out", str(out), "--record", str(rrd), f"map_cache={tmp / 'maps'}", *SMALL]
    assert main(argv) == 0
    with open(out / "scans.csv") as fh:
        csv_rows = list(csv.DictReader(fh))
    assert len(csv_rows) == N_SCANS
    # written under a temporary name and renamed: nothing else is left beside it
    assert sorted(p.name for p in rrd.parent.iterdir()) == ["run.rrd"]
    return rrd, csv_rows


def test_recording_holds_the_fig3_picture(recorded: tuple[Path, list[dict[str, str]]]) -> None:
    rrd, csv_rows = recorded
    rows = _read(rrd)
    data = {path for path, static in rows if not static}
    static = {path for path, static in rows if static}
    params = [spec.name for spec in PARAM_SPACE]
    expected = {
        "/world/sensor",
        "/world/sensor/scan",
        "/world/sensor/features",
        "/world/sensor/normals",
        "/world/sensor/point_pairs",
        "/world/submap",
        "/world/trajectory/estimated/lap0/block0000",
        "/world/trajectory/true/lap0/block0000",
        "/error/position_m",
        *(f"/c/{axis}" for axis in C_AXES),
        *(f"/params/{name}" for name in params),
    }
    assert expected <= data, expected - data
    assert {"/world/prior_map", "/world/sensor/scan"} <= static

    # the time series: one finite row per scan on the scan timeline, equal to the run's CSV
    scans = [int(r["index"]) for r in csv_rows]
    for axis_k, axis in enumerate(C_AXES):
        series = rows[(f"/c/{axis}", False)]
        assert [r["scan"] for r in series] == scans
        values = _scalars(series)
        assert np.isfinite(values).all() and (values >= 0).all() and (values <= 1).all()
        np.testing.assert_allclose(
            values, [float(r[f"constrainability_{axis_k}"]) for r in csv_rows], rtol=1e-12
        )
    for name in params:
        values = _scalars(rows[(f"/params/{name}", False)])
        np.testing.assert_allclose(values, [float(r[f"param_{name}"]) for r in csv_rows])
    error = _scalars(rows[("/error/position_m", False)])
    np.testing.assert_allclose(error, [float(r["position_error_m"]) for r in csv_rows])

    # the estimated trajectory: its strip grows by one point per scan, the CSV's positions
    strips = rows[("/world/trajectory/estimated/lap0/block0000", False)]
    assert len(strips) == N_SCANS <= TRAIL_BLOCK
    last = np.array(strips[-1]["LineStrips3D:strips"][0])
    assert last.shape == (N_SCANS, 3)
    csv_xyz = [[float(r["x"]), float(r["y"]), float(r["z"])] for r in csv_rows]
    np.testing.assert_allclose(last, csv_xyz, atol=1e-4)  # rerun stores float32

    # the scan by feature class: edges and planar points both present, classes 0..3 only
    for row in rows[("/world/sensor/scan", False)]:
        classes = np.array(row["Points3D:class_ids"])
        positions = np.array(row["Points3D:positions"])
        assert len(classes) == len(positions) > 0 and np.isfinite(positions).all()
        assert set(np.unique(classes)) <= {0, 1, 2, 3} and {1, 2} <= set(np.unique(classes))
    # the normals behind c: unit map normals (logged 1.5 m long) at the planar pairs
    for row in rows[("/world/sensor/normals", False)]:
        vectors = np.array(row["Arrows3D:vectors"])
        assert len(vectors) > 0
        np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 1.5, rtol=1e-4)
    # the submap and the prior map are points; the map is logged once, static
    assert len(rows[("/world/prior_map", True)]) == 1
    assert len(rows[("/world/prior_map", True)][0]["Points3D:positions"]) > 1000
    assert 1 <= len(rows[("/world/submap", False)]) <= N_SCANS
    # the layout comes with it: the 3D view, c, one plot per parameter, the error
    assert len(_blueprint_views(rrd)) == 3 + len(params)


def test_unfinished_recording_leaves_nothing(tmp_path: Path) -> None:
    """A run that fails before the commit leaves no recording, no temporary file and none of
    the folders made for it."""
    target = tmp_path / "a" / "b" / "run.rrd"
    with RaceView(record=target):
        assert target.parent.is_dir() and len(list(target.parent.iterdir())) == 1
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("record", "needle"),
    [
        ("run.txt", "must end in .rrd"),
        ("folder.rrd", "is a folder"),
        ("a_file/run.rrd", "is not a folder"),
    ],
)
def test_bad_record_path_is_refused_before_any_work(
    record: str,
    needle: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    no_work(monkeypatch)
    (tmp_path / "folder.rrd").mkdir()
    (tmp_path / "a_file").write_text("not a folder\n")
    before = sorted(p.name for p in tmp_path.iterdir())
    path = str(tmp_path / record)
    argv = ["localize", "--no-progress", "--out", str(tmp_path / "out"), "--record", path]
    assert main(argv) == 2
    one_error_line(capsys, "--record", path, needle)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_view_without_a_display_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    no_work(monkeypatch)
    monkeypatch.setattr("sys.platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["localize", "--no-progress", "--out", str(tmp_path / "out"), "--view"]) == 2
    one_error_line(capsys, "--view", "--record")
    assert list(tmp_path.iterdir()) == []


def test_rerun_switched_off_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    no_work(monkeypatch)
    monkeypatch.setenv("RERUN", "off")
    rrd = str(tmp_path / "run.rrd")
    argv = ["localize", "--no-progress", "--out", str(tmp_path / "out"), "--record", rrd]
    assert main(argv) == 2
    one_error_line(capsys, "--record", "$RERUN")
    assert list(tmp_path.iterdir()) == []


def test_the_package_does_not_import_rerun_without_a_view() -> None:
    import subprocess
    import sys

    code = (
        "import sys, adaptive_slam.cli as c, adaptive_slam.apps.race_laps;"
        "c.build_parser(); print('rerun' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
