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
