"""One figure per lap of a localization run: what the front-end saw, and where the lap failed.

Each figure shares one axis, the distance along the lap, over five panels: the section kind
(walled / mixed / open, as background bands) with the speed programme and its acceleration; the
position error split in the true sensor frame (along the heading, lateral) with the 3 m failure
line; the six constrainability components; the eigenvalues of H and each translation axis's
information (the Schur complement ``1 / (H⁻¹)_ii``), of the paper's pairs and with every
planar-neighbourhood point as point-to-plane, on a log scale; and the front-end
parameters, normalised to their safe ranges, when a controller moved them. The columns come
from the rows of ``scans.csv`` (``section``, ``error_along_m`` … are written by
:func:`adaptive_slam.apps.race_laps.run_laps`); a row set without them still draws what it has.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from adaptive_slam.atomic import atomic_path

SECTION_COLOURS = {"walled": "#d9e8f5", "mixed": "#f5ecd9", "open": "#f5d9d9"}
AXIS_NAMES = ["θx", "θy", "θz", "x", "y", "z"]


def _column(rows: list[dict[str, Any]], key: str) -> np.ndarray | None:
    if not rows or key not in rows[0]:
        return None
    return np.array([float(r.get(key, np.nan)) for r in rows])


def _section_bands(ax: Any, dist: np.ndarray, sections: list[str]) -> None:
    start = 0
    for k in range(1, len(sections) + 1):
        if k == len(sections) or sections[k] != sections[start]:
            colour = SECTION_COLOURS.get(sections[start], "#eeeeee")
            ax.axvspan(dist[start], dist[k - 1], color=colour, lw=0, zorder=0)
            start = k


def write_lap_reports(
    out: Path, rows: list[dict[str, Any]], fail_threshold_m: float = 3.0
) -> list[Path]:
    """``out/localize_report_lapNN.png`` for each lap in ``rows``; returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[Path] = []
    if not rows:
        return written
    laps = np.array([int(r["lap"]) for r in rows])
    for lap in np.unique(laps):
        lap_rows = [r for r, k in zip(rows, laps, strict=True) if k == lap]
        dist = np.array([float(r["distance_m"]) for r in lap_rows])
        sections = [str(r.get("section", "")) for r in lap_rows]
        fig, axes = plt.subplots(5, 1, figsize=(11, 12), sharex=True)
        for ax in axes:
            if sections[0]:
                _section_bands(ax, dist, sections)

        ax = axes[0]
        speed = _column(lap_rows, "speed_mps")
        if speed is not None:
            ax.plot(dist, speed, color="k", lw=0.9, label="speed [m/s]")
        ax.set(ylabel="speed [m/s]")
        accel = _column(lap_rows, "accel_mps2")
        if accel is not None:
            ax2 = ax.twinx()
            ax2.plot(dist, accel, color="tab:purple", lw=0.7, label="acceleration")
            ax2.set(ylabel="accel. [m/s²]")
        handles = [
            plt.Rectangle((0, 0), 1, 1, color=c, label=k) for k, c in SECTION_COLOURS.items()
        ]
        ax.legend(handles=handles, fontsize=7, ncol=3, loc="lower left")
        failed_at = next(
            (
                d
                for d, r in zip(dist, lap_rows, strict=True)
                if float(r["position_error_m"]) > fail_threshold_m
            ),
            None,
        )
        title = f"lap {lap}: {len(lap_rows)} scans"
        title += f", failed at {failed_at:.0f} m" if failed_at is not None else ", no failure"
        ax.set_title(title)

        ax = axes[1]
        ax.plot(dist, _column(lap_rows, "position_error_m"), color="k", lw=1.0, label="|error|")
        for key, colour, label in (
            ("error_along_m", "tab:red", "along heading"),
            ("error_lateral_m", "tab:blue", "lateral"),
        ):
            col = _column(lap_rows, key)
            if col is not None:
                ax.plot(dist, col, color=colour, lw=0.7, label=label)
        ax.axhline(fail_threshold_m, color="r", ls="--", lw=0.8)
        ax.axhline(-fail_threshold_m, color="r", ls="--", lw=0.8)
        ax.set(ylabel="error [m]")
        ax.legend(fontsize=7, ncol=3, loc="upper left")

        ax = axes[2]
        for k in range(6):
            col = _column(lap_rows, f"constrainability_{k}")
            if col is not None:
                ax.plot(dist, col, lw=0.7, label=f"c {AXIS_NAMES[k]}")
        ax.set(ylabel="constrainability c", ylim=(-0.02, 1.05))
        ax.legend(fontsize=7, ncol=6, loc="lower left")

        ax = axes[3]
        for k in range(6):
            col = _column(lap_rows, f"hessian_eigenvalues_{k}")
            if col is not None:
                ax.plot(
                    dist, np.maximum(col, 1e-9), lw=0.6, color=f"C{k}", alpha=0.6, label=f"λ{k}"
                )
        for k, (key, name) in enumerate(
            (
                ("translation_information_0", "info x, paper pairs"),
                ("translation_information_1", "info y, paper pairs"),
                ("all_planar_information_0", "info x, planar pairs"),
                ("all_planar_information_1", "info y, planar pairs"),
            )
        ):
            col = _column(lap_rows, key)
            if col is not None:
                ax.plot(dist, np.maximum(col, 1e-9), lw=1.1, ls="--", color=f"C{k + 6}", label=name)
        ax.set(ylabel="H spectrum", yscale="log")
        ax.legend(fontsize=7, ncol=4, loc="lower left")

        ax = axes[4]
        keys = [k for k in lap_rows[0] if k.startswith("param_")]
        moved = False
        for j, key in enumerate(keys):
            col = _column(lap_rows, key)
            if col is None or not np.isfinite(col).all():
                continue
            span = float(col.max() - col.min())
            if span > 0:
                moved = True
                ax.plot(
                    dist,
                    (col - col.min()) / span,
                    lw=0.7,
                    color=f"C{j}",
                    label=key.removeprefix("param_"),
                )
        if not moved:
            text = ", ".join(f"{k.removeprefix('param_')}={lap_rows[0][k]:g}" for k in keys)
            ax.text(0.01, 0.5, "static: " + text, transform=ax.transAxes, fontsize=7, va="center")
        else:
            ax.legend(fontsize=6, ncol=4, loc="lower left")
        ax.set(ylabel="parameters (min-max)", xlabel="distance along lap [m]")
        if failed_at is not None:
            for ax in axes:
                ax.axvline(failed_at, color="r", lw=1.0)
        fig.tight_layout()
        path = out / f"localize_report_lap{lap:02d}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=90, format="png")
        plt.close(fig)
        written.append(path)
    return written
