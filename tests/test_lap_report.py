"""Evaluation columns of a localization run: the Schur-complement translation information, the
planar-pair diagnostics beside the paper's score, the error in the sensor frame and the per-lap
report figure."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from adaptive_slam.apps.race_lap_figures import write_lap_reports
from adaptive_slam.lidar.localizer import translation_information


def test_translation_information_is_the_schur_complement() -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(6, 6))
    H = a @ a.T + 0.5 * np.eye(6)
    info = translation_information(H)
    for k, i in enumerate((3, 4, 5)):
        rest = [j for j in range(6) if j != i]
        schur = H[i, i] - H[i, rest] @ np.linalg.solve(H[np.ix_(rest, rest)], H[rest, i])
        assert np.isclose(info[k], schur, rtol=1e-9)
    # below the diagonal when the axis is coupled to the others, equal to it when it is not
    assert np.all(info <= np.diag(H)[3:] + 1e-9)
    D = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    assert np.allclose(translation_information(D), [4.0, 5.0, 6.0])
    assert np.all(translation_information(np.zeros((6, 6))) == 0.0)


def _rows(lap: int, n: int, fail_at: int | None) -> list[dict[str, object]]:
    rows = []
    for i in range(n):
        err = 0.1 + (4.0 if fail_at is not None and i >= fail_at else 0.0)
        row: dict[str, object] = {
            "lap": lap,
            "distance_m": 5.0 * i,
            "speed_mps": 40.0,
            "accel_mps2": 0.0,
            "position_error_m": err,
            "error_along_m": err,
            "error_lateral_m": 0.0,
            "section": "walled" if i < n // 2 else "open",
            "param_voxel_size_m": 3.0,
        }
        for k in range(6):
            row[f"constrainability_{k}"] = 0.5
            row[f"hessian_eigenvalues_{k}"] = 10.0**k
        for k in range(3):
            row[f"translation_information_{k}"] = 50.0
            row[f"all_planar_information_{k}"] = 0.1
        rows.append(row)
    return rows


def test_one_report_per_lap(tmp_path: Path) -> None:
    rows = _rows(0, 30, None) + _rows(1, 12, fail_at=11)
    written = write_lap_reports(tmp_path, rows)
    assert [p.name for p in written] == ["localize_report_lap00.png", "localize_report_lap01.png"]
    for p in written:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    # rows without the evaluation columns (an older scans.csv) still draw
    bare = [{k: r[k] for k in ("lap", "distance_m", "position_error_m")} for r in rows]
    (tmp_path / "bare").mkdir()
    assert len(write_lap_reports(tmp_path / "bare", bare)) == 2
    assert write_lap_reports(tmp_path, []) == []
