"""Issue 18 D: the live view of the 2D SLAM. Headless (Agg) only: the snapshots of a run share
one image size and one set of axes limits (they read as an animation), the map image is updated
incrementally and rebuilt when the graph moves a drawn keyframe, the limits only grow, and
``--view`` without a display is refused with one line before the log is read."""

from __future__ import annotations

import json
import struct
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from adaptive_slam.cli import main
from adaptive_slam.errors import AdaptiveSlamError
from adaptive_slam.slam2d import viewer as viewer_module
from adaptive_slam.slam2d.viewer import SlamViewer, check_display


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from a PNG's IHDR chunk."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", head[16:24])
    return int(width), int(height)


def test_snapshots_share_size_and_axes_limits(tmp_path: Path, monkeypatch: Any) -> None:
    seen: list[tuple[Any, ...]] = []
    save = SlamViewer.save

    def recording_save(self: SlamViewer, path: str | Path) -> None:
        if Path(path).name.startswith("frame_"):  # not map.png, drawn by the same class
            box = tuple(self.ax.get_position().bounds)
            seen.append((self.ax.get_xlim(), self.ax.get_ylim(), box))
        save(self, path)

    monkeypatch.setattr(SlamViewer, "save", recording_save)
    out = tmp_path / "out"
    argv = ["slam2d", "--log", "sim:room", "--out", str(out), "--no-progress"]
    assert main([*argv, "--snapshot-every", "25"]) == 0
    frames = sorted((out / "snapshots").glob("frame_*.png"))
    assert len(frames) == len(seen) == 5  # scans 0, 25, ..., 100 of 103
    assert len({png_size(p) for p in frames}) == 1
    assert len(set(seen)) == 1, seen  # same limits and same axes box in every frame
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["view_extent_grows"] == 0
    (x0, x1), (y0, y1), _ = seen[0]
    assert [x0, x1, y0, y1] == pytest.approx(metrics["view_extent_m"], abs=1e-3)
    # the extent holds the whole estimate and its map (the room is about 5 x 6 m)
    traj = np.loadtxt(out / "trajectory.tum")[:, 1:3]
    assert (traj[:, 0] > x0).all() and (traj[:, 0] < x1).all()
    assert (traj[:, 1] > y0).all() and (traj[:, 1] < y1).all()
    assert x1 - x0 < 15 and y1 - y0 < 15


class FakeSlam:
    """What the viewer reads from Slam2D: keyframes (with points), graph poses, trajectory."""

    def __init__(self) -> None:
        self.keyframes: list[Any] = []
        self.graph = SimpleNamespace(poses=np.zeros((0, 3)))

    def add(self, pose: list[float], points: np.ndarray) -> None:
        self.keyframes.append(SimpleNamespace(points=points))
        self.graph.poses = np.vstack([self.graph.poses, pose])

    def trajectory(self) -> Any:
        return SimpleNamespace(poses=self.graph.poses)


def test_map_image_incremental_rebuilt_on_moved_keyframe_and_limits_grow(tmp_path: Path) -> None:
    viewer = SlamViewer(snapshot_dir=tmp_path / "snaps", every=1)
    viewer.set_extent((-5.0, 5.0, -5.0, 5.0))
    slam = FakeSlam()
    wall = np.column_stack([np.full(20, 2.0), np.linspace(-1.0, 1.0, 20)])
    slam.add([0.0, 0.0, 0.0], wall)
    viewer.update(slam, wall, slam.graph.poses[-1], 0)
    first = int(viewer._grid.sum())
    assert first > 0
    slam.add([1.0, 0.0, 0.0], wall)  # a new keyframe: added to the image, no rebuild
    viewer.update(slam, wall, slam.graph.poses[-1], 1)
    assert viewer.n_map_rebuilds == 0 and viewer._grid.sum() > first
    slam.graph.poses[0, 1] += 0.5  # a loop closure moves a drawn keyframe: rebuilt
    viewer.update(slam, wall, slam.graph.poses[-1], 2)
    assert viewer.n_map_rebuilds == 1
    slam.add([9.0, 0.0, 0.0], wall)  # beyond the limits: they grow, in whole 5 m steps
    viewer.update(slam, wall, slam.graph.poses[-1], 3)
    assert viewer.n_extent_grows == 1
    assert viewer.ax.get_xlim() == pytest.approx((-5.0, 15.0))
    assert viewer.ax.get_ylim() == pytest.approx((-5.0, 5.0))
    sizes = {png_size(p) for p in (tmp_path / "snaps").glob("*.png")}
    assert len(sizes) == 1 and viewer.n_snapshots == 4
    viewer.close()


