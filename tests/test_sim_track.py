"""Tests of the race-track world (track files, seeded mesh, ground) and the simulated 3D LiDAR."""

from __future__ import annotations

import dataclasses
import pickle
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from adaptive_slam.errors import ConfigError, InputFormatError
from adaptive_slam.geometry import se3
from adaptive_slam.sim.lidar3d import LidarModel, cast_scan
from adaptive_slam.sim.track import (
    Track,
    available_tracks,
    read_raceline,
    read_track,
    resolve_track,
)
from adaptive_slam.sim.track_world import TrackWorld
from adaptive_slam.sim.world_config import LABELS, StructureDensity, WorldConfig

HALF_WIDTH = 6.0


def stadium(straight: float = 300.0, radius: float = 40.0, step: float = 2.0) -> Track:
    """An 851 m stadium loop, counter-clockwise: s = 0 at (0, 0) heading +x, 12 m wide.

    The bottom straight runs s 0–300 along y = 0, a semicircle to the top straight (y = 80) and
    back; the straights are 80 m apart.
    """
    arc = np.pi * radius
    length = 2 * straight + 2 * arc
    s = np.arange(0.0, length, step)
    xy = np.empty((len(s), 2))
    for k, q in enumerate(s):
        if q < straight:
            xy[k] = (q, 0.0)
        elif q < straight + arc:
            a = -np.pi / 2 + (q - straight) / radius
            xy[k] = (straight + radius * np.cos(a), radius + radius * np.sin(a))
        elif q < 2 * straight + arc:
            xy[k] = (straight - (q - straight - arc), 2 * radius)
        else:
            a = np.pi / 2 + (q - 2 * straight - arc) / radius
            xy[k] = (radius * np.cos(a), radius + radius * np.sin(a))
    w = np.full(len(s), HALF_WIDTH)
    return Track("stadium", xy, w, w)


def exact(model: LidarModel, **changes: float) -> LidarModel:
    """The model without noise and dropout (or with the given changes)."""
    changes = {"range_noise_m": 0.0, "dropout": 0.0, **changes}
    return dataclasses.replace(model, **changes)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def track() -> Track:
    return stadium()


@pytest.fixture(scope="module")
def world(track: Track) -> TrackWorld:
    # Six sections of 141.9 m: walled [0, 142), open [142, 284), walled, open, walled, open.
    cfg = WorldConfig(
        seed=1, section_length_m=150.0, sections=["walled", "open"], runoff_width_m=30
    )
    return TrackWorld.build(track, cfg)


@pytest.fixture(scope="module")
def flat_world(track: Track) -> TrackWorld:
    cfg = WorldConfig(
        sections=["open"],
        open_density=StructureDensity(),
        ground_undulation_m=0.0,
        ground_roughness_m=0.0,
        runoff_width_m=30.0,
    )
    return TrackWorld.build(track, cfg)


def level_pose(x: float, y: float, z: float) -> np.ndarray:
    return se3.make_pose(np.eye(3), [x, y, z])


# --------------------------------------------------------------------------------------------------
# Track files
# --------------------------------------------------------------------------------------------------


def _write(path: Path, rows: list[str]) -> Path:
    path.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + "\n".join(rows) + "\n")
    return path


def _circle_rows(n: int = 12) -> list[str]:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return [f"{100 * np.cos(t):.3f},{100 * np.sin(t):.3f},5.0,5.5" for t in a]


def test_read_track_and_errors_name_file_and_line(tmp_path: Path) -> None:
    good = _write(tmp_path / "ring.csv", _circle_rows())
    trk = read_track(good)
    assert trk.name == "ring" and len(trk.centre) == 12
    assert trk.length_m == pytest.approx(12 * 2 * 100 * np.sin(np.pi / 12), abs=0.01)
    np.testing.assert_allclose(trk.w_right, 5.0)
    np.testing.assert_allclose(trk.w_left, 5.5)
    # A repeated closing point is dropped.
    rows = _circle_rows()
    assert len(read_track(_write(tmp_path / "closed.csv", [*rows, rows[0]])).centre) == 12

    bad_cols = _circle_rows()
    bad_cols[1] = "1.0,2.0,3.0"  # data line 2 is file line 3 (after the header comment)
    with pytest.raises(InputFormatError, match=r"cols\.csv:3: expected 4"):
        read_track(_write(tmp_path / "cols.csv", bad_cols))
    bad_num = _circle_rows()
    bad_num[4] = "1.0,abc,3.0,3.0"
    with pytest.raises(InputFormatError, match=r"num\.csv:6: non-numeric value 'abc'") as info:
        read_track(_write(tmp_path / "num.csv", bad_num))
    assert info.value.line == 6 and info.value.path.name == "num.csv"
    with pytest.raises(InputFormatError, match=r"few\.csv: needs at least 10 points, found 5"):
        read_track(_write(tmp_path / "few.csv", _circle_rows(5)))
    raceline = tmp_path / "rl.csv"
    raceline.write_text("# x_m,y_m\n" + "\n".join(f"{i}.0,{i * i}.0" for i in range(12)))
    assert read_raceline(raceline).shape == (12, 2)
    raceline.write_text("# x_m,y_m\n1,2\n3\n")
    with pytest.raises(InputFormatError, match=r"rl\.csv:3"):
        read_raceline(raceline)


