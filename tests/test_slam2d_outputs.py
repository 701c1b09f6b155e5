"""What an AGV team takes from a ``slam2d`` run besides the trajectory: ``groundtruth.tum`` for
evo, and the ROS map_server / Nav2 occupancy grid (``map.pgm`` + ``map.yaml``).

One ``sim:room`` run (103 scans, ``--reference log``) is shared by the tests of this module."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from adaptive_slam.cli import load_log, main
from adaptive_slam.geometry.trajectory import Trajectory2D, read_trajectory
from adaptive_slam.slam2d.run import groundtruth_on_trajectory


@pytest.fixture(scope="module")
def room_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("room") / "out"
    argv = ["slam2d", "--log", "sim:room", "--reference", "log", "--out", str(out)]
    assert main([*argv, "--no-progress"]) == 0
    return out


def test_groundtruth_tum_has_the_trajectory_stamps_and_the_reference_poses(
    room_out: Path,
) -> None:
    truth = read_trajectory(room_out / "groundtruth.tum")
    est = read_trajectory(room_out / "trajectory.tum")
    np.testing.assert_array_equal(truth.timestamps, est.timestamps)
    reference = load_log("sim:room").logged_trajectory()
    assert reference is not None
    np.testing.assert_allclose(truth.poses, reference.poses, atol=1e-8)  # its own frame
    metrics = json.loads((room_out / "metrics.json").read_text())
    assert metrics["groundtruth_poses"] == len(est) == 103


def test_evo_ape_runs_straight_on_groundtruth_and_trajectory(
    room_out: Path, tmp_path: Path
) -> None:
    evo_ape = Path(sys.executable).parent / "evo_ape"
    if not evo_ape.exists():
        pytest.skip(f"evo's console script is not installed beside {sys.executable}")
    env = {**os.environ, "HOME": str(tmp_path)}  # evo writes ~/.evo/settings.json on first use
    done = subprocess.run(
        [str(evo_ape), "tum", "groundtruth.tum", "trajectory.tum", "-a"],
        cwd=room_out,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    fields = dict(line.split() for line in done.stdout.splitlines() if len(line.split()) == 2)
    # the same figure as metrics.json's ate_rmse_m (measured 0.0024 m), from evo's own reader
    metrics = json.loads((room_out / "metrics.json").read_text())
    assert float(fields["rmse"]) == pytest.approx(metrics["ate_rmse_m"], rel=1e-3)
    assert float(fields["rmse"]) < 0.05


def test_groundtruth_takes_the_nearest_reference_pose_and_leaves_out_unmatched_stamps() -> None:
    reference = Trajectory2D(
        np.array([0.0, 1.0, 2.004, 5.0]), np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [5, 0, 0]])
    )
    trajectory = Trajectory2D(np.array([0.0, 1.0, 2.0, 3.0]), np.zeros((4, 3)))
    truth = groundtruth_on_trajectory(reference, trajectory)
    np.testing.assert_array_equal(truth.timestamps, [0.0, 1.0, 2.0])  # 3.0 has no pose near
    np.testing.assert_array_equal(truth.poses[:, 0], [0.0, 1.0, 2.0])


def test_no_groundtruth_without_a_reference(tmp_path: Path) -> None:
    out = tmp_path / "out"
    argv = ["slam2d", "--log", "sim:room", "--out", str(out), "--no-progress", "--no-loop-closure"]
    assert main([*argv, "--mode", "scan2scan"]) == 0
    assert not (out / "groundtruth.tum").exists()
    assert "groundtruth_poses" not in json.loads((out / "metrics.json").read_text())


# --------------------------------------------------------------------------------------------------
# occupancy grid: map.pgm + map.yaml
# --------------------------------------------------------------------------------------------------
BOX = (4.0, 3.0)  # a hand-made room: walls x = 0, x = 4, y = 0, y = 3


def box_scan(pose: np.ndarray, n_beams: int = 360) -> np.ndarray:
    """End points (sensor frame) of ``n_beams`` beams from ``pose`` inside :data:`BOX`."""
    angles = np.linspace(-np.pi, np.pi, n_beams, endpoint=False)
    c, s = np.cos(pose[2] + angles), np.sin(pose[2] + angles)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (BOX[0] - pose[0]) / c, -pose[0] / c)
        ty = np.where(s > 0, (BOX[1] - pose[1]) / s, -pose[1] / s)
    r = np.minimum(np.abs(tx), np.abs(ty))
    return np.column_stack([r * np.cos(angles), r * np.sin(angles)])


def test_grid_of_a_hand_made_room_has_walls_free_inside_unknown_outside() -> None:
    from adaptive_slam.slam2d.occupancy import FREE, OCCUPIED, UNKNOWN, GridConfig, build_grid

    # 12 keyframes round the room (a free cell needs 4 misses: logit(0.4) · 4 < logit(0.196))
    s = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    poses = np.column_stack([2.0 + 1.3 * np.cos(s), 1.5 + 0.9 * np.sin(s), s + np.pi / 2])
    cfg = GridConfig(resolution_m=0.05)
    grid = build_grid(poses, [box_scan(p) for p in poses], cfg)
    classes = grid.classes(cfg)
    t = np.linspace(0.1, 0.9, 50)[:, None]
    walls = np.vstack(
        [
            t * [BOX[0], 0],
            t * [BOX[0], 0] + [0, BOX[1]],
            t * [0, BOX[1]],
            t * [0, BOX[1]] + [BOX[0], 0],
        ]
    )
    rc = grid.cell_of(walls)
    # every wall point lies in an occupied cell or next to one (the wall is on a cell boundary)
    near = [(classes[r - 1 : r + 2, c - 1 : c + 2] == OCCUPIED).any() for r, c in rc.tolist()]
    assert all(near)
    rows, cols = np.indices(grid.shape)
    centres = grid.origin + (np.stack([cols, rows], axis=-1) + 0.5) * grid.resolution_m
    x, y = centres[..., 0], centres[..., 1]
    inside = (x > 0.1) & (x < BOX[0] - 0.1) & (y > 0.1) & (y < BOX[1] - 0.1)
    outside = (x < -0.1) | (x > BOX[0] + 0.1) | (y < -0.1) | (y > BOX[1] + 0.1)
    assert (classes[inside] == FREE).mean() > 0.99
    assert (classes[outside] == UNKNOWN).all()
    assert outside.sum() > 1000  # the grid has an unknown border around the room
    # the wall cells are occupied, not only near walls: ~4 walls of 0.05 m cells
    n_occ = int((classes == OCCUPIED).sum())
    assert 2 * (BOX[0] + BOX[1]) / 0.05 * 0.8 < n_occ < 2 * (BOX[0] + BOX[1]) / 0.05 * 2.5


def test_grid_log_odds_follow_the_sensor_model_and_clamp() -> None:
    from adaptive_slam.slam2d.occupancy import GridConfig, build_grid, logit

    cfg = GridConfig()
    # one beam along +x from (0.025, 0.025) to (1.025, 0.025), the same keyframe 10 times
    poses = np.tile([[0.025, 0.025, 0.0]], (10, 1))
    grid = build_grid(poses, [np.array([[1.0, 0.0]])] * 10, cfg)
    end = tuple(grid.cell_of(np.array([[1.025, 0.025]]))[0])
    mid = tuple(grid.cell_of(np.array([[0.5, 0.025]]))[0])
    assert grid.log_odds[end] == pytest.approx(logit(cfg.p_max), abs=1e-6)  # 10 hits, clamped
    assert grid.log_odds[mid] == pytest.approx(logit(cfg.p_min), abs=1e-6)  # 10 misses, clamped
    once = build_grid(poses[:1], [np.array([[1.0, 0.0]])], cfg)
    assert once.log_odds[end] == pytest.approx(logit(cfg.p_hit), abs=1e-6)
    assert once.log_odds[mid] == pytest.approx(logit(cfg.p_miss), abs=1e-6)
    before_end = (end[0], end[1] - 1)  # the cell before the end point is not cleared
    assert once.log_odds[before_end] == 0.0
    assert once.log_odds[0, 0] == 0.0  # never observed


def read_map(out: Path) -> tuple[dict[str, object], np.ndarray]:
    import yaml
    from PIL import Image

    meta = yaml.safe_load((out / "map.yaml").read_text())
    with Image.open(out / str(meta["image"])) as im:
        assert im.mode == "L"
        image = np.asarray(im)
    return meta, image


def test_map_yaml_is_what_map_server_reads_and_maps_a_wall_point_to_its_pixel(
    room_out: Path,
) -> None:
    from adaptive_slam.geometry import se2

    meta, image = read_map(room_out)
    assert meta["image"] == "map.pgm" and meta["mode"] == "trinary" and meta["negate"] == 0
    assert meta["occupied_thresh"] == 0.65 and meta["free_thresh"] == 0.196
    assert meta["resolution"] == 0.05
    origin = meta["origin"]
    assert isinstance(origin, list) and len(origin) == 3 and origin[2] == 0.0
    assert set(np.unique(image).tolist()) == {0, 205, 254}
    metrics = json.loads((room_out / "metrics.json").read_text())
    assert image.shape == (metrics["grid_height_cells"], metrics["grid_width_cells"])
    assert (image == 0).sum() == metrics["grid_cells_occupied"]

    # the room's own walls (world frame), in the SLAM's frame (its first scan's)
    reference = load_log("sim:room").logged_trajectory()
    assert reference is not None
    to_slam = se2.inverse(reference.poses[0])

    def pixels(world: np.ndarray) -> np.ndarray:
        xy = se2.transform_points(to_slam, world)
        col = np.floor((xy[:, 0] - origin[0]) / meta["resolution"]).astype(int)
        row = image.shape[0] - 1 - np.floor((xy[:, 1] - origin[1]) / meta["resolution"]).astype(int)
        assert ((row >= 0) & (row < image.shape[0]) & (col >= 0) & (col < image.shape[1])).all()
        return np.column_stack([row, col])

    ys = np.linspace(0.5, 4.5, 9)
    xs = np.linspace(0.5, 2.5, 5)
    walls = np.vstack([np.column_stack([0 * ys, ys]), np.column_stack([xs, 0 * xs + 5.0])])
    for r, c in pixels(walls).tolist():
        assert (image[r - 1 : r + 2, c - 1 : c + 2] == 0).any(), (r, c)
    # the route is free, the table's inside and the space beyond the west wall unknown
    for r, c in pixels(np.array([[0.7, 1.0], [2.5, 0.5], [4.6, 2.0], [2.5, 3.6]])).tolist():
        assert image[r, c] == 254
    for r, c in pixels(np.array([[2.5, 1.8], [-0.3, 2.5], [-0.3, 1.0]])).tolist():
        assert image[r, c] == 205


def test_grid_resolution_is_a_checked_config_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    argv = ["slam2d", "--log", "sim:room", "--out", str(out), "--no-progress"]
    assert main([*argv, "slam.grid.resolution_m=0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "slam.grid.resolution_m" in err[0]
    assert not out.exists()
    # a grid too fine for its area: one line naming the key after the run, nothing written
    assert main([*argv, "--mode", "scan2scan", "slam.grid.resolution_m=0.0005"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "slam.grid.resolution_m=0.0005" in err[0] and "cells" in err[0]
    assert not out.exists()
    assert main([*argv, "--mode", "scan2scan", "slam.grid.resolution_m=0.1"]) == 0
    meta, image = read_map(out)
    assert meta["resolution"] == 0.1
    metrics = json.loads((out / "metrics.json").read_text())
    assert image.shape == (metrics["grid_height_cells"], metrics["grid_width_cells"])
