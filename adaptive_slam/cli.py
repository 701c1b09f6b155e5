"""The ``adaptive-slam`` command.

Sub-commands:
- ``slam2d``: the 2D ICP SLAM on a log; flags are shortcuts for keys of the Hydra config
  ``conf/slam2d.yaml`` and any further ``key=value`` argument overrides that config.
- ``icp-ab``: the AGV paper's A/B scan-matching experiment on the simulated room.
- ``localize``: simulate laps on a race track and localize them against its prior map with a
  static front-end configuration (``conf/localize.yaml``, ``conf/env/frontend/*.yaml``).
- ``lio``: the LiDAR-inertial SLAM (GTSAM iSAM2 keyframe graph) on a drive folder
  (``adaptive_slam.apps.lio_run``).
- ``train``: a training or baseline run (``conf/config.yaml``); every further argument goes to the
  Hydra app, e.g. ``adaptive-slam train env=race controller=sac`` or ``-m reward.w_res=0.5,1,2``.
- ``summarize``: collect a multirun directory into one table (``summary.csv``).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import textwrap
from pathlib import Path
from typing import Any

from adaptive_slam.errors import AdaptiveSlamError

log = logging.getLogger("adaptive_slam")


def _compose(config_name: str, overrides: list[str]) -> dict[str, Any]:
    """Compose ``conf/<config_name>.yaml`` with Hydra and return it as a plain dict."""
    from hydra import compose, initialize_config_module
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
            cfg = compose(config_name, overrides=overrides)
    except (HydraException, OmegaConfBaseException) as exc:
        raise AdaptiveSlamError(f"config: {exc}") from None
    container = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(container, dict)
    return {str(k): v for k, v in container.items()}


def _slam2d_overrides(args: argparse.Namespace) -> list[str]:
    mapping = {
        "log": args.log,
        "out": args.out,
        "reference": args.reference,
        "relations": args.relations,
        "slam.tracking.variant": args.variant,
        "slam.tracking.mode": args.mode,
        "slam.loop_closure.enabled": args.loop_closure,
        "slam.tracking.use_odometry": args.use_odometry,
        "view": True if args.view else None,
        "snapshot_every": args.snapshot_every,
        "lenient": True if args.lenient else None,
        "progress": False if args.no_progress else None,
        "slam.scan_filter.max_range_m": args.max_range,
        "scan_topic": args.scan_topic,
        "odom_topic": args.odom_topic,
        "localization.map": args.localize_on,
    }
    out = []
    for key, value in mapping.items():
        if value is None:
            continue
        if isinstance(value, bool):
            value = str(value).lower()
        elif isinstance(value, str):
            value = json.dumps(value)  # quoted, so paths with '=' or ':' stay strings
        out.append(f"{key}={value}")
    return out + list(args.overrides)


def load_log(
    spec: str,
    *,
    lenient: bool = False,
    seed: int = 0,
    scan_topic: str = "/scan",
    odom_topic: str = "/odom",
    interpolate_odometry: bool = True,
) -> Any:
    """Read a scan log: a path (CARMEN, RPLIDAR CSV or folder, ROS 2 bag with its topics
    ``scan_topic`` and ``odom_topic``, empty: none) or ``sim:hallway`` / ``sim:room``."""
    from adaptive_slam.datasets import ScanLog, read_scan_log

    if spec.startswith("sim:"):
        from adaptive_slam.sim import make_room, make_room_and_hallway, simulate_run

        worlds = {"hallway": make_room_and_hallway, "room": make_room}
        name = spec[4:]
        if name not in worlds:
            raise AdaptiveSlamError(
                f"log {spec!r}: unknown simulated world; use sim:hallway or sim:room"
            )
        run = simulate_run(worlds[name](seed), seed=seed)
        return ScanLog(scans=run.scans, path=Path(spec))
    return read_scan_log(
        spec,
        lenient=lenient,
        scan_topic=scan_topic,
        odom_topic=odom_topic,
        interpolate_odometry=interpolate_odometry,
    )


def load_reference(spec: str, scan_log: Any) -> Any:
    """A reference trajectory: ``log`` (the input's pose fields), a TUM/KITTI file, or a log."""
    from adaptive_slam.datasets import read_scan_log
    from adaptive_slam.errors import InputFormatError
    from adaptive_slam.geometry.trajectory import read_trajectory

    if spec == "log":
        ref = scan_log.logged_trajectory()
        if ref is None:
            raise AdaptiveSlamError(f"--reference log: {scan_log.path} has no pose fields")
        return ref
    path = Path(spec)
    if not path.exists():
        raise InputFormatError(path, None, "reference file not found")
    if path.suffix.lower() in (".tum", ".txt", ".kitti", ".csv"):
        return read_trajectory(path)
    ref = read_scan_log(path).logged_trajectory()
    if ref is None:
        raise InputFormatError(path, None, "log has no pose fields to use as reference")
    return ref


def _log_and_reference(cfg: Any) -> tuple[Any, Any]:
    """The scan log of a slam2d command config and its reference (``None`` without one)."""
    scan_log = load_log(
        cfg.log,
        lenient=cfg.lenient,
        seed=cfg.seed,
        scan_topic=cfg.scan_topic,
        odom_topic=cfg.odom_topic,
        interpolate_odometry=cfg.interpolate_odometry,
    )
    reference = load_reference(cfg.reference, scan_log) if cfg.reference else None
    return scan_log, reference


def cmd_slam2d(args: argparse.Namespace) -> int:
    """Run the 2D SLAM and write its outputs as one set (see :class:`OutputSet`)."""
    from adaptive_slam.atomic import OutputSet
    from adaptive_slam.config_build import build_dataclass
    from adaptive_slam.datasets import read_relations
    from adaptive_slam.errors import ConfigError
    from adaptive_slam.slam2d.config import Slam2DCommandConfig
    from adaptive_slam.slam2d.run import run_slam2d, write_outputs
    from adaptive_slam.slam2d.viewer import SlamViewer, check_display, log_extent

    cfg = build_dataclass(Slam2DCommandConfig, _compose("slam2d", _slam2d_overrides(args)))
    if cfg.localization.map is not None:
        return _localize_on_map(cfg)
    ext = cfg.view_extent
    if ext is not None and (len(ext) != 4 or not (ext[0] < ext[1] and ext[2] < ext[3])):
        raise ConfigError(f"view_extent: [xmin, xmax, ymin, ymax] with min < max, not {ext}")
    if cfg.view:
        check_display()  # one line, exit 2, before the log is read
    with OutputSet(cfg.out) as outputs:  # the output location is proven before any work
        scan_log, reference = _log_and_reference(cfg)
        relations = read_relations(cfg.relations) if cfg.relations else None
        viewer = None
        if cfg.view or cfg.snapshot_every > 0:
            snap = outputs.path("snapshots") if cfg.snapshot_every > 0 else None
            # the window redraws on a wall-clock budget; snapshots every N scans
            viewer = SlamViewer(
                interactive=cfg.view, snapshot_dir=snap, every=cfg.snapshot_every or 1
            )
            extent = (
                (ext[0], ext[1], ext[2], ext[3])
                if ext is not None
                else log_extent(scan_log, cfg.slam.scan_filter)
            )
            if extent is not None:  # fixed axes (they only grow): the frames read as an animation
                viewer.set_extent(extent)
            viewer.n_total = len(scan_log)
        try:
            run = run_slam2d(
                scan_log,
                cfg.slam,
                reference=reference,
                relations=relations,
                relations_time_offset_s=cfg.relations_time_offset_s,
                relations_time_tolerance_s=cfg.relations_time_tolerance_s,
                viewer=viewer,
                progress=cfg.progress and sys.stderr.isatty(),
            )
        finally:
            if viewer is not None:
                viewer.close()
        if viewer is not None:
            run.metrics.update(viewer.stats())
        _check_processed(run.metrics, cfg)
        with outputs.writing() as staging:
            written = write_outputs(run, staging, reference)
        committed = outputs.commit()
        paths = {k: committed[p.name] for k, p in written.items()}
        if "snapshots" in committed:
            paths["snapshots"] = committed["snapshots"]
    keys = (
        "n_scans",
        "n_skipped_scans",
        "scans_per_second",
        "n_loop_closures",
        "ate_rmse_m",
        "relations_trans_mean_m",
        "relations_rot_mean_deg",
    )
    summary = {k: run.metrics[k] for k in keys if k in run.metrics}
    print(json.dumps(summary, indent=2))
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0


def _localize_on_map(cfg: Any) -> int:
    """``slam2d --localize-on DIR``: track the log on DIR's saved map; write trajectory.tum,
    metrics.json (and groundtruth.tum with a reference) as one set."""
    from adaptive_slam.atomic import OutputSet
    from adaptive_slam.errors import ConfigError
    from adaptive_slam.slam2d.localize_map import (
        read_saved_map,
        run_localization,
        write_localization_outputs,
    )

    map_dir = Path(cfg.localization.map)
    if Path(cfg.out).resolve() == map_dir.resolve():
        raise ConfigError(f"--out {cfg.out}: must differ from --localize-on (it holds the map)")
    if cfg.view or cfg.snapshot_every > 0 or cfg.relations:
        raise ConfigError("--localize-on: --view, --snapshot-every and --relations are for mapping")
    map_points = read_saved_map(map_dir)  # before any work, like the output location
    with OutputSet(cfg.out) as outputs:
        scan_log, reference = _log_and_reference(cfg)
        trajectory, metrics, online = run_localization(
            scan_log,
            map_points,
            cfg.slam,
            cfg.localization.initial_pose,
            map_dir=map_dir,
            reference=reference,
            global_search=cfg.localization.global_search,
            min_inlier_ratio=cfg.localization.min_inlier_ratio,
            recent_scans=cfg.localization.recent_scans,
            local_slam=cfg.localization.local_slam,
            anchor_sigmas=cfg.localization.anchor_sigmas,
        )
        _check_processed(metrics, cfg)
        with outputs.writing() as staging:
            written = write_localization_outputs(staging, trajectory, metrics, reference, online)
        committed = outputs.commit()
        paths = [committed[p.name] for p in written.values()]
    keys = ("n_scans", "n_skipped_scans", "scans_per_second", "localization_inlier_ratio_mean")
    print(json.dumps({k: metrics[k] for k in (*keys, "ate_rmse_m") if k in metrics}, indent=2))
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0


def _check_processed(metrics: dict[str, Any], cfg: Any) -> None:
    """A run in which the SLAM used no scan is an error (with the filter counts), not a
    success: nothing is written."""
    n, skipped = int(metrics["n_scans"]), int(metrics["n_skipped_scans"])
    if n > skipped:
        return
    f = cfg.slam.scan_filter
    high = "sensor max" if f.max_range_m is None else f"{f.max_range_m:g}"
    window = f"[{f.min_range_m:g}, {high})"
    raise AdaptiveSlamError(
        f"log {cfg.log}: no scan was processed ({skipped} of {n} skipped with fewer than "
        f"slam.scan_filter.min_points={f.min_points} beams; beams dropped: "
        f"{metrics.get('n_out_of_range_beams', 0)} outside the range window {window}, "
        f"{metrics.get('n_invalid_beams', 0)} non-finite, "
        f"{metrics.get('n_low_quality_beams', 0)} below min_quality)"
    )


def cmd_icp_ab(args: argparse.Namespace) -> int:
    """The paper's A/B experiment: print the per-variant table and write ab_results.json."""
    from adaptive_slam.apps.icp_ab_experiment import ab_experiment, format_ab_table
    from adaptive_slam.atomic import prepare_output_dir, write_json
    from adaptive_slam.errors import ConfigError

    if args.repeats < 1:
        raise ConfigError(f"--repeats: {args.repeats} is out of range; it must be >= 1")
    if args.seed < 0:
        raise ConfigError(f"--seed: {args.seed} is out of range; it must be >= 0")
    if args.out:
        prepare_output_dir(args.out)  # proven before the experiment runs
    rows = ab_experiment(seed=args.seed, repeats=args.repeats)
    print(format_ab_table(rows))
    if args.out:
        write_json(Path(args.out) / "ab_results.json", rows)
    return 0


def cmd_simulate_drive(args: argparse.Namespace) -> int:
    """A simulated urban LiDAR-inertial drive along a KITTI trajectory, written as one folder."""
    from adaptive_slam.sim.urban_drive import simulate_urban_drive

    def progress(i: int, n: int) -> None:
        if sys.stderr.isatty() and (i == n or i % 10 == 0):
            print(f"\rsimulate-drive: {i}/{n} sweeps", end="\n" if i == n else "", file=sys.stderr)

    record = simulate_urban_drive(
        args.poses,
        args.out,
        frames=args.frames,
        max_seconds=args.max_seconds,
        seed=args.seed,
        calib=args.calib,
        progress=progress,
    )
    scans = record["frames"]
    seconds = record["timing_s"]["scans_and_write"]
    print(
        f"{args.out}: {scans} sweeps ({record['points_per_scan_mean']:.0f} points each), "
        f"{record['path_length_m']:.0f} m, IMU at {record['imu_rate_hz']:g} Hz; "
        f"{scans / max(seconds, 1e-9):.1f} scans/s"
    )
    return 0


def cmd_lio(args: argparse.Namespace) -> int:
    """The LiDAR-inertial SLAM over a sequence folder, its outputs written as one set."""
    from adaptive_slam.apps.lio_run import run_lio_command

    run = run_lio_command(
        args.data,
        args.out,
        args.reference,
        not args.no_imu,
        args.frames,
        args.imu_graph,
        args.features == "loam",
        args.controller,
        args.heads,
        args.loop_threshold,
        args.calibrate_loop_threshold,
    )
    keys = (
        "sweeps",
        "keyframes",
        "loop_attempts",
        "loops_accepted",
        "loops_wrong",
        "ATE_T_m",
        "ATE_T_percent",
        "ATE_R_deg",
        "scans_per_s",
    )
    print(json.dumps({k: run.metrics[k] for k in keys if k in run.metrics}, indent=2))
    print(f"wrote {args.out}")
    return 0


def _localize_overrides(args: argparse.Namespace) -> list[str]:
    mapping = {
        "scenario.track": args.track,
        "laps": args.laps,
        "seed": args.seed,
        "out": args.out,
        "progress": False if args.no_progress else None,
    }
    out = [f"{FRONTEND_GROUP}={args.params}"] if args.params else []
    for key, value in mapping.items():
        if value is not None:
            out.append(f"{key}={json.dumps(value) if isinstance(value, str) else value}")
    # `frontend=NAME` picks a file of the env/frontend group (composed as `frontend`)
    return out + [
        f"{FRONTEND_GROUP}={o.split('=', 1)[1]}" if o.startswith("frontend=") else o
        for o in args.overrides
    ]


#: The defaults-list entry of conf/localize.yaml that picks the front-end file: the group
#: env/frontend (the node ``train`` composes as env.frontend), composed as ``frontend``.
FRONTEND_GROUP = "env/frontend@frontend"


def cmd_localize(args: argparse.Namespace) -> int:
    """Simulate and localize laps; write the per-scan CSV, trajectories, metrics and plots as
    one set (see :class:`OutputSet`)."""
    from adaptive_slam.apps.race_laps import run_laps
    from adaptive_slam.apps.race_report import (
        lap_metrics,
        write_metrics,
        write_plots,
        write_rows_csv,
        write_trajectories,
    )
    from adaptive_slam.atomic import OutputSet
    from adaptive_slam.config_build import build_dataclass
    from adaptive_slam.lidar.localize_config import LocalizeCommandConfig
    from adaptive_slam.lidar.race_scenario import RaceScenario

    record = _check_view_flags(args)
    cfg = build_dataclass(LocalizeCommandConfig, _compose("localize", _localize_overrides(args)))
    # the output location is proven before any work
    with OutputSet(cfg.out) as outputs, _race_view(args.view, record) as view:
        cache = Path(cfg.map_cache) if cfg.map_cache else None
        scenario = RaceScenario(cfg.scenario, map_cache=cache)
        rows, records, drive, est = run_laps(
            scenario,
            cfg.frontend,
            laps=cfg.laps,
            seed=cfg.seed,
            stop_lap_on_failure=cfg.stop_lap_on_failure,
            max_scans=cfg.max_scans,
            progress=cfg.progress and sys.stderr.isatty(),
            on_scan=view,
        )
        if not rows:
            raise AdaptiveSlamError(f"localize {scenario.track.name}: no scan was localized")
        metrics = lap_metrics(rows, records)
        metrics.update(
            track=scenario.track.name,
            params=args.params or _localize_frontend(),
            seed=cfg.seed,
            frontend=cfg.frontend.params,
        )
        with outputs.writing() as staging:
            write_rows_csv(staging / "scans.csv", rows)
            write_trajectories(staging, drive.times, est)
            write_plots(staging, rows, scenario.track.centre)
            write_metrics(staging, metrics)
        outputs.commit()
        recorded = view.commit() if view is not None else None
    keys = (
        "track",
        "laps",
        "failed_laps",
        "n_scans",
        "max_position_error_m",
        "mean_position_error_m",
        "icp_time_ms_mean",
        "icp_time_ms_p95",
        "compute_cost_mean",
    )
    print(json.dumps({k: metrics[k] for k in keys}, indent=2))
    out = outputs.out
    print(f"wrote {out}/{{scans.csv,trajectory.tum,trajectory.kitti,metrics.json,*.png}}")
    if recorded is not None:
        print(f"wrote {recorded} (open it with: rerun {recorded})")
    return 0


def _check_view_flags(args: argparse.Namespace) -> Path | None:
    """``localize --view`` / ``--record``, checked before any work: the path to record to."""
    if not (args.view or args.record):
        return None
    from adaptive_slam.apps.race_view import check_flags

    return check_flags(args.view, args.record)


def _race_view(view: bool, record: Path | None) -> Any:
    """The rerun view of a ``localize`` run as a context (a null context without one)."""
    import contextlib

    if not (view or record):
        return contextlib.nullcontext()
    from adaptive_slam.apps.race_view import RaceView  # imports rerun: only when asked for

    return RaceView(view=view, record=record)


def cmd_train(argv: list[str]) -> int:
    """Run the Hydra app of ``adaptive-slam train`` with ``argv`` as its command line: a config
    error of a single run is one line and exit 2 before Hydra starts (``precheck``), a run error
    exit 2, a run stopped by SIGINT / SIGTERM 130 / 143 (after its final checkpoint)."""
    saved = sys.argv
    try:
        from adaptive_slam.trainers.hydra_app import precheck, train_main

        error = precheck(argv)
        if error is not None:
            print(f"adaptive-slam train: error: {error}", file=sys.stderr)
            return 2
        sys.argv = ["adaptive-slam train", *argv]
        train_main()
    except SystemExit as exc:  # the app exits 2 on a run error, 130 / 143 on a signal
        return exc.code if isinstance(exc.code, int) else 1
    except KeyboardInterrupt:  # before the loop set its handlers (imports, the env), or twice
        print("adaptive-slam train: interrupted; no final checkpoint written", file=sys.stderr)
        return 130
    finally:
        sys.argv = saved
    return 0


def cmd_summarize(args: argparse.Namespace) -> int:
    """Write DIR/summary.csv (or --out) from a multirun directory and print the table."""
    from adaptive_slam.atomic import prepare_output_dir
    from adaptive_slam.errors import OutputError
    from adaptive_slam.trainers.summarize import format_table, summarize, write_rows

    target = Path(args.out) if args.out else Path(args.dir) / "summary.csv"
    if target.is_dir():
        raise OutputError(f"output {target}: is a directory; --out takes the CSV file's path")
    if args.out or target.parent.is_dir():
        prepare_output_dir(target.parent)  # proven writable before the jobs are read
    rows = summarize(args.dir)
    path = write_rows(rows, target)
    print(format_table(rows))
    print(f"wrote {path} ({len(rows)} jobs)")
    return 0


#: The attribute of an argparse action that names the config key holding its default.
_CONFIG_DEFAULT = "config_default"


def _from_config(
    action: argparse.Action, config: str, key: str, show: dict[Any, str] | None = None
) -> None:
    """Mark ``action`` as a shortcut for ``key`` of ``conf/<config>.yaml``: its ``--help`` shows
    that key's value in the composed config (``show`` maps a value to words, e.g. null)."""
    setattr(action, _CONFIG_DEFAULT, (config, key, show or {}))


_composed: dict[str, dict[str, Any] | None] = {}


def _config_value(config: str, key: str, show: dict[Any, str]) -> str:
    """The value of ``key`` in the composed ``conf/<config>.yaml``, as ``--help`` shows it."""
    if config not in _composed:  # composed only when a help text is formatted
        try:
            _composed[config] = _compose(config, [])
        except AdaptiveSlamError:
            _composed[config] = None
    node: Any = _composed[config]
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return f"see conf/{config}.yaml"
        node = node[part]
    if not isinstance(node, dict | list) and node in show:
        return show[node]
    if isinstance(node, bool):
        return "on" if node else "off"
    return "none" if node is None else str(node)


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help texts with their defaults: a flag that stands for a config key shows the composed
    config's value, any other flag its argparse default (none for flags without one); the
    description and the epilog (the examples) keep their line breaks."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.help is argparse.SUPPRESS or "default" in text:
            return text
        source = getattr(action, _CONFIG_DEFAULT, None)
        if source is not None:
            value = _config_value(*source).replace("%", "%%")
            return f"{text} (default: {value})"
        default = action.default
        if action.option_strings and not (
            default is None or default is False or default is argparse.SUPPRESS
        ):
            return f"{text} (default: %(default)s)"
        return text


def _examples(*lines: str) -> str:
    return "Examples:\n" + "\n".join(f"  {line}" for line in lines)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``adaptive-slam`` command."""
    from adaptive_slam import __version__
    from adaptive_slam.conf_files import group_options

    parser = argparse.ArgumentParser(
        prog="adaptive-slam",
        description=textwrap.fill(
            "Learned controllers that tune LiDAR SLAM pipelines while they run: 2D ICP SLAM, a "
            "race-track LiDAR localizer, and their training (TorchRL + Hydra).",
            79,
        ),
        epilog=_examples(
            "adaptive-slam slam2d --log sim:hallway --out outputs/hallway",
            "adaptive-slam train experiment=racing_sac debug=smoke",
        )
        + "\n\nadaptive-slam COMMAND --help shows a command's flags and their defaults.",
        formatter_class=_HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"adaptive-slam {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, summary: str, description: str, *examples: str) -> Any:
        return sub.add_parser(
            name,
            help=summary,
            description=textwrap.fill(description, 79),
            epilog=_examples(*examples),
            formatter_class=_HelpFormatter,
        )

    p = command(
        "slam2d",
        "2D ICP SLAM on a laser log",
        "2D ICP SLAM on a laser log: trajectory, map, metrics and plots written to --out as one "
        "set. Each flag is a shortcut for a key of conf/slam2d.yaml; any further key=value "
        "argument overrides that config.",
        "adaptive-slam slam2d --log sim:hallway --out outputs/hallway",
        "adaptive-slam slam2d --log intel.gfs.log --relations intel.relations --out outputs/intel "
        "slam.map_filter.d_min_m=0.05",
    )
    cfg = "slam2d"
    _from_config(
        p.add_argument(
            "--log",
            help="CARMEN log (.log/.gz), RPLIDAR CSV or folder, ROS 2 bag (folder, .mcap or "
            ".db3), or sim:hallway / sim:room (simulated)",
        ),
        cfg,
        "log",
    )
    _from_config(p.add_argument("--out", help="output directory"), cfg, "out")
    _from_config(
        p.add_argument(
            "--reference",
            help="reference trajectory: a TUM/KITTI file, a log with "
            "pose fields, or 'log' (the input's own pose fields)",
        ),
        cfg,
        "reference",
    )
    _from_config(
        p.add_argument("--relations", help="Freiburg .relations file (relative-pose errors)"),
        cfg,
        "relations",
    )
    _from_config(
        p.add_argument(
            "--variant",
            choices=["svd", "gn_p2p", "gn_p2pl"],
            help="ICP variant: SVD point-to-point, Gauss-Newton point-to-point or point-to-line",
        ),
        cfg,
        "slam.tracking.variant",
    )
    _from_config(
        p.add_argument(
            "--mode",
            choices=["scan2scan", "scan2map"],
            help="match each scan against the previous scan or the local map",
        ),
        cfg,
        "slam.tracking.mode",
    )
    _from_config(
        p.add_argument(
            "--loop-closure",
            dest="loop_closure",
            action="store_true",
            default=None,
            help="attempt loop closures",
        ),
        cfg,
        "slam.loop_closure.enabled",
        {None: "on in scan2map, off in scan2scan"},
    )
    _from_config(
        p.add_argument(
            "--no-loop-closure",
            dest="loop_closure",
            action="store_false",
            help="never attempt loop closures",
        ),
        cfg,
        "slam.loop_closure.enabled",
        {None: "on in scan2map, off in scan2scan"},
    )
    odometry_default = {None: "on when the log carries odometry"}
    _from_config(
        p.add_argument(
            "--use-odometry",
            dest="use_odometry",
            action="store_true",
            default=None,
            help="the log's odometry as the initial guess of each match, and (with "
            "slam.pose_graph.wheel_factors) as edges between keyframes",
        ),
        cfg,
        "slam.tracking.use_odometry",
        odometry_default,
    )
    _from_config(
        p.add_argument(
            "--no-odometry",
            dest="use_odometry",
            action="store_false",
            help="LiDAR only: ignore the log's odometry",
        ),
        cfg,
        "slam.tracking.use_odometry",
        odometry_default,
    )
    _from_config(
        p.add_argument(
            "--max-range", type=float, metavar="M", help="drop ranges at or beyond M metres"
        ),
        cfg,
        "slam.scan_filter.max_range_m",
        {None: "the sensor's max range"},
    )
    _from_config(
        p.add_argument("--view", action="store_true", help="a live matplotlib window"),
        cfg,
        "view",
    )
    _from_config(
        p.add_argument(
            "--snapshot-every",
            type=int,
            metavar="N",
            help="a headless PNG snapshot every N scans under OUT/snapshots",
        ),
        cfg,
        "snapshot_every",
        {0: "0, none"},
    )
    _from_config(
        p.add_argument(
            "--lenient",
            action="store_true",
            help="skip and count malformed log lines instead of stopping",
        ),
        cfg,
        "lenient",
    )
    _from_config(
        p.add_argument(
            "--localize-on",
            metavar="DIR",
            help="track the log on the map of an earlier slam2d --out DIR (no map update, no "
            "keyframes; start pose: localization.initial_*)",
        ),
        cfg,
        "localization.map",
        {None: "none, map as usual"},
    )
    _from_config(
        p.add_argument(
            "--scan-topic", metavar="TOPIC", help="a ROS 2 bag's sensor_msgs/msg/LaserScan topic"
        ),
        cfg,
        "scan_topic",
    )
    _from_config(
        p.add_argument(
            "--odom-topic",
            metavar="TOPIC",
            help="a ROS 2 bag's nav_msgs/msg/Odometry topic ('' for none)",
        ),
        cfg,
        "odom_topic",
        {"": "none"},
    )
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar (default: one while stderr is a terminal)",
    )
    p.add_argument(
        "overrides",
        nargs="*",
        metavar="key=value",
        help="overrides of conf/slam2d.yaml, e.g. slam.map_filter.d_min_m=0.05",
    )
    p.set_defaults(func=cmd_slam2d)

    a = command(
        "icp-ab",
        "the AGV paper's A/B scan-matching experiment",
        "The AGV paper's A/B scan-matching experiment (Table 2) on the simulated room: the "
        "per-variant table, printed and optionally written as ab_results.json.",
        "adaptive-slam icp-ab",
        "adaptive-slam icp-ab --seed 1 --repeats 50 --out outputs/ab",
    )
    a.add_argument("--seed", type=int, default=0, help="seed of the simulated scan pair")
    a.add_argument("--repeats", type=int, default=20, help="timing repetitions per variant")
    a.add_argument("--out", help="directory for ab_results.json (default: print only)")
    a.set_defaults(func=cmd_icp_ab)

    frontends = group_options("env/frontend")
    loc = command(
        "localize",
        "simulate and localize laps on a race track",
        "Simulate laps on a race track and localize them against its prior map with a static "
        "front-end configuration: per-scan CSV, trajectories, metrics and plots written to --out "
        "as one set. Each flag is a shortcut for a key of conf/localize.yaml; any further "
        "key=value argument overrides that config.",
        "adaptive-slam localize --track IMS --laps 1 --out outputs/ims",
        "adaptive-slam localize --params conservative --laps 5 --out outputs/ims5 "
        "frontend.params.voxel_size_m=2",
    )
    cfg = "localize"
    _from_config(
        loc.add_argument(
            "--track",
            help="a track name (the shared tracks folder, or the embedded IMS) or a track CSV",
        ),
        cfg,
        "scenario.track",
    )
    _from_config(loc.add_argument("--laps", type=int, help="laps to drive"), cfg, "laps")
    _from_config(
        loc.add_argument(
            "--seed", type=int, help="seed of the drive, the scan noise and the per-lap world"
        ),
        cfg,
        "seed",
    )
    loc.add_argument(
        "--params",
        choices=frontends or None,  # the files of conf/env/frontend/
        help="static front-end configuration: a file of conf/env/frontend/ (default: "
        f"{_localize_frontend()})",
    )
    _from_config(loc.add_argument("--out", help="output directory"), cfg, "out")
    loc.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar (default: one while stderr is a terminal)",
    )
    loc.add_argument(
        "--view",
        action="store_true",
        help="a live 3D view in the rerun viewer (spawned, or the one listening): the scan by "
        "feature class, the submap, the normals behind c, c and the parameters over time, the "
        "estimated and true trajectory",
    )
    loc.add_argument(
        "--record",
        metavar="FILE.rrd",
        help="save that view as a rerun recording, written with the other outputs (open it "
        "later with: rerun FILE.rrd)",
    )
    loc.add_argument(
        "overrides",
        nargs="*",
        metavar="key=value",
        help="overrides of conf/localize.yaml, e.g. frontend.params.voxel_size_m=2",
    )
    loc.set_defaults(func=cmd_localize)

    sd = command(
        "simulate-drive",
        "a simulated urban LiDAR-inertial drive along a KITTI trajectory",
        "Simulate a LiDAR-inertial drive through a seeded urban world (buildings, parked cars, "
        "trees, poles, walls, open stretches) along a KITTI ground-truth trajectory: a 64-beam "
        "LiDAR at 10 Hz with motion distortion and a 100 Hz IMU with noise and bias random walk, "
        "written to --out as a KITTI-style folder (velodyne/, times.txt, poses.txt in the LiDAR "
        "frame, imu.csv with the true biases, drive.json).",
        "adaptive-slam simulate-drive --poses ../shared/data/kitti-poses/04.txt "
        "--out outputs/drives/04",
        "adaptive-slam simulate-drive --poses ../shared/data/kitti-poses/00.txt --frames 500 "
        "--seed 1 --out outputs/drives/00",
    )
    sd.add_argument(
        "--poses", required=True, help="KITTI poses (12 columns, or 13 with a leading time)"
    )
    sd.add_argument("--out", required=True, help="output folder (replaced as a whole)")
    length = sd.add_mutually_exclusive_group()
    length.add_argument("--frames", type=int, metavar="N", help="simulate the first N sweeps")
    length.add_argument(
        "--max-seconds", type=float, metavar="S", help="simulate the first S seconds"
    )
    sd.add_argument("--seed", type=int, default=0, help="seed of the world, LiDAR and IMU noise")
    sd.add_argument(
        "--calib",
        help="KITTI calib.txt whose Tr: (velodyne -> camera 0) converts the poses "
        "(default: the sequence 00-02 Tr)",
    )
    sd.set_defaults(func=cmd_simulate_drive)

    lio = command(
        "lio",
        "LiDAR-inertial SLAM (GTSAM iSAM2 keyframe graph) on a drive folder",
        "The LIO-SAM-like LiDAR-inertial SLAM on a sequence folder (a simulate-drive output, a "
        "KITTI-style folder with imu.csv, or a KITTI raw drive): IMU-de-skewed LOAM-style "
        "features registered to a local map, keyframes in a GTSAM iSAM2 graph with odometry "
        "and loop-closure factors, the IMU factors in a second iSAM2 graph over every sweep "
        "anchored on the LiDAR poses (LIO-SAM's design; --imu-graph joint: one graph). Writes "
        "trajectory.tum, trajectory.kitti, groundtruth.tum (with a reference or the folder's "
        "own ground truth), map.ply, keyframes.csv, decisions.csv and metrics.json to --out "
        "as one set.",
        "adaptive-slam lio --data outputs/drives/04 --out outputs/lio04",
        "adaptive-slam lio --data outputs/drives/04 --no-imu --frames 100 --out outputs/lo04",
    )
    lio.add_argument("--data", required=True, help="the sequence folder")
    lio.add_argument(
        "--reference",
        help="reference poses: TUM (8 columns) or KITTI (12 columns, one per sweep; 13 with a "
        "leading time); default: the folder's own ground truth, if any",
    )
    lio.add_argument(
        "--no-imu",
        action="store_true",
        help="LiDAR-only odometry with the same front-end (constant-velocity prediction, no IMU "
        "factors, no loops)",
    )
    lio.add_argument(
        "--imu-graph",
        choices=("separate", "joint"),
        default="separate",
        help="separate (default): LIO-SAM's IMU graph apart from the keyframe graph; joint: the "
        "IMU factors between the keyframes of one graph (the first design, BENCHMARKS §12)",
    )
    lio.add_argument(
        "--features",
        choices=("points", "loam"),
        default="points",
        help="points (default): every point of the sweep, voxelised; loam: only its LOAM-style "
        "edge and planar features, as LIO-SAM",
    )
    lio.add_argument(
        "--controller",
        metavar="CKPT",
        help="the multitask controller of a checkpoint directory (adaptive-slam train "
        "experiment=multitask_lio: <run dir>/checkpoints/last) takes the keyframe, loop and "
        "IMU-bias decisions by the paper's deployment rules; default: the heuristic back-end",
    )
    lio.add_argument(
        "--heads",
        choices=("none", "imu", "imu_kf", "full"),
        default="full",
        help="with --controller: which heads act (the ablation rows: none, + IMU, + IMU + "
        "keyframe, full)",
    )
    lio.add_argument(
        "--loop-threshold",
        type=float,
        metavar="TAU",
        help="with --controller: the loop trigger threshold tau (default: the checkpoint's)",
    )
    lio.add_argument(
        "--calibrate-loop-threshold",
        action="store_true",
        help="with --controller: verify every loop candidate's best stream and write the "
        "calibrated tau (best F1 of u >= tau against the verification) to metrics.json's "
        "controller.calibration; run on the tuning sequence, then deploy with --loop-threshold",
    )
    lio.add_argument("--frames", type=int, metavar="N", help="process the first N sweeps only")
    lio.add_argument("--out", required=True, help="output directory")
    lio.set_defaults(func=cmd_lio)

    # `train` is dispatched to Hydra before argparse (see main); listed here for the overview only
    sub.add_parser(
        "train",
        add_help=False,
        help="train or run a baseline: Hydra overrides, e.g. env=race controller=sac; -m sweeps "
        "(adaptive-slam train --help: the groups and options)",
    )
    sm = command(
        "summarize",
        "collect a multirun directory into one table",
        "Collect the jobs of a multirun directory into one table: summary.csv, and printed.",
        "adaptive-slam summarize outputs/multirun/2026-12-13/21-00-58",
        "adaptive-slam summarize outputs/multirun/2026-12-13/21-00-58 --out sweep.csv",
    )
    sm.add_argument("dir", help="a Hydra multirun directory (or any folder of job directories)")
    sm.add_argument("--out", help="CSV path (default: DIR/summary.csv)")
    sm.set_defaults(func=cmd_summarize)
    return parser


def _localize_frontend() -> str:
    """The front-end file that ``conf/localize.yaml``'s defaults list picks."""
    from importlib import resources

    import yaml

    try:
        text = resources.files("adaptive_slam.conf").joinpath("localize.yaml").read_text()
        for entry in yaml.safe_load(text).get("defaults", []):
            if isinstance(entry, dict) and FRONTEND_GROUP in entry:
                return str(entry[FRONTEND_GROUP])
    except (OSError, yaml.YAMLError, AttributeError):
        pass
    return "see conf/localize.yaml"


def main(argv: list[str] | None = None) -> int:
    """Entry point: parse, run, and turn the project's errors into a message and exit code 2."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "train":
        return cmd_train(argv[1:])  # Hydra parses its own command line (-m, --cfg, key=value)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except AdaptiveSlamError as exc:  # every user-caused failure: one line naming the thing
        print(f"adaptive-slam: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"adaptive-slam: {args.command} interrupted; nothing written", file=sys.stderr)
        return 130


def _one_line(message: str) -> str:
    """``message`` on one line (a Hydra or YAML message can span several)."""
    return " ".join(part.strip() for part in message.splitlines() if part.strip())


if __name__ == "__main__":
    sys.exit(main())
