"""A live and recorded 3D view of the racing front-end in rerun — the picture of the racing
paper's Fig. 3 for every scan of a ``localize`` run.

:class:`RaceView` is a per-scan observer of :func:`~adaptive_slam.apps.race_laps.run_laps`
(its ``on_scan`` argument): it reads the localizer's state after each step (read-only) and logs

- ``world/prior_map``: the track's prior map, decimated, once (static);
- ``world/submap``: the local submap the scan was registered against (decimated; logged when
  the localizer rebuilds it);
- ``world/sensor``: the estimated sensor pose (a transform), and under it, in the sensor frame,
  ``scan`` (the de-skewed scan, decimated, coloured by its LOAM feature class through an
  annotation context: edge, planar, neither, undefined), ``features`` (the downsampled points
  registered, edge / planar) and ``normals`` (the map normals of the score's point-to-plane
  pairs at the initial guess, arrows coloured by |n| as RGB = the x / y / z translation each
  constrains; the score's point-to-point pairs as ``point_pairs``);
- ``world/trajectory/estimated`` and ``world/trajectory/true``: the two trajectories as line
  strips (one entity per lap and block of :data:`TRAIL_BLOCK` scans, so the cost per scan stays
  bounded);
- the time series ``c/<axis>`` (the six components of c: ``rot_x`` … ``trans_z``),
  ``params/<name>`` (the front-end parameters used for the scan) and ``error/position_m``
  (evaluation only; never seen by a controller),

on the timelines ``scan`` (the sample index) and ``sim_time`` (the drive's time). ``view=True``
spawns the rerun viewer (or joins one already listening); ``record=PATH`` saves the same stream
to a ``.rrd`` file, written under a temporary name and renamed onto ``PATH`` by
:meth:`RaceView.commit` (a run that fails leaves no recording). ``rerun`` is imported only when a
view is made: the rest of the package does not pay for it.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.errors import AdaptiveSlamError, ConfigError

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from adaptive_slam.apps.race_laps import ScanEvent
    from adaptive_slam.lidar.localizer import AdaptiveLocalizer

FloatArray = NDArray[np.float64]

#: names of the six components of c, in the paper's order ξ = [θ; t]
C_AXES = ("rot_x", "rot_y", "rot_z", "trans_x", "trans_y", "trans_z")
#: scans per line-strip entity of a trajectory (each scan re-logs at most this many points)
TRAIL_BLOCK = 100
APPLICATION_ID = "adaptive_slam_localize"
#: the port of the viewer --view spawns or joins (rerun's default)
VIEWER_PORT = 9876
#: how long the end of a run waits for the viewer to take the last scans
FLUSH_TIMEOUT_S = 10.0

# feature classes of the scan (features.LABEL_*, undefined −1 shown as class 3)
_CLASS_NONE, _CLASS_EDGE, _CLASS_PLANAR, _CLASS_UNDEFINED = 0, 1, 2, 3
_CLASSES = (
    (_CLASS_NONE, "neither", (150, 150, 150)),
    (_CLASS_EDGE, "edge", (230, 60, 40)),
    (_CLASS_PLANAR, "planar", (40, 120, 230)),
    (_CLASS_UNDEFINED, "undefined", (90, 90, 90)),
)


def check_flags(view: bool, record: str | None) -> Path | None:
    """``--view`` and ``--record``, checked before any work (``ConfigError`` naming the flag):
    a display for the viewer, a writable ``.rrd`` path, rerun not switched off (``$RERUN``);
    the path to record to."""
    if view:
        check_view()
    path = check_record_path(record) if record is not None else None
    import rerun as rr

    if not rr.is_enabled(rr.RecordingStream(APPLICATION_ID)):
        flag = "--view" if view else "--record"
        raise ConfigError(f"{flag}: rerun is switched off in this environment ($RERUN)")
    return path


def check_record_path(value: str) -> Path:
    """``--record``'s path, proven writable before any work: it must end in ``.rrd``, must not
    be a folder, and its folder (or the nearest one that exists) must take a new file.
    ``ConfigError`` naming the flag and the value otherwise."""
    path = Path(value).expanduser()
    if path.suffix != ".rrd":
        raise ConfigError(f"--record {value}: a rerun recording must end in .rrd")
    if path.is_dir():
        raise ConfigError(f"--record {value}: is a folder; give a file name ending in .rrd")
    if path.exists() and not path.is_file():
        raise ConfigError(f"--record {value}: exists and is not a regular file")
    folder = path.parent
    while not folder.exists():
        if folder == folder.parent:
            break
        folder = folder.parent
    if not folder.is_dir():
        raise ConfigError(f"--record {value}: {folder} is not a folder")
    try:  # the real test (root may write where the mode bits say no, a read-only mount not)
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=folder)
    except OSError as exc:
        raise ConfigError(
            f"--record {value}: {folder} is not writable ({exc.strerror or exc})"
        ) from None
    os.close(fd)
    os.unlink(probe)
    return path


def check_view() -> None:
    """``--view`` needs a display to open the viewer on (Linux: ``$DISPLAY`` or
    ``$WAYLAND_DISPLAY``); ``ConfigError`` naming the flag otherwise."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise ConfigError(
            "--view: no display to open the rerun viewer on ($DISPLAY and $WAYLAND_DISPLAY are "
            "unset); use --record FILE.rrd and open it later with `rerun FILE.rrd`"
        )


