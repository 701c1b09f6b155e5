"""Where real datasets live.

Code finds the shared datasets through the ``ADAPTIVE_SLAM_DATA`` environment variable, defaulting
to
``../shared/data`` beside the repository checkout when that folder exists.
"""

from __future__ import annotations

import os
from pathlib import Path

DATA_ENV_VAR = "ADAPTIVE_SLAM_DATA"
_REPO_ROOT = Path(__file__).resolve().parent.parent


def data_root() -> Path | None:
    """Return the data root, or ``None`` when no dataset folder is available."""
    env = os.environ.get(DATA_ENV_VAR)
    if env:
        path = Path(env).expanduser()
        return path if path.is_dir() else None
    for candidate in (Path.cwd() / ".." / "shared" / "data", _REPO_ROOT / ".." / "shared" / "data"):
        if candidate.is_dir():
            return candidate.resolve()
    return None


def data_path(*parts: str) -> Path | None:
    """Return ``data_root()/parts`` when it exists, else ``None``."""
    root = data_root()
    if root is None:
        return None
    path = root.joinpath(*parts)
    return path if path.exists() else None


def carmen_logs(stems: str = "") -> list[Path] | None:
    """The shared CARMEN logs (``carmen/*.gz`` of the data root, sorted), or only those whose
    name before ``-corrected`` is in the comma-separated ``stems``; ``None`` without the data."""
    folder = data_path("carmen")
    if folder is None:
        return None
    logs = sorted(folder.glob("*.gz"))
    if stems:
        wanted = set(stems.split(","))
        logs = [p for p in logs if p.name.split("-corrected")[0] in wanted]
    return logs
