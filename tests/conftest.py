"""Shared test setup: headless matplotlib for every test (the viewer and map.png use it)."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")
