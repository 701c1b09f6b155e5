"""End-to-end tests of the ``adaptive-slam`` command (``adaptive_slam.cli.main``) and its Hydra
config.

Logs are generated from the simulated room: an RPLIDAR CSV (360 beams, clockwise degrees, mm) and
a CARMEN FLASER log (the 180 beams from −90° to +89°). ``sim:room`` (103 scans) is used where the
command needs a reference trajectory.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial import cKDTree

from adaptive_slam.cli import main
from adaptive_slam.config_build import build_dataclass
from adaptive_slam.datasets.scan import LaserScan
from adaptive_slam.geometry.trajectory import Trajectory2D
from adaptive_slam.metrics import ate
from adaptive_slam.sim import SimulatedRun, make_room, simulate_run
from adaptive_slam.slam2d.config import Slam2DConfig

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
N_SCANS = 30
METRIC_KEYS = ("n_scans", "n_skipped_scans", "seconds_total", "scans_per_second")
REFERENCE_KEYS = (
    "ate_rmse_m",
    "relations_trans_mean_m",
    "relations_trans_std_m",
    "relations_rot_mean_deg",
    "relations_rot_std_deg",
)


# --------------------------------------------------------------------------------------------------
# Log writers
# --------------------------------------------------------------------------------------------------


def write_rplidar_csv(path: Path, scans: list[LaserScan]) -> Path:
    """One row per beam: angle_deg (clockwise, 0-360), distance_mm, quality, scan_id."""
    lines = ["angle_deg,distance_mm,quality,scan_id"]
    for sid, scan in enumerate(scans):
        assert scan.quality is not None
        angle_cw = np.mod(-np.degrees(scan.angles), 360.0)
        for a, r, q in zip(angle_cw, scan.ranges, scan.quality, strict=True):
            lines.append(f"{a:.4f},{1000.0 * r:.1f},{int(q)},{sid}")
    path.write_text("\n".join(lines) + "\n")
    return path


def flaser_line(scan: LaserScan) -> str:
    """A FLASER message of the 180 beams at −90°, −89°, …, +89° of a 360-beam scan."""
    assert len(scan) == 360 and scan.logged_pose is not None and scan.odometry is not None
    ranges = scan.ranges[(270 + np.arange(180)) % 360]
    values = " ".join(f"{r:.4f}" for r in ranges)
    pose = " ".join(f"{v:.6f}" for v in scan.logged_pose)
    odom = " ".join(f"{v:.6f}" for v in scan.odometry)
    t = scan.timestamp
    return f"FLASER 180 {values} {pose} {odom} {t:.6f} simhost {t + 0.001:.6f}"


@pytest.fixture(scope="module")
def room_run() -> SimulatedRun:
    return simulate_run(make_room(0), n_scans=N_SCANS, seed=0)


@pytest.fixture(scope="module")
def csv_log(room_run: SimulatedRun, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_rplidar_csv(tmp_path_factory.mktemp("csv") / "room.csv", room_run.scans)


@pytest.fixture(scope="module")
def csv_default_out(csv_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The output folder of one default run on the CSV log, shared by several tests."""
    out = tmp_path_factory.mktemp("csv_out")
    assert main(["slam2d", "--log", str(csv_log), "--out", str(out), "--no-progress"]) == 0
    return out


def read_metrics(out: Path) -> dict[str, Any]:
    data = json.loads((out / "metrics.json").read_text())
    assert isinstance(data, dict)
    return data


def hidden_files(folder: Path) -> list[Path]:
    """Files or folders whose name starts with '.', anywhere under ``folder`` (the output set's
    manifest excepted: it is part of the set)."""
    from adaptive_slam.atomic import MANIFEST

    return [p for p in folder.rglob("*") if p.name.startswith(".") and p.name != MANIFEST]


def min_pair_distance(points: np.ndarray) -> float:
    dist, _ = cKDTree(points).query(points, k=2)
    return float(dist[:, 1].min())


# --------------------------------------------------------------------------------------------------
# slam2d outputs
# --------------------------------------------------------------------------------------------------


