"""Collect a Hydra multirun directory into one table: ``adaptive-slam summarize DIR``.

A job directory is any folder under ``DIR`` that holds Hydra's ``.hydra/overrides.yaml``; its row
is the job's command-line overrides (one column per key, e.g. ``reward.w_res``) and its
``summary.json`` (flattened: nested entries become ``outer.inner``). A job without a summary (it
failed or is still running) keeps its overrides and gets ``status`` ``no summary``; a job whose
files cannot be read (not YAML/JSON, not UTF-8, a summary that is not a JSON object) gets a row
whose ``status`` is ``error: <file>: <reason>``, and the other jobs are still read. The rows are
written to ``DIR/summary.csv`` (atomically) and printed as an aligned table of the overrides and
the headline metrics.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from adaptive_slam.atomic import atomic_open
from adaptive_slam.errors import AdaptiveSlamError, ConfigError, InputFormatError

from .run_logger import flatten_row

__all__ = ["format_table", "read_job", "summarize", "write_rows"]

#: Metrics shown in the printed table, where present (the CSV holds every column).
TABLE_METRICS = (
    "steps",
    "episodes",
    "failed_episodes",
    "mean_reward",
    "mean_position_error_m",
    "mean_icp_ms",
    "mean_compute_cost",
    "grad_steps",
    "wall_time_s",
)


def _parse_override(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep:
        return text, True  # ~key (a deletion) or a bare flag
    try:
        parsed = yaml.safe_load(value)
    except yaml.YAMLError:
        parsed = value
    return key.lstrip("+~"), parsed if isinstance(parsed, int | float | str | bool) else value


def read_job(job_dir: Path, root: Path) -> dict[str, Any]:
    """One row: ``job`` (the dir relative to ``root``), ``status``, ``overrides`` (the list of
    ``key=value`` strings), one column per overridden key, then the flattened summary."""
    overrides_path = job_dir / ".hydra" / "overrides.yaml"
    try:
        overrides = yaml.safe_load(_read_text(overrides_path)) or []
    except yaml.YAMLError as exc:
        raise InputFormatError(overrides_path, None, f"not YAML: {exc}") from None
    if not isinstance(overrides, list):
        raise InputFormatError(overrides_path, None, "expected a list of key=value overrides")
    row: dict[str, Any] = {
        "job": str(job_dir.relative_to(root)) or ".",
        "status": "ok",
        "overrides": [str(o) for o in overrides],
    }
    summary_path = job_dir / "summary.json"
    summary: dict[str, Any] = {}
    if summary_path.exists():
        try:
            summary = json.loads(_read_text(summary_path))
        except json.JSONDecodeError as exc:
            raise InputFormatError(summary_path, exc.lineno, exc.msg) from None
        if not isinstance(summary, dict):
            kind = type(summary).__name__
            raise InputFormatError(summary_path, None, f"expected a JSON object, got a {kind}")
    else:
        row["status"] = "no summary"
    parsed = dict(_parse_override(str(o)) for o in overrides)
    row.update(parsed)
    row.update({k: v for k, v in flatten_row(summary).items() if k not in parsed})
    return row


def _read_text(path: Path) -> str:
    """The UTF-8 text of ``path``; unreadable or not UTF-8 raises :class:`InputFormatError`."""
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        reason = f"not UTF-8 text ({exc.reason} at byte {exc.start})"
        raise InputFormatError(path, None, reason) from None
    except OSError as exc:
        raise InputFormatError(path, None, f"cannot read: {exc.strerror or exc}") from None


def error_row(job_dir: Path, root: Path, exc: Exception) -> dict[str, Any]:
    """The row of a job that cannot be read: its ``status`` is ``error: <what is wrong>``."""
    job = str(job_dir.relative_to(root)) or "."
    return {"job": job, "status": f"error: {exc}", "overrides": []}


def _job_sort_key(path: Path, root: Path) -> tuple[tuple[int, int | str], ...]:
    parts = path.relative_to(root).parts
    return tuple((0, int(p)) if p.isdigit() else (1, p) for p in parts)


def summarize(multirun_dir: str | Path) -> list[dict[str, Any]]:
    """The rows of every job under ``multirun_dir`` (see the module docstring), in job order."""
    root = Path(multirun_dir)
    if not root.is_dir():
        raise ConfigError(f"summarize: {root} is not a directory")
    jobs = sorted(
        {p.parent.parent for p in root.rglob(".hydra/overrides.yaml")},
        key=lambda p: _job_sort_key(p, root),
    )
    if not jobs:
        raise ConfigError(f"summarize: no Hydra job under {root} (no .hydra/overrides.yaml)")
    rows = []
    for job in jobs:  # a bad job is reported in its row; the others are still read
        try:
            rows.append(read_job(job, root))
        except AdaptiveSlamError as exc:
            rows.append(error_row(job, root, exc))
    return rows


def _columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    columns: dict[str, None] = {}
    for row in rows:
        columns.update(dict.fromkeys(row))
    return list(columns)


def write_rows(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Write ``rows`` as a CSV with the union of their columns (first-seen order; ``overrides``
    joined with spaces), atomically."""
    path = Path(path)
    flat = [{**r, "overrides": " ".join(r.get("overrides", []))} for r in rows]
    with atomic_open(path) as handle:
        writer = csv.DictWriter(handle, fieldnames=_columns(flat), restval="")
        writer.writeheader()
        writer.writerows(flat)
    return path


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else "nan"
    return "" if value is None else str(value)


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """An aligned text table of the jobs: ``job``, ``status``, the keys any job overrides and the
    :data:`TABLE_METRICS` present in any row."""
    override_keys: dict[str, None] = {}
    for row in rows:
        override_keys.update(dict.fromkeys(_parse_override(o)[0] for o in row["overrides"]))
    metrics = [k for k in TABLE_METRICS if k not in override_keys and any(k in r for r in rows)]
    columns = ["job", "status", *override_keys, *metrics]
    cells = [[_cell(r.get(c)) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True))]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join(line.rstrip() for line in lines)
