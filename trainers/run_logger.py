"""Per-run CSV / JSON / PNG output of a training or baseline run: steps, episodes, updates, summary.

A :class:`RunLogger` owns one run directory and writes ``steps.csv`` (one row per environment
step: whatever the caller passes, typically the step counters plus the environment's
``last_info`` flattened), ``episodes.csv`` (one row per lap / episode, aggregated from its steps),
``updates.csv`` (losses and optimiser statistics), ``summary.json`` and, with ``plots``, PNG figures
of the parameters, reward terms, position error and compute along the run. Rows are kept in memory
and every CSV is rewritten atomically at each episode end, every ``flush_every`` steps and at
:meth:`RunLogger.close`; a run is at most some ten thousand steps, so this costs little and lets a
key that first appears late (a loop closure statistic, say) still get its own column, with no
half-written file after a crash.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.progress import Progress

from adaptive_slam.atomic import atomic_open, atomic_path, write_json
from adaptive_slam.config_build import POSITIVE, at_least, domains

__all__ = ["RunLogger", "env_last_info", "flatten_row", "progress", "step_row"]

Scalar = float | int | str

#: Candidate columns, in order of preference, of the quantities the episode rows and the summary
#: aggregate (ParamAdaptEnv nests its pipeline stats under "stats"; KeyframeGateEnv's info is flat).
ICP_MS_KEYS = ("stats.icp_time_ms", "icp_time_ms", "stats.time_ms", "time_ms")
COMPUTE_KEYS = ("stats.compute_cost", "compute_cost")
REWARD_KEY = "reward"
ERROR_KEY = "position_error_m"
DISTANCE_KEY = "distance_m"


def _scalar(value: Any) -> Scalar:
    if isinstance(value, bool | np.bool_):
        return int(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value)
    if value is None:
        return math.nan
    return str(value)


def flatten_row(row: Mapping[str, Any], prefix: str = "") -> dict[str, Scalar]:
    """Flatten a nested record into scalar columns.

    Nested mappings become ``"outer.inner"``; arrays, tensors and numeric sequences become
    ``key_0 .. key_{n-1}`` (flattened in C order); sequences of strings are joined with ``";"``;
    bools become 0 / 1 and ``None`` NaN. Anything else is written as its ``str``.
    """
    out: dict[str, Scalar] = {}
    for key, value in row.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten_row(value, prefix=f"{name}."))
        elif isinstance(value, torch.Tensor | np.ndarray):
            arr = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else value
            flat = np.asarray(arr).reshape(-1)
            if flat.size == 1 and np.ndim(arr) == 0:
                out[name] = _scalar(flat[0].item())
            else:
                out.update({f"{name}_{i}": _scalar(v.item()) for i, v in enumerate(flat)})
        elif isinstance(value, list | tuple):
            if all(isinstance(v, str) for v in value):
                out[name] = ";".join(value)
            else:
                flat = np.asarray(value, dtype=float).reshape(-1)
                out.update({f"{name}_{i}": float(v) for i, v in enumerate(flat)})
        else:
            out[name] = _scalar(value)
    return out


def _position(gt: Any) -> np.ndarray | None:
    """The translation of a ground-truth pose: SE(2) [x, y, θ] or 3×3, SE(3) 4×4 or a 6-vector."""
    if gt is None:
        return None
    p = np.asarray(gt, dtype=float)
    if p.shape == (3,):
        return p[:2]
    if p.shape == (6,):
        return p[:3]
    if p.shape in ((3, 3), (4, 4)):
        d = p.shape[0] - 1
        return p[:d, d]
    return None


def _finite(values: Iterable[Any]) -> list[float]:
    out = []
    for v in values:
        if isinstance(v, int | float) and math.isfinite(float(v)):
            out.append(float(v))
    return out


def _mean(values: Iterable[Any]) -> float:
    vals = _finite(values)
    return float(np.mean(vals)) if vals else math.nan


def _first_key(rows: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> str | None:
    for key in keys:
        if any(key in r for r in rows):
            return key
    return None


def _json_safe(value: Any) -> Any:
    # json.dump writes NaN / Infinity, which strict JSON readers reject: use null instead
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    return value


def env_last_info(env: Any) -> dict[str, Any]:
    """The ``last_info`` dict of an env or of the base env under a ``TransformedEnv`` (empty when
    it has none): the per-step record the project's envs keep for loggers (ground truth
    included, which is why it never goes through the tensordict a controller reads)."""
    for candidate in (env, getattr(env, "base_env", None)):
        info = getattr(candidate, "last_info", None) if candidate is not None else None
        if isinstance(info, Mapping):
            return dict(info)
    return {}


def step_row(info: Mapping[str, Any], **counters: Any) -> dict[str, Any]:
    """One ``steps.csv`` row: the env's info with the trainer's ``counters`` (global ``step``,
    ``episode``, ``reward``, ``action``...) on top. The info's own ``step`` (the step within the
    episode) is kept as ``env_step`` rather than overwritten silently."""
    info = dict(info)
    if "step" in info and "step" in counters:
        info["env_step"] = info.pop("step")
    # counters first: they are the columns a reader looks for, and they win over the info's keys
    row = dict(counters)
    row.update({k: v for k, v in info.items() if k not in counters})
    return row


def progress(total: int, description: str = "steps") -> Progress | None:
    """A rich ``Progress`` with one task of ``total`` (``progress.tasks[0]``), or ``None`` when
    stderr is not a terminal (logs, CI), where a progress bar would only add noise.

    Use as ``with bar:`` and ``bar.advance(bar.tasks[0].id)`` when not ``None``.
    """
    if not sys.stderr.isatty():
        return None
    bar = Progress(transient=True)
    bar.add_task(description, total=total)
    return bar


@domains(fail_threshold_m=POSITIVE, flush_every=at_least(1))
class RunLogger:
    """One run's ``steps.csv``, ``episodes.csv``, ``updates.csv``, ``summary.json`` and plots.

    :meth:`log_step` takes one row per environment step (nested dicts / arrays allowed, see
    :func:`flatten_row`); when it carries a raw ``gt_pose`` and no ``distance_m``, the distance
    travelled along the ground truth since the episode's first logged step is added (for plots
    against the track position). :meth:`log_episode` closes the current episode: its row holds
    ``return`` (sum of ``reward``), ``n_steps``, ``failed`` (the position error exceeded
    ``fail_threshold_m`` at some step, the racing paper's 3 m criterion), the step and distance of
    the first failure, the maximum and final position error, ``mean_compute_cost`` and
    ``mean_icp_ms``, plus the caller's entries (which win). :meth:`close` logs a trailing partial
    episode (``complete`` = 0), writes ``summary.json`` and the plots. Not thread-safe: call it
    from the thread that steps the environment.
    """

    def __init__(
        self,
        run_dir: Path,
        plots: bool = True,
        *,
        fail_threshold_m: float = 3.0,
        flush_every: int = 1000,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.plots = plots
        self.fail_threshold_m = float(fail_threshold_m)
        self.flush_every = max(int(flush_every), 1)
        self.steps: list[dict[str, Scalar]] = []
        self.episodes: list[dict[str, Scalar]] = []
        self.updates: list[dict[str, Scalar]] = []
        self._episode_start = 0  # index in self.steps of the current episode's first row
        self._distance = 0.0
        self._last_position: np.ndarray | None = None
        self._t0 = time.perf_counter()
        self._plotted_rows = -1
        self.summary: dict[str, Any] = {}

    # --- paths -----------------------------------------------------------------------------------
    @property
    def steps_path(self) -> Path:
        """``run_dir / "steps.csv"``."""
        return self.run_dir / "steps.csv"

    @property
    def episodes_path(self) -> Path:
        """``run_dir / "episodes.csv"``."""
        return self.run_dir / "episodes.csv"

    @property
    def updates_path(self) -> Path:
        """``run_dir / "updates.csv"``."""
        return self.run_dir / "updates.csv"

    @property
    def summary_path(self) -> Path:
        """``run_dir / "summary.json"``."""
        return self.run_dir / "summary.json"

    # --- logging ---------------------------------------------------------------------------------
    def log_step(self, row: Mapping[str, Any]) -> None:
        """Record one environment step (see the class docstring)."""
        raw = dict(row)
        if DISTANCE_KEY not in raw:
            pos = _position(raw.get("gt_pose"))
            if pos is not None:
                if self._last_position is not None and self._last_position.shape == pos.shape:
                    self._distance += float(np.linalg.norm(pos - self._last_position))
                self._last_position = pos
                raw[DISTANCE_KEY] = self._distance
        self.steps.append(flatten_row(raw))
        if len(self.steps) % self.flush_every == 0:
            self.flush()

    def log_episode(self, row: Mapping[str, Any] | None = None) -> dict[str, Scalar]:
        """Close the current episode, append its aggregated row (returned) and flush the CSVs."""
        rows = self.steps[self._episode_start :]
        out: dict[str, Scalar] = {"episode": len(self.episodes), "complete": 1}
        out.update(self._episode_aggregates(rows))
        out.update(flatten_row(dict(row or {})))
        self.episodes.append(out)
        self._episode_start = len(self.steps)
        self._distance = 0.0
        self._last_position = None
        self.flush()
        return out

    def log_update(self, row: Mapping[str, Any]) -> None:
        """Record one optimisation report (losses, alpha, entropy, grad steps, learning rate...)."""
        self.updates.append(flatten_row(dict(row)))

    def _episode_aggregates(self, rows: Sequence[Mapping[str, Scalar]]) -> dict[str, Scalar]:
        agg: dict[str, Scalar] = {"n_steps": len(rows)}
        agg["return"] = float(sum(_finite(r.get(REWARD_KEY) for r in rows)))
        errors = [r.get(ERROR_KEY, math.nan) for r in rows]
        finite_err = _finite(errors)
        failed_at = next(
            (
                i
                for i, e in enumerate(errors)
                if isinstance(e, int | float) and e > self.fail_threshold_m
            ),
            None,
        )
        agg["failed"] = int(failed_at is not None)
        agg["max_position_error_m"] = max(finite_err) if finite_err else math.nan
        agg["final_position_error_m"] = finite_err[-1] if finite_err else math.nan
        agg["mean_position_error_m"] = _mean(finite_err)
        agg["first_failure_step"] = (
            _scalar(rows[failed_at].get("step", failed_at)) if failed_at is not None else math.nan
        )
        if any(DISTANCE_KEY in r for r in rows):
            dist = _finite(r.get(DISTANCE_KEY) for r in rows)
            agg["distance_m"] = max(dist) if dist else math.nan
            agg["first_failure_distance_m"] = (
                _scalar(rows[failed_at].get(DISTANCE_KEY)) if failed_at is not None else math.nan
            )
        compute = _first_key(rows, COMPUTE_KEYS)
        icp = _first_key(rows, ICP_MS_KEYS)
        agg["mean_compute_cost"] = _mean(r.get(compute) for r in rows) if compute else math.nan
        agg["mean_icp_ms"] = _mean(r.get(icp) for r in rows) if icp else math.nan
        return agg

    # --- resume ----------------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """What a checkpoint keeps to continue the current episode's rows (:meth:`resume`)."""
        return {
            "distance": self._distance,
            "last_position": None if self._last_position is None else self._last_position.tolist(),
        }

    def resume(self, step: int, episode_steps: int, state: Mapping[str, Any] | None = None) -> int:
        """Continue the run dir's existing CSVs from a checkpoint taken at ``step`` (a resume into
        the same run dir): their rows up to ``step`` are read back and new rows follow them, so
        the files keep the whole history; the trailing partial episode row (``complete`` = 0) is
        dropped, as the resumed run continues that episode (``episode_steps`` steps into it) and
        logs it whole. Rows past ``step`` (a resume from an older checkpoint) are not continued:
        the previous files are first copied to ``<name>.before_resume_<step>.csv`` beside them.
        ``state`` is :meth:`state` at the checkpoint. Returns the number of step rows read."""
        old = {p: _read_csv(p) for p in (self.steps_path, self.episodes_path, self.updates_path)}
        steps = [r for r in old[self.steps_path] if _row_step(r, "step") <= step]
        updates = [r for r in old[self.updates_path] if _row_step(r, "step") <= step]
        episodes = [
            r
            for r in old[self.episodes_path]
            if r.get("complete") != 0 and _row_step(r, "end_step") <= step
        ]
        stale = (
            len(steps) < len(old[self.steps_path])
            or len(updates) < len(old[self.updates_path])
            or any(
                _row_step(r, "end_step") > step and r.get("complete") != 0
                for r in old[self.episodes_path]
            )
        )
        if stale:
            for path, rows in old.items():
                if rows:
                    _write_csv(path.with_name(f"{path.stem}.before_resume_{step}.csv"), rows)
        self.steps = steps + self.steps
        self.updates = updates + self.updates
        self.episodes = episodes + self.episodes
        self._episode_start = max(len(steps) - int(episode_steps), 0)
        if state is not None:
            self._distance = float(state.get("distance", 0.0))
            last = state.get("last_position")
            self._last_position = None if last is None else np.asarray(last, dtype=float)
        self.flush()
        return len(steps)

    # --- output ----------------------------------------------------------------------------------
    def flush(self) -> None:
        """Rewrite the three CSVs atomically from the rows held in memory."""
        _write_csv(self.steps_path, self.steps)
        _write_csv(self.episodes_path, self.episodes)
        _write_csv(self.updates_path, self.updates)

    def close(self, summary_extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Log a trailing partial episode, flush, write ``summary.json`` and the plots; returns the
        summary. Entries of ``summary_extra`` are added to (and override) the computed totals.
        Calling it again rewrites the summary with the new extras."""
        if self._episode_start < len(self.steps):
            self.log_episode({"complete": 0})
        self.flush()
        compute = _first_key(self.steps, COMPUTE_KEYS)
        icp = _first_key(self.steps, ICP_MS_KEYS)
        last_update = self.updates[-1] if self.updates else {}
        grad_steps = last_update.get("grad_steps", 0)
        summary: dict[str, Any] = {
            "steps": len(self.steps),
            "episodes": len(self.episodes),
            "complete_episodes": sum(int(e.get("complete", 1)) for e in self.episodes),
            "failed_episodes": sum(int(e.get("failed", 0)) for e in self.episodes),
            "fail_threshold_m": self.fail_threshold_m,
            "mean_reward": _mean(r.get(REWARD_KEY) for r in self.steps),
            "mean_compute_cost": _mean(r.get(compute) for r in self.steps) if compute else None,
            "mean_icp_ms": _mean(r.get(icp) for r in self.steps) if icp else None,
            "mean_position_error_m": _mean(r.get(ERROR_KEY) for r in self.steps),
            "grad_steps": grad_steps,
            "grad_steps_per_s": last_update.get("grad_steps_per_s", math.nan),
            "n_update_rows": len(self.updates),
            "wall_time_s": time.perf_counter() - self._t0,
        }
        summary.update(dict(summary_extra or {}))
        self.summary = _json_safe(summary)
        write_json(self.summary_path, self.summary)
        if self.plots and self._plotted_rows != len(self.steps):
            # a second close (the caller adding labels) need not redraw unchanged figures
            self.write_plots()
            self._plotted_rows = len(self.steps)
        return self.summary

    def write_plots(self) -> list[Path]:
        """Write the PNG figures that the logged columns allow; returns their paths."""
        if not self.steps:
            return []
        written: list[Path] = []
        columns = _columns(self.steps)
        use_distance = DISTANCE_KEY in columns
        xlabel = "distance along ground truth [m]" if use_distance else "step"
        params = [c for c in columns if c.startswith("params.")]
        if params:
            written.append(self._plot("params.png", params, use_distance, xlabel, "parameter"))
        rewards = [c for c in columns if c.startswith("reward_terms.") and "t_icp_ms" not in c]
        rewards += [c for c in ("reward", "reward_keyframe", "reward_loop") if c in columns]
        if rewards:
            written.append(
                self._plot("rewards.png", rewards, use_distance, xlabel, "reward", overlay=True)
            )
        if ERROR_KEY in columns:
            written.append(
                self._plot(
                    "position_error.png",
                    [ERROR_KEY],
                    use_distance,
                    xlabel,
                    "position error [m]",
                    threshold=self.fail_threshold_m,
                )
            )
        compute = [c for c in (*COMPUTE_KEYS, *ICP_MS_KEYS) if c in columns]
        if compute:
            written.append(self._plot("compute.png", compute, False, "step", "per scan"))
        return written

    def _plot(
        self,
        name: str,
        keys: Sequence[str],
        use_distance: bool,
        xlabel: str,
        ylabel: str,
        *,
        overlay: bool = False,
        threshold: float | None = None,
    ) -> Path:
        # The object-oriented Agg API: no pyplot global state and no backend switch for the
        # caller's process (a test or a notebook may have its own).
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        n_axes = 1 if overlay else len(keys)
        fig = Figure(figsize=(9, 2.2 * n_axes + 0.8))
        FigureCanvasAgg(fig)
        axes = fig.subplots(n_axes, 1, sharex=True, squeeze=False)[:, 0]
        episodes = _episode_slices(self.steps, self.episodes)
        for i, key in enumerate(keys):
            ax = axes[0 if overlay else i]
            for e, (lo, hi) in enumerate(episodes):
                rows = self.steps[lo:hi]
                x = [
                    float(r.get(DISTANCE_KEY, math.nan)) if use_distance else lo + j
                    for j, r in enumerate(rows)
                ]
                y = [_as_float(r.get(key)) for r in rows]
                label = key if (overlay and e == 0) else None
                color = f"C{i}" if overlay else f"C{e % 10}"
                ax.plot(x, y, lw=1.0, color=color, label=label)
            if threshold is not None:
                ax.axhline(threshold, color="red", ls="--", lw=0.8, label="fail threshold")
            ax.set_ylabel(ylabel if overlay else key, fontsize=8)
            ax.grid(alpha=0.3)
        if overlay or threshold is not None:
            axes[0].legend(fontsize=7, loc="best")
        axes[-1].set_xlabel(xlabel)
        fig.tight_layout()
        out = self.run_dir / name
        with atomic_path(out) as tmp:
            fig.savefig(tmp, format="png", dpi=90)
        return out


def _as_float(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    seen: dict[str, None] = {}
    for r in rows:
        for k in r:
            seen.setdefault(k, None)
    return list(seen)


def _episode_slices(
    steps: Sequence[Mapping[str, Any]], episodes: Sequence[Mapping[str, Any]]
) -> list[tuple[int, int]]:
    out, lo = [], 0
    for e in episodes:
        hi = lo + int(e.get("n_steps", 0))
        out.append((lo, hi))
        lo = hi
    if lo < len(steps):
        out.append((lo, len(steps)))
    return out


def _parse_cell(text: str) -> Scalar:
    if not text:
        return text
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _read_csv(path: Path) -> list[dict[str, Scalar]]:
    """The rows :func:`_write_csv` wrote, numbers parsed back (empty cells stay ``""``, so
    writing the rows again gives the same file)."""
    if not path.is_file():
        return []
    with open(path, newline="") as handle:
        return [
            {k: _parse_cell(v or "") for k, v in row.items() if k is not None}
            for row in csv.DictReader(handle)
        ]


def _row_step(row: Mapping[str, Scalar], key: str) -> float:
    value = row.get(key)
    return float(value) if isinstance(value, int | float) else -math.inf


def _write_csv(path: Path, rows: Sequence[Mapping[str, Scalar]]) -> None:
    with atomic_open(path, "w") as handle:
        writer = csv.DictWriter(handle, fieldnames=_columns(rows), restval="")
        writer.writeheader()
        writer.writerows(rows)