def test_slam2d_on_rplidar_csv_writes_all_outputs(
    csv_default_out: Path, room_run: SimulatedRun
) -> None:
    out = csv_default_out
    tum = np.loadtxt(out / "trajectory.tum", comments="#")
    assert tum.shape == (N_SCANS, 8)
    np.testing.assert_array_equal(tum[:, 0], np.arange(N_SCANS))  # CSV scans: time = index
    np.testing.assert_allclose(tum[:, 3:6], 0.0)  # z, qx, qy of planar poses
    np.testing.assert_allclose(np.linalg.norm(tum[:, 4:8], axis=1), 1.0, atol=1e-6)
    assert (out / "map.png").read_bytes()[:8] == PNG_MAGIC
    gmap = np.load(out / "map.npy")
    assert gmap.ndim == 2 and gmap.shape[1] == 2 and len(gmap) > 50
    metrics = read_metrics(out)
    for key in METRIC_KEYS:
        assert key in metrics
    assert metrics["n_scans"] == N_SCANS
    assert metrics["n_skipped_scans"] == 0
    assert metrics["seconds_total"] > 0
    assert metrics["scans_per_second"] == pytest.approx(N_SCANS / metrics["seconds_total"])
    assert metrics["map_points"] == len(gmap)
    assert metrics["n_malformed_lines"] == 0
    # the trajectory follows the simulated one (clockwise angles and mm converted right): with the
    # wrong angle sign it would be mirrored. Measured ATE 0.004 m.
    poses = np.column_stack([tum[:, 1], tum[:, 2], 2.0 * np.arctan2(tum[:, 6], tum[:, 7])])
    estimate = Trajectory2D(tum[:, 0], poses)
    truth = Trajectory2D(np.arange(N_SCANS, dtype=float), room_run.ground_truth.poses)
    assert ate(truth, estimate, associate="index").rmse_m < 0.05


def test_slam2d_outputs_are_atomic(csv_default_out: Path) -> None:
    from adaptive_slam.atomic import MANIFEST

    names = sorted(p.name for p in csv_default_out.iterdir() if p.name != MANIFEST)
    assert names == ["map.npy", "map.pgm", "map.png", "map.yaml", "metrics.json", "trajectory.tum"]
    assert sorted(json.loads((csv_default_out / MANIFEST).read_text())) == names
    assert hidden_files(csv_default_out) == []


def test_slam2d_prints_summary(
    csv_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        main(
            [
                "slam2d",
                "--log",
                str(csv_log),
                "--out",
                str(tmp_path),
                "--no-progress",
                "--no-loop-closure",
                "--mode",
                "scan2scan",
            ]
        )
        == 0
    )
    stdout = capsys.readouterr().out
    summary = json.loads(stdout[: stdout.index("}") + 1])
    assert summary["n_scans"] == N_SCANS
    assert summary["n_loop_closures"] == 0
    assert f"wrote {tmp_path / 'trajectory.tum'}" in stdout
    metrics = read_metrics(tmp_path)
    assert metrics["mode"] == "scan2scan" and metrics["loop_closure"] is False


def test_slam2d_sim_room_with_reference_and_snapshots(tmp_path: Path) -> None:
    out = tmp_path / "out"
    argv = [
        "slam2d",
        "--log",
        "sim:room",
        "--out",
        str(out),
        "--no-progress",
        "--reference",
        "log",
        "--snapshot-every",
        "20",
    ]
    assert main(argv) == 0
    metrics = read_metrics(out)
    for key in (*METRIC_KEYS, *REFERENCE_KEYS):
        assert key in metrics, key
    n = metrics["n_scans"]
    assert n == 103
    # measured: ATE 0.0024 m, relations 2.1 mm / 0.043 deg
    assert metrics["ate_rmse_m"] < 0.05
    assert metrics["relations_trans_mean_m"] < 0.02
    assert metrics["relations_rot_mean_deg"] < 0.5
    assert metrics["relations_trans_std_m"] >= 0 and metrics["relations_rot_std_deg"] >= 0
    # every closure is checked against the reference, and none is wrong in the simulated room
    assert metrics["loops_checked"] == metrics["n_loop_closures"]
    assert metrics["loops_wrong"] == 0 and metrics["loops_wrong_detail"] == []
    assert 0 <= metrics["revisits_beyond_search_radius"] <= metrics["revisits"]
    # snapshots at scans 0, 20, ..., 100
    snaps = sorted((out / "snapshots").glob("*.png"))
    expected = len(range(0, n, 20))
    assert expected == 6
    assert [p.name for p in snaps] == [f"frame_{i:06d}.png" for i in range(0, n, 20)]
    assert metrics["n_snapshots"] == expected
    assert all(p.read_bytes()[:8] == PNG_MAGIC for p in snaps)
    assert hidden_files(out) == []


def test_reference_log_without_poses_fails(
    csv_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        [
            "slam2d",
            "--log",
            str(csv_log),
            "--out",
            str(tmp_path / "o"),
            "--no-progress",
            "--reference",
            "log",
        ]
    )
    assert code == 2
    assert "has no pose fields" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------------
# Hydra overrides and config errors
# --------------------------------------------------------------------------------------------------