def test_resolve_track_embedded_and_shared(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    shared = resolve_track("IMS")
    assert shared.length_m == pytest.approx(4023.0, abs=5.0)  # the 2.5-mile oval
    # Without the shared data folder, the copy shipped in the package is used.
    monkeypatch.setenv("ADAPTIVE_SLAM_DATA", str(tmp_path / "missing"))
    embedded = resolve_track("ims")
    assert embedded.name == "IMS" and embedded.raceline is None
    np.testing.assert_array_equal(embedded.centre, shared.centre)
    assert "IMS" in available_tracks()
    with pytest.raises(ConfigError, match=r"unknown track 'Nowhere'; available: .*IMS"):
        resolve_track("Nowhere")
    path = Path(__file__).resolve().parents[1] / "adaptive_slam" / "sim" / "tracks" / "IMS.csv"
    assert resolve_track(path).length_m == pytest.approx(shared.length_m)


def test_track_frames_wrap_and_projection(track: Track) -> None:
    assert track.length_m == pytest.approx(600 + 80 * np.pi, abs=0.5)
    assert track.is_counter_clockwise
    s = np.array([0.0, 10.0, 150.0, 350.0, 700.0])
    xy, tan, left = track.frame_at(s)
    xy2, tan2, _ = track.frame_at(s + 3 * track.length_m)
    np.testing.assert_allclose(xy, xy2, atol=1e-9)
    np.testing.assert_allclose(tan, tan2, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(tan, axis=1), 1.0)
    np.testing.assert_allclose(np.sum(tan * left, axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(xy[1], [10.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(tan[1], [1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(left[1], [0.0, 1.0], atol=1e-9)
    offsets = np.array([-5.0, 0.0, 20.0, 3.0, -1.0])
    s_p, off_p = track.project(xy + offsets[:, None] * left)
    np.testing.assert_allclose(off_p, offsets, atol=0.05)
    np.testing.assert_allclose(s_p, s, atol=0.1)  # polyline chords on the bend
    fine = track.resampled(0.5)
    assert fine.length_m == pytest.approx(track.length_m, rel=1e-3)
    assert len(fine.centre) == int(round(track.length_m / 0.5))


# --------------------------------------------------------------------------------------------------
# World
# --------------------------------------------------------------------------------------------------


def test_world_sections_and_config_errors(world: TrackWorld, track: Track) -> None:
    kinds = [k for _, _, k in world.sections]
    assert kinds == ["walled", "open"] * 3
    assert world.section_at(70.0) == "walled" and world.section_at(213.0) == "open"
    assert world.section_at(70.0 + track.length_m) == "walled"
    assert world.sections[-1][1] == pytest.approx(track.length_m)
    with pytest.raises(ConfigError, match="unknown kind 'moon'"):
        TrackWorld.build(track, WorldConfig(sections=["moon"]))
    with pytest.raises(ConfigError, match="ground_resolution_m"):
        TrackWorld.build(track, WorldConfig(ground_resolution_m=0.0))
    random_kinds = TrackWorld.build(track, WorldConfig(seed=5, section_length_m=100.0))
    assert len(random_kinds.sections) == 9
    assert {k for _, _, k in random_kinds.sections} <= {"walled", "open", "mixed"}


def test_same_seed_same_mesh_and_laps_differ(track: Track) -> None:
    cfg = WorldConfig(seed=3, section_length_m=120.0, runoff_width_m=20.0)
    a, b = TrackWorld.build(track, cfg), TrackWorld.build(track, cfg)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.triangles, b.triangles)
    np.testing.assert_array_equal(a.triangle_labels, b.triangle_labels)
    c = TrackWorld.build(track, WorldConfig(seed=4, section_length_m=120.0, runoff_width_m=20.0))
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices)
    lap1, lap1b, lap2 = a.perturbed(1), a.perturbed(1), a.perturbed(2)
    np.testing.assert_array_equal(lap1.vertices, lap1b.vertices)
    assert lap1.vertices.shape == a.vertices.shape and lap1.sections == a.sections
    assert not np.array_equal(lap1.vertices, lap2.vertices)
    # Structures move by about structure_jitter_m; the ground keeps its undulation.
    structure = a.triangles[a.n_ground_triangles :].ravel()
    shift = (lap1.vertices - a.vertices)[np.unique(structure), :2]
    assert 0.01 < float(np.std(shift)) < 0.1
    ground = np.unique(a.triangles[: a.n_ground_triangles])
    dz = lap1.vertices[ground, 2] - a.vertices[ground, 2]
    assert float(np.std(dz)) == pytest.approx(np.sqrt(2) * cfg.ground_roughness_m, rel=0.1)


def test_structures_stay_off_the_track(world: TrackWorld, track: Track) -> None:
    labels = world.triangle_labels
    for name in ("wall", "fence", "pole", "tree"):
        assert np.any(labels == LABELS[name]), name
    tris = world.triangles[labels != LABELS["ground"]]
    pts = world.vertices[np.unique(tris.ravel()), :2]
    _, off = track.project(pts)
    assert float(np.abs(off).min()) >= HALF_WIDTH - 1e-3
    # Nothing stands within 40 m of the track edge along an open section (walls end at its ends).
    s, off = track.project(pts)
    in_open = np.array([world.section_at(q) == "open" for q in s])
    at_ends = np.min(np.abs(s[:, None] - np.array([s0 for s0, _, _ in world.sections])), axis=1)
    at_ends = np.minimum(at_ends, track.length_m - s) < 0.5
    assert in_open.sum() > 0
    assert float(np.abs(off[in_open & ~at_ends]).min()) > HALF_WIDTH + 40.0


def test_ground_covers_track_and_matches_ray_cast(world: TrackWorld, track: Track) -> None:
    rng = np.random.default_rng(0)
    s = np.concatenate([rng.uniform(0, track.length_m, 400), [0.0, 0.3, track.length_m - 0.3]])
    off = rng.uniform(-HALF_WIDTH - 20, HALF_WIDTH + 20, len(s))  # inside bends: clipped
    off[-3:] = 0.0
    xy, _, left = track.frame_at(s)
    p = xy + off[:, None] * left
    h = world.ground_height(p)
    assert np.all(np.isfinite(h))  # no holes, across the loop's seam too
    # The roughness sits on the smooth undulation.
    assert float(np.abs(h - world.smooth_height(p)).max()) < 5 * world.config.ground_roughness_m
    rays = np.zeros((len(p), 6), dtype=np.float32)
    rays[:, :2], rays[:, 2], rays[:, 5] = p, 50.0, -1.0
    out = world.scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
    t = out["t_hit"].numpy()
    prim = out["primitive_ids"].numpy()
    on_ground = np.isfinite(t) & (prim < world.n_ground_triangles)
    assert on_ground.sum() > 350
    np.testing.assert_allclose(50.0 - t[on_ground], h[on_ground], atol=0.01)
    assert np.all(np.isnan(world.ground_height([[0.0, 500.0]])))
    # Mesh normals face out: the ground's up.
    pts, normals = world.sample_surface(2.0, rng, labels=["ground"])
    area = 0.5 * float(np.sum(np.linalg.norm(np.cross(*_edges(world)), axis=1)))
    assert len(pts) == round(area / 2.0**2)
    assert float(normals[:, 2].min()) > 0.9


def _edges(world: TrackWorld) -> tuple[np.ndarray, np.ndarray]:
    tri = world.triangles[: world.n_ground_triangles]
    v = world.vertices
    return v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]]


def test_walled_section_sees_walls_open_section_only_ground(world: TrackWorld) -> None:
    model = LidarModel.spinning64()
    rng = np.random.default_rng(0)

    def above_ground(s: float) -> tuple[np.ndarray, np.ndarray]:
        pose = world.sensor_pose(s)
        scan = cast_scan(world.scene, model, pose, rng, motion_distortion=False)
        r = np.linalg.norm(scan.points, axis=1)
        assert float(r.min()) >= model.min_range_m and float(r.max()) <= model.max_range_m
        pw = se3.transform_points(pose, scan.points)
        high = pw[:, 2] - world.smooth_height(pw[:, :2]) > 0.3
        return scan.points[high], scan.points

    walls, _ = above_ground(70.0)
    near = walls[np.abs(walls[:, 1]) < 15.0]
    assert len(near) > 1000  # both barriers, 6–9.5 m to the side
    assert float(np.abs(near[:, 1]).min()) > HALF_WIDTH - 0.5
    high, pts = above_ground(213.0)
    assert len(pts) > 20000  # the ground
    assert np.all(np.linalg.norm(high[:, :2], axis=1) > 30.0)


def test_flat_ground_at_minus_one_metre(flat_world: TrackWorld) -> None:
    model = LidarModel.spinning64()
    scan = cast_scan(
        flat_world.scene, model, level_pose(50.0, 0.0, 1.0), np.random.default_rng(1), stamp=2.0
    )
    assert len(scan) > 30000
    z = scan.points[:, 2]
    assert float(np.mean(z)) == pytest.approx(-1.0, abs=0.002)
    assert float(np.abs(z + 1.0).max()) < 5 * model.range_noise_m
    assert scan.stamp == 2.0 and scan.times is not None and scan.ring is not None
    assert float(scan.times.max()) < 0.1 and float(scan.times.min()) >= 0.0
    # Only rings below the horizon return, and each ring's range is 1 m / sin(−elevation).
    el = model.elevations_rad()[scan.ring]
    assert float(el.max()) < 0.0
    r = np.linalg.norm(scan.points, axis=1)
    np.testing.assert_allclose(r, 1.0 / np.sin(-el), atol=5 * model.range_noise_m)


def test_motion_distortion_shifts_late_columns(flat_world: TrackWorld) -> None:
    model = exact(LidarModel.spinning64())
    speed = 50.0

    def pose_at(t: np.ndarray) -> np.ndarray:
        xyz = np.column_stack([50.0 + speed * t, np.zeros_like(t), np.ones_like(t)])
        return se3.make_pose(np.broadcast_to(np.eye(3), (len(t), 3, 3)), xyz)

    rng = np.random.default_rng(0)
    static = cast_scan(flat_world.scene, model, pose_at(np.zeros(1))[0], rng)
    moving = cast_scan(flat_world.scene, model, pose_at, rng)
    no_md = cast_scan(flat_world.scene, model, pose_at, rng, motion_distortion=False)
    np.testing.assert_allclose(no_md.points, static.points)
    last = model.n_columns - 1
    dt_last = last / (model.n_columns * model.rate_hz)
    assert dt_last == pytest.approx(0.1, abs=1e-3)
    for column, expected in ((last, speed * dt_last), (0, 0.0)):
        a = static.select(np.asarray(static.column) == column)
        b = moving.select(np.asarray(moving.column) == column)
        assert a.ring is not None and b.ring is not None and b.times is not None
        common, ia, ib = np.intersect1d(a.ring, b.ring, return_indices=True)
        assert len(common) >= 40
        # each point is in the sensor frame at its own firing time (un-deskewed): in that frame
        # it equals the static point, and in the world it lies 50 m/s × t further along x
        np.testing.assert_allclose(b.points[ib], a.points[ia], atol=1e-3)
        world_b = np.einsum("ij,nj->ni", pose_at(np.array([b.times[0]]))[0][:3, :3], b.points[ib])
        world_b += pose_at(np.array([b.times[0]]))[0][:3, 3]
        world_a = a.points[ia] + pose_at(np.zeros(1))[0][:3, 3]
        d = world_b - world_a
        np.testing.assert_allclose(d[:, 0], expected, atol=1e-3)  # ≈ 50 m/s × 0.1 s = 5 m
        np.testing.assert_allclose(d[:, 1:], 0.0, atol=1e-3)
        np.testing.assert_allclose(b.times, column / (model.n_columns * model.rate_hz))


def test_dropout_fraction(flat_world: TrackWorld) -> None:
    pose = level_pose(50.0, 0.0, 1.0)
    base = LidarModel.spinning64()
    full = cast_scan(flat_world.scene, exact(base), pose, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    kept = [len(cast_scan(flat_world.scene, exact(base, dropout=0.1), pose, rng)) for _ in range(3)]
    assert float(np.mean(kept)) / len(full) == pytest.approx(0.9, abs=0.005)


def test_ray_directions_and_forward_sensor(world: TrackWorld) -> None:
    spin, iris = LidarModel.spinning64(), LidarModel.luminar_iris()
    d = spin.ray_directions()
    assert d.shape == (64 * 1024, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert d[0, 0] < -0.9 and d[0, 2] == pytest.approx(np.sin(np.deg2rad(-24.8)))  # behind, low
    assert d[63, 2] == pytest.approx(np.sin(np.deg2rad(2.0)))  # ring 63 of column 0: the top
    az = np.arctan2(d[::64, 1], d[::64, 0])
    assert az[256] == pytest.approx(np.pi / 2, abs=0.01)  # a quarter sweep later: left
    di = iris.ray_directions()
    az_i = np.degrees(np.arctan2(di[:, 1], di[:, 0]))
    assert float(az_i.max()) < 60.0 and float(az_i.min()) > -60.0 and az_i[0] > 59.0
    scan = cast_scan(world.scene, iris, world.sensor_pose(70.0), np.random.default_rng(0))
    assert (
        float(scan.points[:, 0].min()) > 0.0
        and float(np.linalg.norm(scan.points, axis=1).max()) <= 250.0
    )
    with pytest.raises(ConfigError, match="dropout"):
        LidarModel(dropout=1.5)
    with pytest.raises(ValueError, match="pose_at returned shape"):
        cast_scan(world.scene, spin, lambda t: np.eye(4), np.random.default_rng(0))


def test_sensor_pose_sits_above_ground(world: TrackWorld) -> None:
    s = np.array([10.0, 200.0, 400.0])
    poses = world.sensor_pose(s, 1.5, lateral_m=2.0)
    assert poses.shape == (3, 4, 4)
    for pose in poses:
        np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)
    ground = world.smooth_height(poses[:, :2, 3] - 1.5 * poses[:, :2, 2])
    np.testing.assert_allclose(poses[:, 2, 3] - ground, 1.5 * poses[:, 2, 2], atol=1e-9)
    f = world.pose_along(10.0, 20.0, t0=1.0, lateral_m=2.0, height_m=1.5)
    np.testing.assert_allclose(f(np.array([1.0, 10.5, 20.5])), poses)


def test_world_pickles_without_its_scenes(world: TrackWorld) -> None:
    clone = pickle.loads(pickle.dumps(world))
    np.testing.assert_array_equal(clone.vertices, world.vertices)
    pose = world.sensor_pose(70.0)
    a = cast_scan(world.scene, exact(LidarModel.spinning64()), pose, np.random.default_rng(0))
    b = cast_scan(clone.scene, exact(LidarModel.spinning64()), pose, np.random.default_rng(0))
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(
        clone.ground_height([[10.0, 1.0]]), world.ground_height([[10.0, 1.0]])
    )


def test_successive_casts(world: TrackWorld) -> None:
    model = LidarModel.spinning64()
    rng = np.random.default_rng(0)
    f = world.pose_along(50.0, 60.0)
    cast_scan(world.scene, model, f, rng)
    # successive casts from the same pose return a full scan each time (the cast's speed is
    # measured by benchmarks/lidar_sim.py, BENCHMARKS §4, not asserted here)
    sizes = [len(cast_scan(world.scene, model, f, rng, stamp=0.1 * k).points) for k in range(5)]
    assert min(sizes) > 0.5 * model.n_rings * model.n_columns


def test_ims_world_builds_with_structures_off_track() -> None:
    ims = resolve_track("IMS")
    cfg = WorldConfig(seed=0, section_length_m=1000.0, runoff_width_m=15.0, ground_resolution_m=2)
    world = TrackWorld.build(ims, cfg)
    assert len(world.sections) == 4
    tris = world.triangles[world.triangle_labels != LABELS["ground"]]
    pts = world.vertices[np.unique(tris.ravel()), :2]
    s, off = ims.project(pts)
    wr, wl = ims.widths_at(s)
    assert np.all(np.abs(off) >= np.where(off > 0, wl, wr) - 0.05)
    assert np.all(np.isfinite(world.ground_height(ims.centre)))
