"""Packaging as users expect: every config folder and the embedded track ship as packages,
the version comes from the installed distribution, and ``--version`` prints it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import adaptive_slam

tomllib = pytest.importorskip("tomllib")  # Python 3.11+

ROOT = Path(__file__).resolve().parents[1]


def test_every_data_folder_is_a_declared_package() -> None:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    packages = set(cfg["tool"]["setuptools"]["packages"])
    conf = ROOT / "conf"
    for folder in sorted(p for p in conf.rglob("*") if p.is_dir() and p.name != "__pycache__"):
        name = "adaptive_slam.conf." + ".".join(folder.relative_to(conf).parts)
        assert name in packages, f"{folder} is not listed in pyproject's packages ({name})"
    assert "adaptive_slam.sim.tracks" in packages
    assert cfg["project"]["license"] == "MIT" and (ROOT / "LICENSE").is_file()


def test_version_flag() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "adaptive_slam", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0
    assert out.stdout.strip() == f"adaptive-slam {adaptive_slam.__version__}"
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert adaptive_slam.__version__ == cfg["project"]["version"]