def _decimate(n: int, n_max: int) -> NDArray[np.int64] | slice:
    """An even, deterministic selection of at most ``n_max`` of ``n`` items."""
    if n <= n_max:
        return slice(None)
    return np.linspace(0, n - 1, n_max).astype(np.int64)


class _Trail:
    """A trajectory as line strips: one entity per lap and block of :data:`TRAIL_BLOCK` scans
    (consecutive blocks share their end point, so the line is continuous within a lap)."""

    def __init__(self, root: str) -> None:
        self.root = root
        self._key: tuple[int, int] | None = None
        self._points: list[FloatArray] = []
        self._n_in_lap = 0
        self._lap = -1

    def add(self, lap: int, xyz: FloatArray) -> tuple[str, FloatArray]:
        """Add a position; the entity path and the points of its block to log."""
        if lap != self._lap:
            self._lap, self._n_in_lap, self._points = lap, 0, []
        block = self._n_in_lap // TRAIL_BLOCK
        if self._key is not None and self._key != (lap, block) and self._key[0] == lap:
            self._points = self._points[-1:]  # the new block starts where the last one ended
        self._key = (lap, block)
        self._points.append(np.asarray(xyz, dtype=np.float64))
        self._n_in_lap += 1
        return f"{self.root}/lap{lap}/block{block:04d}", np.asarray(self._points)


