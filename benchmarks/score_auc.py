"""How well does a per-scan degeneracy signal predict that the localization is about to fail?

Reads the ``scans.csv`` of one or more ``adaptive-slam localize`` runs and scores each signal by
its ROC AUC (0.5 = no better than chance, 1 = perfect; a low value of a score is taken to mean
"degenerate", so a useful score has AUC well above 0.5). Two labels, per scan, within its lap:

- ``grow``: the position error grows by more than ``--grow-m`` within the next ``--horizon``
  scans (2 s at 10 Hz);
- ``fail``: the lap fails (error above the 3 m threshold) within the next ``--horizon`` scans.

Scans already past the threshold are left out. Signals: the paper's six components of c, the
minimum over its translation components, the eigenvalues of H, the Schur-complement translation
information of the paper's pairs, and the same score and information when every matched point
with a planar map neighbourhood is a point-to-plane pair (``all_planar_*``, the view of a
plane-metric engine such as GICP); the car's speed and |acceleration| as references. With
``--accelerating`` the AUCs are also computed on the scans where |a| > 1 m/s² only (the failure
mechanism needs a wrong constant-velocity prediction, so a degeneracy score should separate
failing from holding scans there).

    python benchmarks/score_auc.py outputs/diag/*_initial_tuned --accelerating
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import rankdata


def auc(score: np.ndarray, label: np.ndarray) -> float:
    """ROC AUC of ``score`` (higher = predicts positive) for boolean ``label`` (ties averaged)."""
    ok = np.isfinite(score)
    score, label = score[ok], label[ok]
    n_pos = int(label.sum())
    n_neg = len(label) - n_pos
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(score)
    return float((ranks[label].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def load(run: Path) -> dict[str, np.ndarray]:
    path = run / "scans.csv" if run.is_dir() else run
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise SystemExit(f"{path}: no rows")
    out: dict[str, np.ndarray] = {}
    for key in rows[0]:
        try:
            out[key] = np.array([float(r[key]) for r in rows])
        except ValueError:
            out[key] = np.array([r[key] for r in rows])
    return out


def labels(d: dict[str, np.ndarray], horizon: int, grow_m: float, fail_m: float) -> dict:
    err, lap = d["position_error_m"], d["lap"]
    n = len(err)
    grow = np.zeros(n, bool)
    fail = np.zeros(n, bool)
    keep = err <= fail_m
    for i in range(n):
        j = i + 1
        hi = min(n, i + 1 + horizon)
        same = lap[j:hi] == lap[i]
        future = err[j:hi][same]
        if len(future):
            grow[i] = future.max() - err[i] > grow_m
            fail[i] = future.max() > fail_m
    return {"grow": grow, "fail": fail, "keep": keep}


def _norm_t(d: dict[str, np.ndarray], prefix: str) -> np.ndarray | None:
    """A [θ; t] diagonal's translation part normalised by its ∞-norm, as the paper's eq. 3."""
    if f"{prefix}_3" not in d:
        return None
    t = np.stack([d[f"{prefix}_{k}"] for k in (3, 4, 5)], axis=1)
    top = t.max(axis=1, keepdims=True)
    return np.divide(t, top, out=np.zeros_like(t), where=top > 0)


def signals(d: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Signal name -> per-scan value where HIGH predicts failure (scores negated)."""
    names = ["θx", "θy", "θz", "x", "y", "z"]
    s: dict[str, np.ndarray] = {}
    for k in range(6):
        s[f"low c {names[k]} (paper)"] = -d[f"constrainability_{k}"]
    c_t = np.stack([d[f"constrainability_{k}"] for k in (3, 4, 5)], axis=1)
    s["low min c_t (paper)"] = -c_t.min(axis=1)
    s["low λ_min of H (paper pairs)"] = -d["hessian_eigenvalues_0"]
    for k, n in ((0, "x"), (1, "y")):
        key = f"translation_information_{k}"
        if key in d:
            s[f"low info {n}, Schur (paper pairs)"] = -d[key]
    pl = _norm_t(d, "all_planar_diagonal")
    if pl is not None:
        s["low c x (all planar)"] = -pl[:, 0]
        s["low c y (all planar)"] = -pl[:, 1]
        s["low min c_t (all planar)"] = -pl.min(axis=1)
    pp = _norm_t(d, "plane_pairs_diagonal")
    if pp is not None:
        s["low c x (paper's plane pairs only)"] = -pp[:, 0]
    for k, n in ((0, "x"), (1, "y")):
        key = f"all_planar_information_{k}"
        if key in d:
            s[f"low info {n}, Schur (all planar)"] = -d[key]
    # along-track checks against the IMU / a wheel-speed sensor (lidar.along_track; high = the
    # estimated speed disagrees with the car's other sensors)
    for key in sorted(d):
        if key.startswith("imu_dv_gap_w"):
            n, _, lag = key[12:].partition("_l")
            s[f"IMU speed-change gap, {n} scans" + (f", lag {lag}" if lag else "")] = d[key]
        elif key.startswith("wheel_v_gap_w"):
            s[f"wheel-speed gap, {key[13:]} scans"] = d[key]
    s["speed"] = d["speed_mps"]
    if "accel_mps2" in d:
        s["|acceleration|"] = np.abs(d["accel_mps2"])
    return s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="localize output folders (or scans.csv)")
    ap.add_argument("--horizon", type=int, default=20, help="look-ahead in scans (default 20)")
    ap.add_argument("--grow-m", type=float, default=1.0, help="growth label threshold [m]")
    ap.add_argument("--fail-m", type=float, default=3.0, help="failure threshold [m]")
    ap.add_argument("--accelerating", action="store_true", help="also on |a| > 1 m/s² only")
    ap.add_argument("--steady", action="store_true", help="also on |a| <= 1 m/s² only")
    ap.add_argument("--json", type=Path, default=None, help="write the table as JSON here")
    args = ap.parse_args(argv)

    pooled: dict[str, list[np.ndarray]] = {}
    results: dict[str, dict[str, float]] = {}
    cols: list[str] = []
    for run in args.runs:
        d = load(run)
        lab = labels(d, args.horizon, args.grow_m, args.fail_m)
        sig = signals(d)
        keep = lab["keep"]
        subsets = {"": keep}
        if args.accelerating and "accel_mps2" in d:
            subsets[" a>1"] = keep & (np.abs(d["accel_mps2"]) > 1.0)
        if args.steady and "accel_mps2" in d:
            subsets[" a<=1"] = keep & (np.abs(d["accel_mps2"]) <= 1.0)
        name = run.name if run.is_dir() else run.parent.name
        for sub, m in subsets.items():
            for lname in ("grow", "fail"):
                col = f"{name}{sub} {lname} ({int(lab[lname][m].sum())}/{int(m.sum())})"
                cols.append(col)
                for sname, v in sig.items():
                    results.setdefault(sname, {})[col] = auc(v[m], lab[lname][m])
                    pooled.setdefault(f"{sname}\t{sub}\t{lname}", []).append(
                        np.stack([v[m], lab[lname][m].astype(float)], axis=1)
                    )
    if len(args.runs) > 1:
        for sub in sorted({k.split("\t")[1] for k in pooled}):
            for lname in ("grow", "fail"):
                first = next(iter(results))
                stack = np.concatenate(pooled[f"{first}\t{sub}\t{lname}"])
                col = f"pooled{sub} {lname} ({int(stack[:, 1].sum())}/{len(stack)})"
                cols.append(col)
                for sname in results:
                    st = np.concatenate(pooled[f"{sname}\t{sub}\t{lname}"])
                    results[sname][col] = auc(st[:, 0], st[:, 1] > 0.5)
    out = sys.stdout
    out.write("| signal | " + " | ".join(cols) + " |\n")
    out.write("|---|" + "---|" * len(cols) + "\n")
    for sname, row in results.items():
        out.write(f"| {sname} | " + " | ".join(f"{row.get(c, float('nan')):.2f}" for c in cols))
        out.write(" |\n")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