def test_view_without_display_one_line_exit_2_before_reading_the_log(
    tmp_path: Path, monkeypatch: Any, capsys: Any
) -> None:
    with pytest.raises(AdaptiveSlamError, match="needs a display"):
        check_display()  # the tests run on Agg

    def no_read(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("the log was read before --view was checked")

    monkeypatch.setattr("adaptive_slam.cli.load_log", no_read)
    out = tmp_path / "out"
    assert main(["slam2d", "--log", "sim:room", "--out", str(out), "--view"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--view needs a display" in err[0], err
    assert not out.exists()


def window_viewer(monkeypatch: Any, clock: list[float], blit_cost: float) -> SlamViewer:
    """A viewer on the window's path (redraws paced by their cost, each one blitted) on the Agg
    canvas, which is TkAgg's canvas without the Tk window: the same draw and blit calls. The
    viewer's clock is ``clock[0]``; each blit advances it by ``blit_cost`` seconds."""
    monkeypatch.setattr(viewer_module, "time", SimpleNamespace(perf_counter=lambda: clock[0]))
    viewer = SlamViewer(max_rate_hz=5.0, time_budget=0.08)
    viewer.interactive = True  # what check_display would allow with a display
    viewer.set_extent((-5.0, 5.0, -5.0, 5.0))
    blit = viewer._blit

    def costly_blit() -> None:
        blit()
        clock[0] += blit_cost

    monkeypatch.setattr(viewer, "_blit", costly_blit)
    return viewer


@pytest.mark.parametrize(
    ("blit_cost", "lo", "hi"),
    [
        (0.1, 12, 20),  # costly redraws: paced by the 8 % budget (one every ~1.25 s)
        (0.005, 90, 101),  # cheap ones: at most 5 a second
    ],
)
def test_window_redraws_decimated_to_the_time_budget(
    monkeypatch: Any, blit_cost: float, lo: int, hi: int
) -> None:
    clock = [0.0]
    viewer = window_viewer(monkeypatch, clock, blit_cost)
    slam = FakeSlam()
    wall = np.column_stack([np.full(20, 2.0), np.linspace(-1.0, 1.0, 20)])
    slam.add([0.0, 0.0, 0.0], wall)
    n_scans = 4000
    for n in range(n_scans):  # 20 s of SLAM at 200 scans/s
        clock[0] += 0.005
        if viewer.wants(n):
            viewer.update(slam, wall, slam.graph.poses[-1], n)
    assert lo <= viewer.n_redraws <= hi, viewer.n_redraws
    assert viewer.n_snapshots == 0
    slam_seconds = n_scans * 0.005
    assert viewer.draw_seconds == pytest.approx(clock[0] - slam_seconds)
    assert viewer.draw_seconds / slam_seconds <= 0.1  # the SLAM slowed by at most ~10 %
    viewer.close()


def test_window_frame_shows_scan_legend_and_frame(monkeypatch: Any) -> None:
    """A blitted frame: the map image is drawn over the cached background, so the legend and the
    axes' frame must be drawn after it or they are hidden; the scan is red over the grey map."""
    clock = [0.0]
    viewer = window_viewer(monkeypatch, clock, 0.0)
    slam = FakeSlam()
    wall = np.column_stack([np.full(200, 2.0), np.linspace(-2.0, 2.0, 200)])
    slam.add([0.0, 0.0, 0.0], wall)
    viewer.update(slam, wall, np.array([0.0, 0.0, 0.0]), 0)
    assert viewer.n_redraws == 1
    rgba = np.asarray(viewer.fig.canvas.buffer_rgba())  # type: ignore[attr-defined]
    height = rgba.shape[0]

    def region(artist: Any, pad: int = 0) -> np.ndarray:
        box = artist.get_window_extent()
        rows = slice(int(height - box.y1) - pad, int(height - box.y0) + pad)
        return rgba[rows, int(box.x0) - pad : int(box.x1) + pad, :3].astype(int)

    assert viewer._live is not None
    legend = region(viewer._live["legend"])
    assert (legend.max(axis=2) < 100).sum() > 50  # its (black) text is on screen
    scan = region(viewer._live["scan"])
    red = (scan[..., 0] > 200) & (scan[..., 1] < 80) & (scan[..., 2] < 80)
    assert red.sum() > 20
    # the axes' frame, also under the map image: all four sides drawn
    dark = region(viewer.ax, pad=2).max(axis=2) < 100
    sides = [dark[:5].any(axis=0), dark[-5:].any(axis=0)]  # top, bottom
    sides += [dark[:, :5].any(axis=1), dark[:, -5:].any(axis=1)]  # left, right
    assert [side.mean() > 0.95 for side in sides] == [True] * 4
    viewer.close()


@pytest.mark.parametrize("extent", ["[1,0,0,1]", "[0,1,0]"])
def test_bad_view_extent_one_line_exit_2(tmp_path: Path, capsys: Any, extent: str) -> None:
    out = tmp_path / "out"
    argv = ["slam2d", "--log", "sim:room", "--out", str(out), "--snapshot-every", "10"]
    assert main([*argv, f"view_extent={extent}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "view_extent" in err[0], err
    assert not out.exists()