def test_hydra_override_changes_map_filter(
    csv_log: Path, csv_default_out: Path, tmp_path: Path
) -> None:
    # d_min 0.3 alone leaves no map points at all (measured on sim:room: 221 -> 0), because the
    # radius outlier filter (R = 0.25 m) then finds no neighbour for any point; R goes up with it.
    argv = [
        "slam2d",
        "--log",
        str(csv_log),
        "--out",
        str(tmp_path),
        "--no-progress",
        "slam.map_filter.d_min_m=0.3",
        "slam.map_filter.outlier_radius_m=0.5",
    ]
    assert main(argv) == 0
    default_map = np.load(csv_default_out / "map.npy")
    coarse_map = np.load(tmp_path / "map.npy")
    assert 10 < len(coarse_map) < 0.6 * len(default_map)
    assert min_pair_distance(coarse_map) >= 0.3
    assert min_pair_distance(default_map) >= 0.1


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("slam.tracking.no_such_key=1", "slam.tracking.no_such_key"),
        ("slam.tracking.local_map_keyframes=abc", "slam.tracking.local_map_keyframes"),
        ("slam.tracking.mode=sideways", "slam.tracking.mode"),
        ("slam.tracking.icp.max_iterations=0", "max_iterations"),
    ],
)
def test_bad_override_exits_2_naming_the_key(
    override: str, expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "never_written"
    code = main(["slam2d", "--log", "sim:room", "--out", str(out), "--no-progress", override])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("adaptive-slam: error:")
    assert expected in err
    assert not out.exists()  # stopped before any work


def test_unknown_simulated_world(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["slam2d", "--log", "sim:moon", "--out", str(tmp_path), "--no-progress"]) == 2
    assert "sim:moon" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------------
# Malformed CARMEN input
# --------------------------------------------------------------------------------------------------


@pytest.fixture
def carmen_with_bad_line(room_run: SimulatedRun, tmp_path: Path) -> tuple[Path, int]:
    lines = ["# generated from the simulated room", "PARAM robot_front_laser_max 12.0 nohost 0"]
    lines += [flaser_line(scan) for scan in room_run.scans[:20]]
    bad = lines[6].split(" ")
    bad[10] = "oops"  # a non-numeric range
    lines[6] = " ".join(bad)
    path = tmp_path / "room.log"
    path.write_text("\n".join(lines) + "\n")
    return path, 7  # 1-based line number of lines[6]


def test_malformed_carmen_line_exits_2_with_file_and_line(
    carmen_with_bad_line: tuple[Path, int], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, lineno = carmen_with_bad_line
    out = tmp_path / "strict"
    assert main(["slam2d", "--log", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{path}:{lineno}" in err
    assert "'oops'" in err
    assert not out.exists()


def test_lenient_skips_and_counts_malformed_line(
    carmen_with_bad_line: tuple[Path, int], tmp_path: Path
) -> None:
    path, _ = carmen_with_bad_line
    out = tmp_path / "lenient"
    argv = [
        "slam2d",
        "--log",
        str(path),
        "--out",
        str(out),
        "--no-progress",
        "--lenient",
        "--reference",
        "log",
    ]
    assert main(argv) == 0
    metrics = read_metrics(out)
    assert metrics["n_malformed_lines"] == 1
    assert metrics["n_scans"] == 19
    assert metrics["ate_rmse_m"] < 0.05  # 180-degree scans of the room still track (measured)
    assert len(np.loadtxt(out / "trajectory.tum", comments="#")) == 19


# --------------------------------------------------------------------------------------------------
# icp-ab
# --------------------------------------------------------------------------------------------------


def test_icp_ab_table_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["icp-ab", "--repeats", "2", "--out", str(tmp_path)]) == 0
    stdout = capsys.readouterr().out
    rows = [line for line in stdout.splitlines() if line.startswith("| ")]
    assert len(rows) == 4  # header + three variants
    assert [r.split("|")[1].strip() for r in rows[1:]] == ["svd", "gn_p2p", "gn_p2pl"]
    results = json.loads((tmp_path / "ab_results.json").read_text())
    assert [r["variant"] for r in results] == ["svd", "gn_p2p", "gn_p2pl"]
    p2pl = results[2]
    # measured (seed 0): 98.55 / 99.73 / 99.84 %, 9 iterations
    for key in ("accuracy_x_pct", "accuracy_y_pct", "accuracy_theta_pct"):
        assert p2pl[key] > 95.0
    assert p2pl["true_x_cm"] == pytest.approx(9.5)
    assert p2pl["true_y_cm"] == pytest.approx(55.5)
    assert p2pl["true_theta_deg"] == pytest.approx(30.0)
    assert p2pl["iterations"] < min(r["iterations"] for r in results[:2])
    assert hidden_files(tmp_path) == []


# --------------------------------------------------------------------------------------------------
# Every YAML config composes and builds
# --------------------------------------------------------------------------------------------------


def _config_names() -> list[str]:
    """The primary configs of the ``slam2d`` and ``localize`` commands (``config.yaml``, the
    ``train`` tree, and the group options are covered by tests/test_config.py)."""
    root = Path(str(resources.files("adaptive_slam.conf")))
    return sorted(p.stem for p in root.glob("*.yaml") if p.stem != "config")


def test_conf_has_yaml_files() -> None:
    assert {"slam2d", "localize"} <= set(_config_names())


@pytest.mark.parametrize("name", _config_names())
def test_every_config_composes_and_builds(name: str) -> None:
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from adaptive_slam.lidar.localizer import FrontEndConfig
    from adaptive_slam.lidar.race_scenario import ScenarioConfig

    with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
        cfg = compose(name)
    container = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(container, dict)
    if name == "slam2d":
        slam = build_dataclass(Slam2DConfig, container["slam"], prefix="slam")  # type: ignore[arg-type]
        # the primary config spells out the dataclass defaults
        assert slam == Slam2DConfig()
    elif name == "localize":
        fe = build_dataclass(FrontEndConfig, container["frontend"], prefix="frontend")  # type: ignore[arg-type]
        sc = build_dataclass(ScenarioConfig, container["scenario"], prefix="scenario")  # type: ignore[arg-type]
        assert fe.params["max_range_m"] == 40.0  # the default frontend is initial_tuned
        assert sc == ScenarioConfig()
    else:
        pytest.fail(f"no build check for the primary config {name}")


def test_outputs_have_the_default_file_permissions(tmp_path: Path) -> None:
    import os
    import stat

    assert main(["slam2d", "--log", "sim:room", "--out", str(tmp_path), "--no-progress"]) == 0
    umask = os.umask(0)
    os.umask(umask)
    for name in ("trajectory.tum", "map.png", "map.npy", "metrics.json"):
        mode = stat.S_IMODE((tmp_path / name).stat().st_mode)
        assert mode == 0o666 & ~umask, (name, oct(mode))


def test_slam2d_relations_file_on_a_shifted_clock(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a relations file recorded on another clock (the published Intel relations are 976052857 s
    # ahead of the shared corrected log): with the offset given, every relation matches a scan;
    # without it none does, and the run stops with an error naming both time spans
    from adaptive_slam.cli import load_log
    from adaptive_slam.datasets import Relations, write_relations
    from adaptive_slam.geometry import se2

    scans = load_log("sim:room").scans
    times = np.array([scan.timestamp for scan in scans])
    poses = np.array([scan.logged_pose for scan in scans])
    pairs = [(i, i + 1) for i in range(0, 100, 3)] + [(0, 60), (10, 90)]
    i1, i2 = np.array(pairs).T
    offset = 1000.0
    path = tmp_path / "room.relations"
    delta = se2.between_many(poses[i1], poses[i2])
    relations = Relations(times[i1] + offset, times[i2] + offset, delta)
    write_relations(path, relations)
    out = tmp_path / "out"
    argv = ["slam2d", "--log", "sim:room", "--out", str(out), "--no-progress"]
    argv += ["--relations", str(path), f"relations_time_offset_s={offset}"]
    assert main(argv) == 0
    metrics = read_metrics(out)
    assert metrics["relations_source"] == "relations file"
    assert metrics["relations_n_relations"] == len(pairs) and metrics["relations_n_unmatched"] == 0
    assert metrics["relations_trans_mean_m"] < 0.02  # measured: 2.1 mm
    assert main(argv[:-1] + ["--out", str(tmp_path / "unshifted")]) != 0
    assert "relations span [1000.000000, 1040.000000] s" in capsys.readouterr().err


def test_relations_match_the_scans_clock_where_the_time_base_is_indices() -> None:
    # two scans share a timestamp (as in several real logs), so the trajectory is timed by scan
    # index; a relations file is still matched on the scans' own times, except at the two scans
    # whose shared stamp would make the look-up ambiguous
    from dataclasses import replace

    from adaptive_slam.cli import load_log
    from adaptive_slam.datasets import Relations, ScanLog
    from adaptive_slam.geometry import se2
    from adaptive_slam.slam2d.run import run_slam2d

    scans = load_log("sim:room").scans[:40]
    scans[21] = replace(scans[21], timestamp=scans[20].timestamp)
    times = np.array([scan.timestamp for scan in scans])
    poses = np.array([scan.logged_pose for scan in scans])
    i1 = np.arange(0, 39)
    relations = Relations(times[i1], times[i1 + 1], se2.between_many(poses[i1], poses[i1 + 1]))
    run = run_slam2d(ScanLog(scans, Path("sim:room")), Slam2DConfig(), relations=relations)
    np.testing.assert_array_equal(run.trajectory.timestamps, np.arange(40.0))  # index time base
    # relations 19→20, 20→21 and 21→22 touch the shared stamp
    assert run.metrics["relations_n_relations"] == 36 and run.metrics["relations_n_unmatched"] == 3
    assert run.metrics["relations_trans_mean_m"] < 0.02
