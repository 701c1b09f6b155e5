"""Diagnostic: how far can the multitask controller's decisions move the LIO's accuracy at all?

Runs the LIO back-end over a drive through ``lio.gate.GateSession`` with scripted policies that
bound what each head could achieve (no network involved):

* ``kf=D/R``: the keyframes of LIO-SAM's rule with distance ``D`` m / angle ``R`` rad alone
  (the pre-filter H with the policy never rescuing) — how ATE depends on keyframe density;
* ``every=K``: a keyframe every K-th sweep whatever the motion — the densest / regular extreme;
* ``oracle-bias``: the simulator's *true* IMU biases injected as the prior factor at every
  sweep (sigmas as deployed) — the best the IMU head could do;
* ``oracle-bias-tight``: the same with sigmas / 10;
* ``null-prior`` / ``null-prior-window``: a prior without information (zero bias, sigmas 10 m/s²
  and 1 rad/s) at every sweep / each IMU window's start — a numerically tiny change of the
  graph, which measures how much ATE moves for no reason (the run-to-run scale of a comparison).

Prints one JSON line per variant: ATE_T / ATE_R (evo, SE(3) Umeyama), keyframes, the
back-end's bias RMSE against the truth, scans/s.

    python benchmarks/lio_gate_diagnostics.py --data outputs/drives/04 [--frames N] \\
        [--variants base kf=2/0.4 kf=0.5/0.1 every=2 oracle-bias oracle-bias-tight]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np

from adaptive_slam.apps.lio_run import bias_errors
from adaptive_slam.datasets.lio_sequence import read_lio_sequence
from adaptive_slam.errors import AdaptiveSlamError
from adaptive_slam.lio.decisions import HeuristicDecisions
from adaptive_slam.lio.gate import (
    DecisionPoint,
    GateAction,
    GateConfig,
    GateSession,
    ObservationStats,
)
from adaptive_slam.lio.slam import LioConfig, LioSlam
from adaptive_slam.metrics.se3_errors import se3_errors

DEFAULT_VARIANTS = ("base", "kf=2/0.4", "kf=0.5/0.1", "every=2", "oracle-bias", "oracle-bias-tight")


def run_variant(seq: Any, n: int, variant: str) -> dict[str, Any]:
    """One variant over the first ``n`` sweeps (see the module docstring)."""
    slam = LioSlam(seq.imu, LioConfig())
    stats = ObservationStats.identity(np.ones(6))  # bias actions in m/s², rad/s
    policy: Any = None
    session: GateSession | None = None
    if variant == "base":
        pass
    elif variant.startswith("kf="):
        d, r = (float(x) for x in variant[3:].split("/"))
        gate = GateConfig(
            loop_head=False, bias_head=False, prefilter_translation_m=d, prefilter_rotation_rad=r
        )
        session = GateSession(slam, gate, stats)
        policy = lambda point: GateAction(p_keyframe=0.0)  # noqa: E731
    elif variant.startswith("every="):
        k = int(variant[6:])
        gate = GateConfig(loop_head=False, bias_head=False)
        session = GateSession(slam, gate, stats)
        # H: a sweep is a keyframe exactly every k-th sweep (the force rule stays)
        session.heuristic = _EveryK(k)
        slam.hooks = session.heuristic
        policy = lambda point: GateAction(p_keyframe=0.0)  # noqa: E731
    elif variant in ("null-prior", "null-prior-window"):
        # a prior that carries no information (zero bias, sigmas 10 m/s², 1 rad/s): what a
        # numerically tiny perturbation of the graph does to ATE
        gate = GateConfig(
            keyframe_head=False,
            loop_head=False,
            smoothing=0.0,
            bias_prior_sigmas=(10.0, 1.0),
            bias_jump=(1e3, 1e3),
            bias_clip=(1e3, 1e3),
            bias_prior_at="window" if variant.endswith("window") else "node",
        )
        session = GateSession(slam, gate, stats)
        policy = lambda point: GateAction(bias=np.zeros(6))  # noqa: E731
    elif variant.startswith("oracle-bias"):
        tight = variant.endswith("tight")
        gate = GateConfig(keyframe_head=False, loop_head=False, smoothing=0.0)
        if tight:
            gate = replace(gate, bias_prior_sigmas=(2e-3, 1e-4))
        gate = replace(gate, bias_jump=(1e3, 1e3), bias_clip=(1e3, 1e3))
        session = GateSession(slam, gate, stats)
        imu = seq.imu

        def policy(point: DecisionPoint) -> GateAction:
            i = int(np.clip(np.searchsorted(imu.times, point.stamp), 0, len(imu.times) - 1))
            return GateAction(bias=np.concatenate([imu.acc_bias[i], imu.gyro_bias[i]]))

    else:
        raise SystemExit(f"lio_gate_diagnostics: error: unknown variant {variant!r}")
    t0 = time.perf_counter()
    for i in range(n):
        scan = seq.scan(i)
        if session is None:
            slam.step(scan)
        else:
            session.step(scan, policy)
    wall = time.perf_counter() - t0
    stamps, poses = slam.trajectory()
    m = se3_errors(np.asarray(seq.groundtruth[:n]), poses, stamps)
    out = {
        "variant": variant,
        "ATE_T_m": m["ATE_T_m"],
        "ATE_R_deg": m["ATE_R_deg"],
        "RPE_T_m": m["RPE_T_m"],
        "keyframes": len(slam.kf_poses),
        "scans_per_s": n / wall,
    }
    out.update(bias_errors(slam, seq.imu, None))
    return out


class _EveryK(HeuristicDecisions):
    """A keyframe every k-th sweep (and LIO-SAM's 5 m force rule)."""

    def __init__(self, k: int) -> None:
        super().__init__()
        object.__setattr__(self, "k", k)

    def keyframe(self, candidate: Any) -> bool:
        k: int = self.k  # type: ignore[attr-defined]
        return candidate.sweep % k == 0 or candidate.delta_translation_m >= self.force_translation_m


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--frames", type=int)
    parser.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS))
    args = parser.parse_args()
    try:
        seq = read_lio_sequence(args.data)
    except AdaptiveSlamError as exc:
        print(f"lio_gate_diagnostics: error: {exc}", file=sys.stderr)
        return 2
    if seq.groundtruth is None or not getattr(seq, "biases_known", False):
        print(f"lio_gate_diagnostics: error: {args.data}: needs a simulated drive", file=sys.stderr)
        return 2
    n = len(seq) if args.frames is None else min(args.frames, len(seq))
    for variant in args.variants:
        print(
            json.dumps({"drive": args.data, "sweeps": n, **run_variant(seq, n, variant)}),
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
