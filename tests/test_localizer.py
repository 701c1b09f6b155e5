"""The adaptive 3D front-end: parameters take effect, a well-constrained simulated lap is
recovered, the stats schema, the real LiDAR pair, the KITTI round trip and the localize command."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from adaptive_slam.apps.race_laps import run_laps
from adaptive_slam.datasets.kitti import KittiFolder, write_kitti_folder
from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.geometry import se3
from adaptive_slam.lidar.localizer import AdaptiveLocalizer, FrontEndConfig
from adaptive_slam.lidar.race_scenario import RaceScenario, ScenarioConfig
from adaptive_slam.paths import data_path
from adaptive_slam.pipeline import missing_stats_keys
from adaptive_slam.sim.vehicle import DriveConfig
from adaptive_slam.sim.world_config import WorldConfig

ROOT = Path(__file__).resolve().parents[1]


def stadium_csv(path: Path, straight: float = 150.0, radius: float = 30.0) -> Path:
    """A small closed stadium track in the TUMFTM format."""
    pts = []
    for x in np.arange(0.0, straight, 2.0):
        pts.append((x, 0.0))
    for a in np.arange(-np.pi / 2, np.pi / 2, 2.0 / radius):
        pts.append((straight + radius * np.cos(a), radius + radius * np.sin(a)))
    for x in np.arange(straight, 0.0, -2.0):
        pts.append((x, 2 * radius))
    for a in np.arange(np.pi / 2, 3 * np.pi / 2, 2.0 / radius):
        pts.append((radius * np.cos(a), radius + radius * np.sin(a)))
    with open(path, "w") as fh:
        fh.write("# x_m,y_m,w_tr_right_m,w_tr_left_m\n")
        for x, y in pts:
            fh.write(f"{x:.4f},{y:.4f},6.0,6.0\n")
    return path


@pytest.fixture(scope="module")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> RaceScenario:
    """A walled stadium with 3 cm ground texture: well constrained everywhere."""
    tmp = tmp_path_factory.mktemp("race")
    cfg = ScenarioConfig(
        track=str(stadium_csv(tmp / "stadium.csv")),
        line="centre",
        world=WorldConfig(
            sections=["walled"],
            section_length_m=100.0,
            runoff_width_m=40.0,
            ground_roughness_m=0.03,
        ),
        drive=DriveConfig(v_max_mps=25.0, v_min_mps=15.0, a_lat_mps2=15.0, speed_changes_per_lap=2),
    )
    cfg.survey.spacing_m = 6.0
    return RaceScenario(cfg, map_cache=tmp / "maps")


def first_scans(scenario: RaceScenario, n: int) -> tuple[list[PointCloudScan], np.ndarray]:
    from adaptive_slam.lidar.race_scenario import scans_of_drive

    drive = scenario.drive(1, 0)
    scans, poses = [], []
    for i, scan, gt in scans_of_drive(scenario, drive, 0):
        if i >= n:
            break
        scans.append(scan)
        poses.append(gt)
    return scans, np.asarray(poses)


def localizer_at(scenario: RaceScenario, gt0: np.ndarray, gt1: np.ndarray, **params: float):
    cfg = FrontEndConfig(params=dict(params))
    return AdaptiveLocalizer(scenario.prior_map(), gt0, cfg, initial_velocity=se3.between(gt0, gt1))


def test_well_constrained_lap_recovered(scenario: RaceScenario) -> None:
    rows, records, drive, est = run_laps(scenario, FrontEndConfig(), laps=1, seed=0)
    err = np.array([r["position_error_m"] for r in rows])
    assert len(records) == 1 and not records[0].failed
    assert len(rows) == len(drive.times)
    # a walled, textured lap: sub-decimetre on average, never near the 3 m failure threshold
    assert float(np.sqrt(np.mean(err**2))) < 0.25
    assert float(err.max()) < 1.0
    assert missing_stats_keys(rows[5] | {"constrainability": 0, "hessian_eigenvalues": 0}) == []
    # evaluation columns: the error split in the true sensor frame, the section, acceleration
    r = rows[40]
    split = np.array([r["error_along_m"], r["error_lateral_m"], r["error_vertical_m"]])
    assert np.isclose(np.linalg.norm(split), r["position_error_m"], atol=1e-9)
    assert r["section"] == "walled" and np.isfinite(r["accel_mps2"])
    # the paper's translation diagonal = its point-to-plane part + one per point-to-point pair
    diag = np.array([r[f"hessian_diagonal_{k}"] for k in range(6)])
    plane = np.array([r[f"plane_pairs_diagonal_{k}"] for k in range(6)])
    n_point = diag[3:] - plane[3:]
    assert np.allclose(n_point, n_point[0]) and n_point[0] >= 0
    assert np.isclose(n_point[0], round(n_point[0]))
    assert 0 < r["n_all_planar"] <= r["n_score_pairs"]


def test_stats_record_and_score(scenario: RaceScenario) -> None:
    scans, gt = first_scans(scenario, 3)
    loc = localizer_at(scenario, gt[0], gt[1])
    res = [loc.step(s) for s in scans]
    st = res[-1].stats
    assert missing_stats_keys(st) == []
    c = st["constrainability"]
    assert c.shape == (6,) and np.all((c >= 0) & (c <= 1)) and c.max() == 1.0
    assert st["hessian_eigenvalues"].shape == (6,)
    assert np.all(np.diff(st["hessian_eigenvalues"]) >= 0)
    assert st["n_match"] <= st["n_down"] and st["iterations"] >= 1
    assert st["healthy"] and st["residual"] < 0.1
    # the score adds little to the registration (the benchmark measures the overhead)
    assert st["score_time_ms"] >= 0.0


def test_parameter_change_takes_effect(scenario: RaceScenario) -> None:
    scans, gt = first_scans(scenario, 3)
    loc = localizer_at(scenario, gt[0], gt[1], voxel_size_m=3.0)
    n_coarse = loc.step(scans[0]).stats["n_down"]
    applied = loc.set_params(voxel_size_m=0.75, max_range_m=500.0)
    assert applied == {"voxel_size_m": 0.75, "max_range_m": 120.0}  # clamped to the safe range
    assert any("max_range_m" in note for note in loc.clamp_log)
    n_fine = loc.step(scans[1]).stats["n_down"]
    assert n_fine > 3 * n_coarse


def test_map_update_interval_and_spacing(scenario: RaceScenario) -> None:
    scans, gt = first_scans(scenario, 8)
    loc = localizer_at(scenario, gt[0], gt[1], map_update_interval=3, keyframe_spacing_m=0.0)
    updated = [loc.step(s).stats["map_updated"] for s in scans]
    assert updated == [True, False, False, True, False, False, True, False]
    loc = localizer_at(scenario, gt[0], gt[1], map_update_interval=1, keyframe_spacing_m=40.0)
    updated = [loc.step(s).stats["map_updated"] for s in scans]
    assert updated[0] and sum(updated) <= 3  # ~2 m per scan: a rebuild every ~40 m at most


def test_empty_and_nonfinite_scans_are_counted(scenario: RaceScenario) -> None:
    scans, gt = first_scans(scenario, 2)
    loc = localizer_at(scenario, gt[0], gt[1])
    pts = scans[0].points.copy()
    pts[:10] = np.nan
    bad = dataclasses.replace(scans[0], points=pts)
    res = loc.step(bad)
    assert loc.counters["n_nonfinite_points"] == 10 and np.isfinite(res.pose).all()
    empty = PointCloudScan(np.zeros((0, 3)), stamp=0.1, index=1)
    res = loc.step(empty)
    assert res.skipped and loc.counters["n_empty_scans"] == 1 and not res.stats["healthy"]


def test_kitti_round_trip_reproduces_trajectory(scenario: RaceScenario, tmp_path: Path) -> None:
    scans, gt = first_scans(scenario, 6)
    # a KITTI .bin keeps x y z intensity only: no per-point times, so de-skewing is off for both
    plain = [PointCloudScan(s.points.astype(np.float32), s.stamp, s.index) for s in scans]
    folder = write_kitti_folder(tmp_path / "seq", plain, gt, np.array([s.stamp for s in scans]))
    back = KittiFolder(folder)
    assert len(back) == len(plain)
    np.testing.assert_allclose(back.poses, gt, atol=1e-6)

    def run(seq: list[PointCloudScan]) -> np.ndarray:
        cfg = FrontEndConfig(deskew=False)
        loc = AdaptiveLocalizer(scenario.prior_map(), gt[0], cfg, se3.between(gt[0], gt[1]))
        return np.array([loc.step(s).pose for s in seq])

    np.testing.assert_allclose(run(list(back)), run(plain), atol=1e-9)


@pytest.mark.skipif(
    data_path("lidar3d-pair") is None, reason="needs ../shared/data/lidar3d-pair (real scans)"
)
def test_real_pair_registration() -> None:
    import small_gicp

    from adaptive_slam.datasets.pointcloud_folder import read_point_cloud_file
    from adaptive_slam.lidar.registration import Submap, make_engine

    root = data_path("lidar3d-pair")
    assert root is not None
    target = read_point_cloud_file(root / "251370668.pcd")[0]
    source = read_point_cloud_file(root / "251371071.pcd")[0]
    ref = np.loadtxt(root / "relative.txt").reshape(4, 4)

    def centroids(points: np.ndarray) -> np.ndarray:  # voxel-grid centroids at 0.25 m
        return np.asarray(small_gicp.voxelgrid_sampling(points, 0.25).points())[:, :3]

    sub = Submap(centroids(target))
    # the pipeline's default engine (GICP) and the point-to-plane one; measured 2.5 / 2.6 cm,
    # 0.24° / 0.24°
    for engine in (FrontEndConfig().engine, "p2pl"):
        res = make_engine(engine).align(centroids(source), sub, np.eye(4), 1.0, 50)
        assert se3.translation_error(res.pose, ref) < 0.03, engine
        assert np.degrees(se3.rotation_error_rad(res.pose, ref)) < 0.3, engine


def test_localize_yaml_mirrors_scenario_defaults() -> None:
    cfg = yaml.safe_load((ROOT / "conf" / "localize.yaml").read_text())
    assert cfg["scenario"] == json.loads(json.dumps(dataclasses.asdict(ScenarioConfig())))


def test_localize_cli_bad_key(capsys: pytest.CaptureFixture[str]) -> None:
    from adaptive_slam.cli import main

    assert main(["localize", "frontend.params.voxel_size=2.0", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "voxel_size" in err


def test_planar_threshold_above_edge_threshold_is_capped(scenario: RaceScenario) -> None:
    scans, gt = first_scans(scenario, 2)
    loc = localizer_at(scenario, gt[0], gt[1], edge_threshold=0.002, planar_threshold=0.005)
    res = loc.step(scans[0])  # both inside their safe ranges; planar > edge must still run
    assert not res.skipped and res.stats["n_down"] > 0


def test_pipeline_score_equals_the_paper_formula(scenario: RaceScenario) -> None:
    from adaptive_slam.lidar.constrainability import constrainability_score

    scans, gt = first_scans(scenario, 2)
    loc = localizer_at(scenario, gt[0], gt[1])
    loc.step(scans[0])
    guess = loc.pose @ loc.delta
    source, is_edge, _ = loc._preprocess(scans[1])
    assert loc._submap is not None
    plane, normals, point = loc._score_correspondences(source, is_edge, guess, loc._submap)
    stats = loc.step(scans[1]).stats
    np.testing.assert_allclose(
        stats["constrainability"], constrainability_score(plane, normals, point), atol=1e-12
    )
    # the compiled kernel ran with the argument layouts it was compiled for at construction
    # (another layout would compile again on the clock of a scan)
    from adaptive_slam.lidar.constrainability import _score_from_nearest_kernel

    assert len(_score_from_nearest_kernel.signatures) == 1


def boxes_on_ground(rng: np.random.Generator, ground_noise_m: float) -> np.ndarray:
    """A cluttered scene: the faces of 150 boxes (150 points each) on a 60 m ground plane."""
    faces = []
    for _ in range(150):
        centre = np.r_[rng.uniform(-25, 25, 2), rng.uniform(0.5, 2.0)]
        f = rng.uniform(-0.5, 0.5, (150, 3))
        axis = rng.integers(0, 3, 150)
        f[np.arange(150), axis] = np.sign(f[np.arange(150), axis]) * 0.5
        faces.append(centre + f * rng.uniform(0.5, 2.0, 3))
    z = rng.normal(0, ground_noise_m, 8000) if ground_noise_m > 0 else np.zeros(8000)
    ground = np.c_[rng.uniform(-30, 30, (8000, 2)), z]
    return np.vstack([*faces, ground])


def test_plane_point_engine_recovers_a_known_transform() -> None:
    # eq. 1 on a cluttered scene (boxes on a ground plane): planar points point-to-plane, the
    # rest point-to-point; the known offset is recovered and H at the guess is the paper's
    from adaptive_slam.lidar.constrainability import normal_matrix
    from adaptive_slam.lidar.registration import PlanePointGnEngine, Submap

    rng = np.random.default_rng(0)
    world = boxes_on_ground(rng, ground_noise_m=0.0)
    submap = Submap(world)
    truth = se3.from_xyz_ypr([0.25, -0.15, 0.03], 0.02, 0.01, -0.005)
    pick = rng.choice(len(world), 2500, replace=False)
    source = se3.transform_points(se3.inverse(truth), world[pick] + rng.normal(0, 0.005, (2500, 3)))
    edge = rng.random(2500) < 0.2
    res = PlanePointGnEngine().align(source, submap, np.eye(4), 1.0, 30, edge_mask=edge)
    assert res.converged and res.iterations < 30
    assert se3.translation_error(res.pose, truth) < 5e-3
    assert np.degrees(se3.rotation_error_rad(res.pose, truth)) < 0.05
    # the first linearization is H of the pairs formed at the guess (identity here)
    assert res.initial is not None
    idx, dist = submap.nearest(source)
    ok = dist <= 1.0
    plane = ok & ~edge & submap.normal_ok[idx]
    point = ok & ~plane
    np.testing.assert_allclose(
        res.initial.hessian,
        normal_matrix(source[plane], submap.normals[idx[plane]], source[point]),
        rtol=1e-10,
        atol=1e-8,
    )
    assert (res.initial.n_plane, res.initial.n_point) == (int(plane.sum()), int(point.sum()))
    with pytest.raises(ValueError, match="edge_mask"):
        PlanePointGnEngine().align(source, submap, np.eye(4), 1.0, 5, edge_mask=edge[:10])


def test_flatness_separates_planes_from_junctions() -> None:
    # σ₀/σ₁ of the 10 nearest map points: ≈ 0 inside a plane, large where two planes meet;
    # the prior map's cache and a submap's own computation agree away from the crop border
    from adaptive_slam.lidar.registration import FlatnessCache, Submap

    g = np.arange(-10.0, 10.0, 0.4)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    ground = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    h = np.arange(0.4, 3.0, 0.4)
    wx, wz = np.meshgrid(g, h, indexing="ij")
    wall = np.c_[wx.ravel(), np.full(wx.size, 4.0), wz.ravel()]
    points = np.vstack([ground, wall])
    cache = FlatnessCache(points)
    interior = np.flatnonzero((np.abs(points[:, 0]) < 8) & (points[:, 2] == 0) & (points[:, 1] < 0))
    junction = np.flatnonzero(
        (np.abs(points[:, 0]) < 8) & (np.abs(points[:, 1] - 4.0) < 0.3) & (points[:, 2] < 0.5)
    )
    assert len(interior) and len(junction)
    assert cache(interior).max() < 0.01
    assert cache(junction).min() > 0.3
    sub = Submap(points)
    np.testing.assert_allclose(sub.flatness(interior), cache(interior), atol=1e-12)
    sub_cached = Submap(points[::-1], flatness=(cache, np.arange(len(points))[::-1]))
    rev = len(points) - 1 - junction
    np.testing.assert_array_equal(sub_cached.flatness(rev), cache(junction))


def test_flat_point_to_plane_engine_recovers_a_known_transform() -> None:
    # p2pl: every matched point point-to-plane where the map is planar; on boxes on a ground
    # plane the known offset is recovered; it does not form the paper's split, so it hands the
    # score no H (the pipeline forms the score's pairs itself)
    from adaptive_slam.lidar.registration import Submap, make_engine

    rng = np.random.default_rng(1)
    world = boxes_on_ground(rng, ground_noise_m=0.005)
    truth = se3.from_xyz_ypr([0.25, -0.15, 0.03], 0.02, 0.01, -0.005)
    pick = rng.choice(len(world), 2500, replace=False)
    source = se3.transform_points(se3.inverse(truth), world[pick] + rng.normal(0, 0.005, (2500, 3)))
    engine = make_engine("p2pl")
    assert engine.name == "p2pl"
    res = engine.align(source, Submap(world), np.eye(4), 1.0, 30, edge_mask=rng.random(2500) < 0.2)
    assert res.converged and res.iterations < 30
    assert se3.translation_error(res.pose, truth) < 5e-3
    assert np.degrees(se3.rotation_error_rad(res.pose, truth)) < 0.05
    assert res.initial is None


def test_plane_point_engine_in_the_pipeline(scenario: RaceScenario) -> None:
    # the pipeline reads c from the engine's own H at the guess: the paper's formula on the
    # pairs formed at the prediction from every downsampled point
    from adaptive_slam.lidar.constrainability import constrainability_score

    scans, gt = first_scans(scenario, 3)
    cfg = FrontEndConfig(engine="p2pl_p2p", score_max_points=0)
    loc = AdaptiveLocalizer(scenario.prior_map(), gt[0], cfg, se3.between(gt[0], gt[1]))
    loc.step(scans[0])
    guess = loc.pose @ loc.delta
    source, is_edge, _ = loc._preprocess(scans[1])
    assert loc._submap is not None
    plane, normals, point = loc._score_correspondences(source, is_edge, guess, loc._submap)
    res = loc.step(scans[1])
    np.testing.assert_allclose(
        res.stats["constrainability"], constrainability_score(plane, normals, point), atol=1e-9
    )
    assert se3.translation_error(res.pose, gt[1]) < 0.1


def test_degeneracy_ratio_keeps_the_guess_along_an_unconstrained_axis() -> None:
    # a corridor along x (floor and two walls, no ends): nothing constrains x. Started 0.3 m
    # off in x and 0.2 m in y, the remapped solve corrects y and leaves x at the guess; the
    # same scene closed by an end wall is not degenerate, and the remapping leaves it alone
    from adaptive_slam.lidar.registration import PlanePointGnEngine, Submap

    rng = np.random.default_rng(4)
    x = rng.uniform(-30, 30, 6000)
    floor = np.c_[x, rng.uniform(-3, 3, 6000), np.zeros(6000)]
    walls = np.c_[x[:4000], np.where(np.arange(4000) < 2000, -3.0, 3.0), rng.uniform(0.6, 3, 4000)]
    corridor = np.vstack([floor, walls])
    truth = se3.from_xyz_ypr([0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
    guess = se3.from_xyz_ypr([0.3, 0.2, 0.0], 0.0, 0.0, 0.0)
    pick = rng.choice(len(corridor), 3000, replace=False)
    source = corridor[pick] + rng.normal(0, 0.003, (3000, 3))
    engine = PlanePointGnEngine(degeneracy_ratio=1e-3)
    res = engine.align(source, Submap(corridor), guess, 1.0, 30)
    assert abs(res.pose[1, 3] - truth[1, 3]) < 0.01  # y corrected
    assert abs(res.pose[0, 3] - 0.3) < 1e-3  # x kept at the guess
    end = np.c_[np.full(1500, 30.0), rng.uniform(-3, 3, 1500), rng.uniform(0, 3, 1500)]
    room = np.vstack([corridor, end])
    src2 = np.vstack([source, end[:500] + rng.normal(0, 0.003, (500, 3))])
    res2 = engine.align(src2, Submap(room), guess, 1.0, 30)
    assert se3.translation_error(res2.pose, truth) < 0.01
    from adaptive_slam.errors import ConfigError

    with pytest.raises(ConfigError, match="degeneracy_ratio"):
        PlanePointGnEngine(degeneracy_ratio=1.5)
