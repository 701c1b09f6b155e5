"""The AGV paper's A/B scan-matching experiment (Sec. 3.1, Table 2), on the simulated room.

Two RPLIDAR-A1-like scans from poses A and B = A ⊕ (9.5 cm, 55.5 cm, 30°); each variant aligns B to
A
from the identity, as the paper's Figure 7 starts. Accuracy per component as the paper defines it:
100·(1 − |estimate − true| / |true|).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from adaptive_slam.icp2d.matchers import VARIANTS, register
from adaptive_slam.icp2d.target import TargetCloud
from adaptive_slam.slam2d.filters import ScanFilterConfig, scan_to_points


def ab_experiment(seed: int = 0, repeats: int = 20) -> list[dict[str, Any]]:
    """Run the three variants; one row per variant with accuracy (%), iterations, mean error (m)
    and the median wall time (ms) over ``repeats`` runs, each including the target's KD-tree and
    (point-to-plane) normals, as the paper's time includes the normals."""
    from adaptive_slam.sim import simulate_ab_pair

    scan_a, scan_b, true = simulate_ab_pair(seed=seed)
    filt = ScanFilterConfig(min_range_m=0.15)
    pts_a, _ = scan_to_points(scan_a, filt)
    pts_b, _ = scan_to_points(scan_b, filt)
    rows = []
    for variant in VARIANTS:
        times = []
        result = None
        for _ in range(max(1, repeats)):
            result = register(pts_b, TargetCloud(pts_a), None, variant=variant)
            times.append(result.time_ms)
        assert result is not None
        est = result.transform
        accuracy = 100.0 * (1.0 - np.abs(est - true) / np.abs(true))
        rows.append(
            {
                "variant": variant,
                "true_x_cm": 100 * true[0],
                "true_y_cm": 100 * true[1],
                "true_theta_deg": float(np.degrees(true[2])),
                "est_x_cm": 100 * est[0],
                "est_y_cm": 100 * est[1],
                "est_theta_deg": float(np.degrees(est[2])),
                "accuracy_x_pct": float(accuracy[0]),
                "accuracy_y_pct": float(accuracy[1]),
                "accuracy_theta_pct": float(accuracy[2]),
                "iterations": result.iterations,
                "mean_error_cm": 100 * result.final_error,
                "converged": result.converged,
                "time_ms_median": float(np.median(times)),
                "n_points_a": len(pts_a),
                "n_points_b": len(pts_b),
            }
        )
    return rows


def format_ab_table(rows: list[dict[str, Any]]) -> str:
    """A Markdown table of :func:`ab_experiment` rows."""
    head = (
        "| variant | est. x, y (cm), θ (°) | accuracy x / y / θ (%) | iterations | "
        "mean error (cm) | median time (ms) |\n|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        lines.append(
            f"| {r['variant']} | {r['est_x_cm']:.2f}, {r['est_y_cm']:.2f}, "
            f"{r['est_theta_deg']:.3f} | {r['accuracy_x_pct']:.2f} / {r['accuracy_y_pct']:.2f} / "
            f"{r['accuracy_theta_pct']:.2f} | {r['iterations']} | {r['mean_error_cm']:.3f} | "
            f"{r['time_ms_median']:.2f} |"
        )
    return "\n".join(lines)