class RaceView:
    """The per-scan rerun view of a ``localize`` run (see the module docstring). Call it with
    each scan's event; :meth:`commit` after the run's other outputs are written; :meth:`close`
    always (a context manager does). ``max_*`` cap the points logged per scan and once."""

    def __init__(
        self,
        view: bool = False,
        record: Path | None = None,
        max_map_points: int = 300_000,
        max_submap_points: int = 30_000,
        max_scan_points: int = 15_000,
        max_normals: int = 600,
        normal_length_m: float = 1.5,
    ) -> None:
        import rerun as rr
        import rerun.blueprint as rrb

        self._rr = rr
        self.record = record
        self.caps = (max_map_points, max_submap_points, max_scan_points, max_normals)
        self.normal_length_m = normal_length_m
        self._rec = rr.RecordingStream(APPLICATION_ID)
        self._tmp: Path | None = None
        self._made: list[Path] = []
        sinks: list[Any] = []
        if view:  # first: a viewer that cannot start stops the run before anything is made
            # joins a viewer already listening on the port, else starts one and waits for it
            rr.spawn(
                port=VIEWER_PORT,
                connect=False,
                executable_path=_viewer_executable(),
                recording=self._rec,
            )
            if not _listening(VIEWER_PORT):
                raise AdaptiveSlamError(
                    f"--view: the rerun viewer did not start on port {VIEWER_PORT} (its own "
                    "message is above); record the run with --record FILE.rrd instead"
                )
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy"))
        if record is not None:
            missing = []
            for folder in [record.parent, *record.parent.parents]:
                if folder.exists():
                    break
                missing.append(folder)
            record.parent.mkdir(parents=True, exist_ok=True)
            self._made = missing  # removed again if the run leaves no recording
            fd, tmp = tempfile.mkstemp(prefix=f".{record.name}.", suffix=".rrd", dir=record.parent)
            os.close(fd)
            self._tmp = Path(tmp)
            sinks.append(rr.FileSink(self._tmp))
        blueprint = rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(
                    origin="world",
                    name="scan, submap, normals behind c, trajectories",
                    eye_controls=rrb.EyeControls3D(tracking_entity="world/sensor"),
                ),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="c", name="constrainability c"),
                    rrb.Grid(
                        *(
                            rrb.TimeSeriesView(origin=f"params/{name}", name=name)
                            for name in _param_names()
                        ),
                        name="parameters",
                    ),
                    rrb.TimeSeriesView(origin="error", name="position error (evaluation)"),
                    row_shares=[2, 3, 1],
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )
        self._rec.set_sinks(*sinks, default_blueprint=blueprint)
        self._est = _Trail("world/trajectory/estimated")
        self._true = _Trail("world/trajectory/true")
        self._map_logged = False
        self._submap_id: int | None = None
        self._committed = False
        self._log_static()

    # --- static content ---------------------------------------------------------------------------
    def _log_static(self) -> None:
        rr, rec = self._rr, self._rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            "world/sensor/scan",
            rr.AnnotationContext(
                [rr.ClassDescription(info=(cid, name, rgb)) for cid, name, rgb in _CLASSES]
            ),
            static=True,
        )
        rec.log(
            "world/sensor/features",
            rr.AnnotationContext(
                [rr.ClassDescription(info=(cid, name, rgb)) for cid, name, rgb in _CLASSES[1:3]]
            ),
            static=True,
        )
        colours = [(200, 60, 60), (60, 170, 60), (60, 90, 220)] * 2
        for k, axis in enumerate(C_AXES):
            rec.log(
                f"c/{axis}",
                rr.SeriesLines(colors=[colours[k]], names=[axis], widths=[2.0 if k >= 3 else 1.0]),
                static=True,
            )
        rec.log("error/position_m", rr.SeriesLines(names=["position error (m)"]), static=True)
        for name, colour in (("estimated", (240, 170, 20)), ("true", (40, 200, 120))):
            rec.log(f"world/trajectory/{name}", rr.LineStrips3D([], colors=[colour]), static=True)

    def _log_map(self, loc: AdaptiveLocalizer) -> None:
        pts = loc.map.points
        sel = _decimate(len(pts), self.caps[0])
        self._rec.log(
            "world/prior_map",
            self._rr.Points3D(pts[sel], colors=[(110, 110, 110)], radii=[0.08]),
            static=True,
        )
        self._map_logged = True

    # --- per scan ---------------------------------------------------------------------------------
    def __call__(self, event: ScanEvent) -> None:
        """Log one localized scan (see the module docstring for what goes where)."""
        rr, rec, loc = self._rr, self._rec, event.localizer
        if not self._map_logged:
            self._log_map(loc)
        rec.set_time("scan", sequence=int(event.index))
        rec.set_time("sim_time", duration=float(event.time_s))
        pose = np.asarray(event.result.pose, dtype=np.float64)
        if np.isfinite(pose).all():
            rec.log("world/sensor", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        submap = loc.submap
        if submap is not None and id(submap) != self._submap_id:
            self._submap_id = id(submap)
            sel = _decimate(len(submap), self.caps[1])
            rec.log(
                "world/submap",
                rr.Points3D(submap.points[sel], colors=[(90, 200, 220)], radii=[0.12]),
            )
        last = loc.last_scan
        if last is not None:
            sel = _decimate(len(last.points), self.caps[2])
            labels = np.asarray(last.labels[sel], dtype=np.int16)
            classes = np.where(labels < 0, _CLASS_UNDEFINED, labels).astype(np.uint16)
            rec.log("world/sensor/scan", rr.Points3D(last.points[sel], class_ids=classes))
            feature_class = np.where(last.source_is_edge, _CLASS_EDGE, _CLASS_PLANAR)
            rec.log(
                "world/sensor/features",
                rr.Points3D(last.source, class_ids=feature_class.astype(np.uint16), radii=[0.15]),
            )
            plane_pts, normals, point_pts = loc.score_correspondences()
            sel = _decimate(len(plane_pts), self.caps[3])
            rgb = (np.abs(normals[sel]) * 255).clip(0, 255).astype(np.uint8)
            rec.log(
                "world/sensor/normals",
                rr.Arrows3D(
                    origins=plane_pts[sel],
                    vectors=normals[sel] * self.normal_length_m,
                    colors=rgb,
                ),
            )
            rec.log(
                "world/sensor/point_pairs",
                rr.Points3D(point_pts, colors=[(230, 60, 40)], radii=[0.2]),
            )
        c = np.asarray(event.result.stats.get("constrainability", np.full(6, np.nan)), float)
        for axis, value in zip(C_AXES, c, strict=True):
            rec.log(f"c/{axis}", rr.Scalars(float(value)))
        for name, value in event.params.items():
            rec.log(f"params/{name}", rr.Scalars(float(value)))
        rec.log("error/position_m", rr.Scalars(float(event.row["position_error_m"])))
        for trail, p in ((self._est, pose), (self._true, event.true_pose)):
            if np.isfinite(p[:3, 3]).all():
                path, strip = trail.add(int(event.lap), p[:3, 3])
                rec.log(path, rr.LineStrips3D([strip]))

    # --- lifetime ---------------------------------------------------------------------------------
    def commit(self) -> Path | None:
        """Finish the stream and move the recording onto ``record`` (its path; ``None``
        without one)."""
        self._finish()
        if self._tmp is None or self.record is None:
            return None
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self._tmp, 0o666 & ~umask)
        os.replace(self._tmp, self.record)
        self._tmp = None
        self._committed = True
        return self.record

    def _finish(self) -> None:
        try:
            self._rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except RuntimeError as exc:  # a viewer closed or never reached: the file is still whole
            log.warning("rerun: %s; the live view may lack the last scans", _first_line(exc))
        self._rec.disconnect()  # finalizes the file sink (footer); the viewer keeps its data

    def close(self) -> None:
        """Stop logging; an uncommitted recording (a failed run) is removed."""
        if not self._committed:
            self._finish()
            if self._tmp is not None:
                self._tmp.unlink(missing_ok=True)
                self._tmp = None
            for folder in self._made:  # the folders made for it, innermost first
                try:
                    folder.rmdir()
                except OSError:
                    break

    def __enter__(self) -> RaceView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _param_names() -> list[str]:
    from adaptive_slam.lidar.localizer import PARAM_SPACE

    return [spec.name for spec in PARAM_SPACE]


def _listening(port: int) -> bool:
    """Whether something accepts connections on ``127.0.0.1:port``."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.settimeout(2.0)
        return sock.connect_ex(("127.0.0.1", port)) == 0


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _viewer_executable() -> str | None:
    """The ``rerun`` viewer installed beside this Python (a venv's bin/), so that it is found
    without the venv on ``$PATH``; ``None``: search ``$PATH``."""
    candidate = Path(sys.executable).with_name("rerun")
    return str(candidate) if candidate.exists() else None
