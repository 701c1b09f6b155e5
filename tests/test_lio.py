"""Issue 16 A/D: the LIO back-end — the factor graph recovers a known trajectory and bias, the
IMU preintegration against the simulator's truth, Scan Context retrieval, the decision hooks, an
end-to-end run on a tiny simulated drive through the CLI, and bad inputs exit 2. Tiny fixtures:
every test runs in seconds."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import gtsam
import numpy as np
import pytest

from adaptive_slam.cli import main
from adaptive_slam.geometry import se3
from adaptive_slam.lio import scan_context as sc
from adaptive_slam.lio.decisions import HeuristicDecisions, KeyframeCandidate, LoopCandidate
from adaptive_slam.lio.frontend import deskew
from adaptive_slam.lio.graph import KeyframeGraph, KeyframeState, pose_sigmas
from adaptive_slam.lio.imu import ImuNoiseModel, predict_poses, preintegrate, to_bias
from adaptive_slam.lio.slam import LioConfig, LioSlam
from adaptive_slam.lio.synthetic import rounded_rectangle, street_scene
from adaptive_slam.sim.imu import ImuNoise, simulate_imu
from adaptive_slam.sim.lidar3d import LidarModel, cast_scan
from adaptive_slam.sim.urban import UrbanConfig
from adaptive_slam.sim.urban_drive import simulate_urban_drive
from adaptive_slam.sim.vehicle import Drive, DriveConfig, simulate_drive

sys.path.insert(0, str(Path(__file__).parent))
from test_lio_data import _write_kitti_poses  # noqa: E402  (the S-curve KITTI poses fixture)

TINY_LIDAR = LidarModel(n_rings=64, n_columns=256, max_range_m=60.0)
TINY_WORLD = UrbanConfig(ground_margin_m=30.0, ground_resolution_m=3.0)


def _block_drive() -> Drive:
    """One lap round a 60 × 40 m block at 4–8 m/s with three speed changes (turns, braking)."""
    cfg = DriveConfig(
        v_max_mps=8.0,
        v_min_mps=4.0,
        a_lat_mps2=3.0,
        a_accel_mps2=1.5,
        a_brake_mps2=2.0,
        speed_scale_jitter=0.0,
        sensor_height_m=1.8,
        laps=1,
        smoothing_m=2.0,
        speed_changes_per_lap=3,
    )
    return simulate_drive(rounded_rectangle(60.0, 40.0, 12.0), cfg, np.random.default_rng(0))


@pytest.mark.parametrize("bias_bound", [None, (1.0, 0.03)])
def test_factor_graph_recovers_a_known_trajectory_and_bias(
    bias_bound: tuple[float, float] | None,
) -> None:
    """IMU with a constant unknown bias (no white noise) + exact relative-pose factors every
    0.5 s: iSAM2 recovers the bias (from a zero prior), the velocities (from a 0.6 m/s wrong
    prior) and the poses — also with a zero-mean bias bound on every keyframe (an observable
    bias inside the bound is not pulled to zero)."""
    drive = _block_drive()
    noise = ImuNoise(0.0, 0.0, 0.0, 0.0, acc_bias_init_std=0.1, gyro_bias_init_std=3e-3)
    imu = simulate_imu(drive, rate_hz=100.0, noise=noise, rng=np.random.default_rng(1))
    true_ba, true_bg = imu.acc_bias[0], imu.gyro_bias[0]
    assert np.allclose(imu.acc_bias, true_ba) and np.linalg.norm(true_ba) > 0.05
    params = ImuNoiseModel().params()
    times = np.arange(0.0, 20.0, 0.5)
    truth, vel = drive.pose_at(times), drive.velocity_at(times)
    graph = KeyframeGraph(bias_bound_sigmas=bias_bound)
    graph.add_first(KeyframeState(truth[0], vel[0] + [0.5, -0.3, 0.1], np.zeros(3), np.zeros(3)))
    for k in range(1, len(times)):
        prev = graph.state(k - 1)
        pim = preintegrate(params, imu, times[k - 1], times[k], prev.bias())
        nav = pim.predict(prev.nav_state(), prev.bias())
        guess = KeyframeState(nav.pose().matrix(), nav.velocity(), prev.acc_bias, prev.gyro_bias)
        graph.add_keyframe(guess, se3.between(truth[k - 1], truth[k]), pose_sigmas(1e-3, 1e-2), pim)
    states = [graph.state(k) for k in range(len(times))]
    # priors on X0, V0, B0; IMU + odometry factor per keyframe; the bound on each later one
    assert graph.n_factors == 3 + (2 + (bias_bound is not None)) * (len(times) - 1)
    last = states[-1]
    assert np.linalg.norm(last.acc_bias - true_ba) < 0.1 * np.linalg.norm(true_ba)
    assert np.linalg.norm(last.gyro_bias - true_bg) < 0.1 * np.linalg.norm(true_bg)
    assert max(np.linalg.norm(s.velocity - v) for s, v in zip(states, vel, strict=True)) < 0.05
    assert max(se3.translation_error(s.pose, t) for s, t in zip(states, truth, strict=True)) < 0.1


def test_imu_graph_anchored_on_lidar_poses_recovers_bias_and_velocity() -> None:
    """The separate IMU graph (LIO-SAM's imuPreintegration, ``LioConfig.imu_graph="separate"``):
    nodes every 0.1 s held by priors at the poses (here the truth, with LIO-SAM's loose
    correction noise) and the preintegrated IMU between them recover an unknown constant bias
    and the velocities from a 0.6 m/s wrong prior; a new window started from the last node's
    marginals (as LIO-SAM's reset) keeps the bias."""
    drive = _block_drive()
    noise = ImuNoise(0.0, 0.0, 0.0, 0.0, acc_bias_init_std=0.1, gyro_bias_init_std=3e-3)
    imu = simulate_imu(drive, rate_hz=100.0, noise=noise, rng=np.random.default_rng(1))
    true_ba, true_bg = imu.acc_bias[0], imu.gyro_bias[0]
    params = ImuNoiseModel().params()
    times = np.arange(0.0, 12.0, 0.1)
    truth, vel = drive.pose_at(times), drive.velocity_at(times)
    graph = KeyframeGraph(prior_pose_sigmas=(1e-3, 1e-3, 1e-3))
    graph.add_first(KeyframeState(truth[0], vel[0] + [0.5, -0.3, 0.1], np.zeros(3), np.zeros(3)))
    correction = pose_sigmas(0.05, 0.1)
    for k in range(1, len(times)):
        prev = graph.state(k - 1)
        pim = preintegrate(params, imu, times[k - 1], times[k], prev.bias())
        nav = pim.predict(prev.nav_state(), prev.bias())
        guess = KeyframeState(truth[k], nav.velocity(), prev.acc_bias, prev.gyro_bias)
        assert graph.add_anchored(guess, correction, pim) == k
    assert graph.n_factors == 3 + 2 * (len(times) - 1)  # priors; pose prior + IMU per node
    last = graph.state(len(times) - 1)
    assert np.linalg.norm(last.acc_bias - true_ba) < 0.1 * np.linalg.norm(true_ba)
    assert np.linalg.norm(last.gyro_bias - true_bg) < 0.1 * np.linalg.norm(true_bg)
    assert np.linalg.norm(last.velocity - vel[-1]) < 0.05
    v_noise, b_noise = graph.marginal_noise(len(times) - 1)
    window = KeyframeGraph(prior_pose_sigmas=(0.05, 0.05, 0.1))
    window.add_first(last, v_noise, b_noise)
    assert np.allclose(window.state(0).acc_bias, last.acc_bias)
    with pytest.raises(ValueError, match="IMU graph"):
        KeyframeGraph(use_imu=False).add_anchored(guess, correction, pim)


@pytest.mark.parametrize(
    ("noise", "tol_m", "tol_deg"), [(ImuNoise.noiseless(), 5e-3, 0.1), (ImuNoise(), 2e-2, 0.2)]
)
def test_preintegration_against_the_simulators_truth(
    noise: ImuNoise, tol_m: float, tol_deg: float
) -> None:
    """1 s of IMU propagated from the true state with the true bias stays on the drive's own
    continuous-time motion (curves and speed changes included)."""
    drive = _block_drive()
    imu = simulate_imu(drive, rate_hz=100.0, noise=noise, rng=np.random.default_rng(1))
    params = ImuNoiseModel().params()
    for t0 in (3.0, 8.0, 14.0):
        pose = drive.pose_at(t0)
        state = gtsam.NavState(gtsam.Rot3(pose[:3, :3]), pose[:3, 3], drive.velocity_at(t0))
        k = int(np.searchsorted(imu.times, t0))
        bias = to_bias(imu.acc_bias[k], imu.gyro_bias[k])
        query = t0 + np.array([0.1, 0.5, 1.0])
        poses, vels = predict_poses(params, imu, state, t0, bias, query)
        truth = drive.pose_at(query)
        for est, ref in zip(poses, truth, strict=True):
            assert se3.translation_error(est, ref) < tol_m
            assert np.degrees(se3.rotation_error_rad(est, ref)) < tol_deg
        assert np.all(np.linalg.norm(vels - drive.velocity_at(query), axis=1) < 0.02)


def test_local_map_keeps_one_keyframe_every_density_metres() -> None:
    """LocalMap.select: of the last n keyframes, the newest and then one every ``density_m``
    walking back along the path (0: all of them)."""
    from adaptive_slam.lio.frontend import LocalMap

    poses = np.repeat(np.eye(4)[None], 30, axis=0)
    poses[:, 0, 3] = 0.8 * np.arange(30)  # a keyframe every 0.8 m
    assert LocalMap(20, 0.4, 1).select(poses) == list(range(10, 30))
    kept = LocalMap(20, 0.4, 1, density_m=2.0).select(poses)
    assert kept[-1] == 29 and kept[0] >= 10
    gaps = np.diff(poses[kept, 0, 3])
    assert np.all(gaps >= 2.0 - 1e-9) and np.all(gaps < 2.0 + 0.8)
    assert LocalMap(20, 0.4, 1, density_m=2.0).select(poses[:1]) == [0]


def test_accelerometer_levelling_takes_out_the_cars_acceleration() -> None:
    """The initialisation's fallback (``accelerometer_gravity``) on 1 s windows of a drive with
    turns and speed changes, from poses at 10 Hz: gravity within 0.6° of the truth at the
    median and 3° at worst (a curve's entry: the cubic's velocity change), where the
    uncompensated mean specific force (the first version's fallback) is off by > 3° at the
    median; the first velocity within 0.3 m/s."""
    from adaptive_slam.lio.slam import accelerometer_gravity

    drive = _block_drive()
    imu = simulate_imu(drive, rate_hz=100.0, noise=ImuNoise(), rng=np.random.default_rng(3))
    down = np.array([0.0, 0.0, -1.0])
    ours, plain = [], []
    for t0 in np.arange(1.0, 30.0, 0.25):
        stamps = t0 + np.arange(11) * 0.1
        poses = list(drive.pose_at(stamps))
        g, v0 = accelerometer_gravity(stamps, poses, imu.times, imu.acc)
        ours.append(np.degrees(np.arccos(g @ down / np.linalg.norm(g))))
        assert np.linalg.norm(v0 - drive.velocity_at(np.array([t0]))[0]) < 0.3
        sel = (imu.times >= stamps[0]) & (imu.times <= stamps[-1])
        rot = drive.pose_at(imu.times[sel])[:, :3, :3]
        mean_f = -np.einsum("kij,kj->ki", rot, imu.acc[sel]).mean(axis=0)
        plain.append(np.degrees(np.arccos(mean_f @ down / np.linalg.norm(mean_f))))
    assert np.median(ours) < 0.6 and max(ours) < 3.0
    assert np.median(plain) > 3.0


def test_deskew_undoes_the_sweeps_motion() -> None:
    """A sweep cast while driving at 8 m/s and turning: de-skewed with the true motion it lands
    on the static sweep from the start pose (within the range noise)."""
    path = rounded_rectangle(60.0, 40.0, 12.0)
    scene = street_scene(path, seed=0)
    lidar = LidarModel(n_rings=16, n_columns=256, range_noise_m=0.0, max_range_m=60.0)
    drive = _block_drive()
    t0 = 9.0  # in the first turn
    moving = cast_scan(scene, lidar, drive.pose_at, np.random.default_rng(0), stamp=t0)
    knots = np.linspace(0.0, 0.1, 6)
    start = drive.pose_at(t0)
    rel = np.einsum("ij,kjl->kil", se3.inverse(start), drive.pose_at(t0 + knots))
    assert moving.times is not None
    fixed = deskew(moving.points, moving.times, knots, rel)
    world = fixed @ start[:3, :3].T + start[:3, 3]
    raw_world = moving.points @ start[:3, :3].T + start[:3, 3]
    import open3d as o3d

    def off_surface(points: np.ndarray) -> float:
        """95th percentile of the distance to the scene of the points off the ground (on the
        ground the distortion slides within the plane)."""
        query = o3d.core.Tensor(points[points[:, 2] > 0.3].astype(np.float32))
        return float(np.percentile(np.abs(scene.compute_distance(query).numpy()), 95))

    assert off_surface(world) < 0.01
    assert off_surface(raw_world) > 5 * off_surface(world)


def _cast(scene: object, pose: np.ndarray) -> np.ndarray:
    lidar = LidarModel(n_rings=32, n_columns=512, max_range_m=80.0)
    return cast_scan(scene, lidar, pose, np.random.default_rng(0)).points


def test_scan_context_retrieves_a_revisit_and_rejects_a_non_revisit() -> None:
    """Five places round the block; a revisit of place 1 (0.7 m aside, turned by 40°) retrieves
    place 1 with the turn as its yaw; with place 1 not eligible, the best other place is farther
    than the threshold."""
    path = rounded_rectangle(120.0, 80.0, 15.0)
    scene = street_scene(path, seed=3)
    cfg = sc.ScanContextConfig()
    db = sc.ScanContextDatabase(cfg)
    places = [path[i] for i in np.linspace(0, len(path) - 1, 5, endpoint=False).astype(int)]
    for xy in places:
        db.add(_cast(scene, se3.from_xyz_ypr([xy[0], xy[1], 1.8], 0.0)))
    yaw = np.radians(40.0)
    revisit = se3.from_xyz_ypr([places[1][0] + 0.5, places[1][1] + 0.5, 1.8], yaw)
    query = sc.descriptor(_cast(scene, revisit), cfg)
    hit = db.query(query, np.ones(len(db), bool))
    assert hit.index == 1
    assert hit.distance < cfg.distance_threshold
    assert abs(np.degrees(hit.yaw) - 40.0) <= 360.0 / cfg.n_sectors
    others = np.ones(len(db), bool)
    others[1] = False
    miss = db.query(query, others)
    assert miss.index != 1 and miss.distance > cfg.distance_threshold


def _kf(**changes: float | bool | int) -> KeyframeCandidate:
    base = dict(
        sweep=5,
        stamp=0.5,
        delta_translation_m=0.5,
        delta_rotation_rad=0.01,
        time_since_keyframe_s=0.2,
        speed_mps=5.0,
        inlier_ratio=0.9,
        fitness_m2=0.02,
        converged=True,
        iterations=4,
        n_keyframes=3,
        n_factors=9,
        last_optimisation_ms=1.0,
        loop_attempts=0,
    )
    base.update(changes)
    return KeyframeCandidate(**base)  # type: ignore[arg-type]


def test_heuristic_rules() -> None:
    """LIO-SAM's 1 m / 0.2 rad, the registration-quality term and its forced fallback; the loop
    rule's radius, time gap, Scan Context threshold and rate limit."""
    h = HeuristicDecisions()
    assert not h.keyframe(_kf())
    assert h.keyframe(_kf(delta_translation_m=1.0))
    assert h.keyframe(_kf(delta_rotation_rad=0.2))
    assert not h.keyframe(_kf(delta_translation_m=1.5, inlier_ratio=0.3))
    assert not h.keyframe(_kf(delta_translation_m=1.5, converged=False))
    assert h.keyframe(_kf(delta_translation_m=5.0, inlier_ratio=0.1))
    loop = dict(
        keyframe=50,
        sweep=400,
        stamp=40.0,
        radius_index=3,
        radius_distance_m=10.0,
        radius_time_gap_s=35.0,
        sc_index=-1,
        sc_distance=2.0,
        sc_yaw_rad=0.0,
        sc_time_gap_s=0.0,
        sc_distance_m=np.inf,
        time_since_attempt_s=5.0,
        n_keyframes=51,
        n_factors=150,
        loop_attempts=0,
        loops_accepted=0,
    )
    assert h.attempt_loop(LoopCandidate(**loop)) == "radius"  # type: ignore[arg-type]
    for bad in ({"radius_distance_m": 16.0}, {"radius_time_gap_s": 29.0}):
        assert h.attempt_loop(LoopCandidate(**{**loop, **bad})) == "none"  # type: ignore[arg-type]
    sc_loop = {
        **loop,
        "radius_index": -1,
        "sc_index": 7,
        "sc_distance": 0.15,
        "sc_time_gap_s": 40.0,
    }
    assert h.attempt_loop(LoopCandidate(**sc_loop)) == "scan_context"  # type: ignore[arg-type]
    far = {**sc_loop, "sc_distance": 0.25}
    assert h.attempt_loop(LoopCandidate(**far)) == "none"  # type: ignore[arg-type]
    soon = {**loop, "time_since_attempt_s": 0.5}
    assert h.attempt_loop(LoopCandidate(**soon)) == "none"  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def tiny_drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """40 sweeps (4 s, 31 m) of a 64 × 256 LiDAR along the S-curve through the urban world
    (16 rings lose the track there, with or without the IMU)."""
    tmp = tmp_path_factory.mktemp("lio_drive")
    out = tmp / "drive"
    simulate_urban_drive(
        _write_kitti_poses(tmp / "poses.txt"),
        out,
        frames=40,
        seed=1,
        lidar=TINY_LIDAR,
        urban=TINY_WORLD,
    )
    return out


class _EveryOther:
    """A controller that takes a keyframe every other sweep and never tries a loop."""

    def __init__(self) -> None:
        self.seen: list[KeyframeCandidate] = []

    def keyframe(self, candidate: KeyframeCandidate) -> bool:
        self.seen.append(candidate)
        return candidate.sweep % 2 == 0

    def attempt_loop(self, candidate: LoopCandidate) -> str:
        return "none"


def test_a_controller_takes_over_the_decisions(tiny_drive: Path) -> None:
    """The hooks are what decides: a custom controller's keyframes are the graph's, every
    decision it took is logged with its inputs; same input, same result."""
    from adaptive_slam.datasets.lio_sequence import read_lio_sequence

    seq = read_lio_sequence(tiny_drive)
    ctrl = _EveryOther()
    slam = LioSlam(seq.imu, LioConfig(), decisions=ctrl)  # type: ignore[arg-type]
    for i in range(20):
        slam.step(seq.scan(i))
    assert [c.sweep for c in ctrl.seen] == list(range(1, 20))
    assert slam.kf_sweep == [0] + list(range(2, 20, 2))
    rows = [r for r in slam.log.rows if r["kind"] == "keyframe"]
    assert [r["decision"] for r in rows] == [int(s % 2 == 0) for s in range(1, 20)]
    assert rows[3]["inlier_ratio"] == ctrl.seen[3].inlier_ratio
    again = LioSlam(seq.imu, LioConfig(), decisions=_EveryOther())  # type: ignore[arg-type]
    for i in range(20):
        again.step(seq.scan(i))
    assert np.array_equal(again.trajectory()[1], slam.trajectory()[1])


def test_separate_imu_graph_follows_the_sweeps_and_re_anchors_after_a_loop(
    tiny_drive: Path,
) -> None:
    """With ``imu_graph="separate"`` the IMU graph gets a node at every sweep after the
    initialisation, the keyframe graph none of the IMU factors; a loop's correction (here set by
    hand: a 2 m shift and a 3° turn) starts a new window at the moved state, velocity turned
    with it, bias kept; the window restarts when full."""
    from adaptive_slam.datasets.lio_sequence import read_lio_sequence

    seq = read_lio_sequence(tiny_drive)
    slam = LioSlam(seq.imu, LioConfig(imu_window=12))
    for i in range(15):
        slam.step(seq.scan(i))
    assert slam.imu_ready and slam.imu_graph is not None and slam.imu_state is not None
    assert slam.graph.use_imu is False  # the keyframe graph: LiDAR odometry (and loops)
    assert slam.imu_stamp == slam.sweeps[-1].stamp
    before = slam.imu_state
    turn = se3.make_pose(
        np.array(
            [[np.cos(0.05), -np.sin(0.05), 0.0], [np.sin(0.05), np.cos(0.05), 0.0], [0, 0, 1]]
        ),
        np.array([2.0, 0.0, 0.0]),
    )
    slam._imu_correction = turn
    slam.step(seq.scan(15))
    assert slam.imu_graph.n_keyframes == 2  # the moved first node + this sweep's
    # the first node starts at the moved state; the sweep's node (at the unmoved LiDAR pose,
    # the correction was set by hand) pulls it back part of the way within the loose priors
    first = slam.imu_graph.state(0)
    assert se3.translation_error(first.pose, before.pose) > 0.5
    assert np.linalg.norm(first.acc_bias - before.acc_bias) < 0.05
    for i in range(16, 27):
        slam.step(seq.scan(i))
    assert slam.imu_graph.n_keyframes < 12
    rows = slam.keyframe_table()
    assert all("ba_x" in r for r in rows) and len(rows) == len(slam.kf_sweep)


def test_end_to_end_through_the_cli(
    tiny_drive: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`adaptive-slam lio` on the tiny drive: every output, the keyframe rule, decisions.csv's
    rows, and an ATE within 0.5 % of the path; --no-imu runs the same front-end."""
    out = tmp_path / "lio"
    assert main(["lio", "--data", str(tiny_drive), "--out", str(out)]) == 0
    names = {
        "trajectory.tum",
        "trajectory.kitti",
        "groundtruth.tum",
        "map.ply",
        "keyframes.csv",
        "decisions.csv",
        "metrics.json",
    }
    assert names <= {p.name for p in out.iterdir()}
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["sweeps"] == 40
    assert metrics["ATE_T_m"] < 0.005 * metrics["path_length_m"]
    assert metrics["ATE_R_deg"] < 5.0  # the S-curve is nearly straight: Umeyama roll is loose
    assert 10 <= metrics["keyframes"] <= 32  # ~0.78 m a sweep: about every other one
    with open(out / "decisions.csv") as handle:
        rows = list(csv.DictReader(handle))
    kf_rows = [r for r in rows if r["kind"] == "keyframe"]
    assert (
        len(kf_rows) == 39 and sum(int(r["decision"]) for r in kf_rows) + 1 == metrics["keyframes"]
    )
    assert all(float(r["delta_translation_m"]) >= 1.0 for r in kf_rows if r["decision"] == "1")
    with open(out / "keyframes.csv") as handle:
        assert len(list(csv.DictReader(handle))) == metrics["keyframes"]
    assert len(np.loadtxt(out / "trajectory.kitti")) == 40
    lidar_only = tmp_path / "lo"
    assert (
        main(
            [
                "lio",
                "--data",
                str(tiny_drive),
                "--no-imu",
                "--frames",
                "20",
                "--out",
                str(lidar_only),
            ]
        )
        == 0
    )
    lo = json.loads((lidar_only / "metrics.json").read_text())
    assert lo["sweeps"] == 20 and lo["use_imu"] is False
    assert lo["ATE_T_m"] < 0.01 * lo["path_length_m"]
    assert metrics["imu_graph"] == "separate" and lo["imu_graph"] is None
    joint = tmp_path / "joint"
    argv = ["lio", "--data", str(tiny_drive), "--imu-graph", "joint", "--frames", "20"]
    assert main([*argv, "--features", "loam", "--out", str(joint)]) == 0
    one = json.loads((joint / "metrics.json").read_text())
    assert one["imu_graph"] == "joint" and one["ATE_T_m"] < 0.01 * one["path_length_m"]
    assert one["features"] == "loam" and metrics["features"] == "points"


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--data", "{tmp}/missing"], "missing"),
        (["--data", "{drive}", "--frames", "1"], "--frames 1"),
        (["--data", "{drive}", "--frames", "41"], "--frames 41"),
        (["--data", "{drive}", "--reference", "{tmp}/nope.tum"], "nope.tum"),
        (["--data", "{drive}", "--reference", "{tmp}/bad.tum"], "bad.tum:2"),
    ],
)
def test_bad_inputs_exit_2_with_one_line(
    tiny_drive: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    args: list[str],
    needle: str,
) -> None:
    """Every user mistake is one line naming the file / line / value, exit 2, nothing written."""
    (tmp_path / "bad.tum").write_text("0 0 0 0 0 0 0 1\n1 0 0 zero 0 0 0 1\n")
    out = tmp_path / "out"
    argv = ["lio", *[a.format(tmp=tmp_path, drive=tiny_drive) for a in args], "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"bias_bound_sigmas": (0.0, 1e-3)}, "bias_bound_sigmas"),
        ({"bias_bound_every": 0}, "every"),
        ({"imu_graph": "both"}, "imu_graph"),
        ({"imu_window": 1}, "imu_window"),
        ({"correction_sigmas": (0.05, -1.0)}, "correction_sigmas"),
        ({"local_map_density_m": -1.0}, "local_map_density_m"),
    ],
)
def test_lio_config_refuses_a_bad_bias_bound(kwargs: dict[str, object], key: str) -> None:
    from adaptive_slam.errors import ConfigError

    with pytest.raises(ConfigError, match=key):
        LioConfig(**kwargs)  # type: ignore[arg-type]
