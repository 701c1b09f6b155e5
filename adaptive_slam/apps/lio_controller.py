"""The multitask controller deployed: the trained encoder and heads of an ``adaptive-slam train
experiment=multitask_lio`` checkpoint answering a ``lio.gate.GateSession``'s points (batch 1, the
LSTM state carried from point to point: p_kf, u_lc and b̂ in one forward pass), and
:func:`load_controller`, which ``adaptive-slam lio --controller`` and the benchmarks use."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import torch

from adaptive_slam.envs.lio_gate import gate_from_record
from adaptive_slam.errors import ConfigError, InputFormatError
from adaptive_slam.lio.gate import DecisionPoint, GateAction, GateConfig, ObservationStats

__all__ = ["HEAD_ROWS", "LearnedGate", "load_controller"]

#: The controller's ablation rows (the paper's Table II): which heads act (bias, keyframe, loop).
HEAD_ROWS = {
    "none": (False, False, False),
    "imu": (True, False, False),
    "imu_kf": (True, True, False),
    "full": (True, True, True),
}


class LearnedGate:
    """The trained encoder and heads as a session's policy (batch 1, LSTM state carried, one
    forward pass per point giving p_kf, u_lc and b̂). ``from_checkpoint`` reads a PPO
    checkpoint directory of ``experiment=multitask_lio`` and the statistics its env used."""

    def __init__(self, encoder: torch.nn.Module, heads: torch.nn.Module) -> None:
        self.encoder = encoder.eval()
        self.heads = heads.eval()
        self.state: Any = None
        self.ms: list[float] = []

    def __call__(self, point: DecisionPoint) -> GateAction:
        t0 = time.perf_counter()
        with torch.no_grad():
            out = self.encoder(
                torch.as_tensor(point.imu)[None],
                torch.as_tensor(point.context)[None],
                torch.as_tensor(point.imu_mask)[None],
                self.state,
            )
            self.state = out.state
            kf_logit, lc_logit = self.heads(out.policy_obs)
        bias = out.bias[0].double().numpy() if point.kind == "keyframe" else None
        action = GateAction(
            p_keyframe=float(torch.sigmoid(kf_logit).reshape(-1)[0]),
            u_loop=float(torch.sigmoid(lc_logit).reshape(-1)[0]),
            bias=bias,
        )
        self.ms.append(1e3 * (time.perf_counter() - t0))
        return action

    @classmethod
    def from_checkpoint(cls, path: str | Path) -> tuple[LearnedGate, dict[str, Any]]:
        """The controller in checkpoint directory ``path`` (``…/checkpoints/last``) and its
        run's record (``gate.json`` beside ``checkpoints/``: the statistics' path and the gate
        settings); anything else raises :class:`InputFormatError` naming the path."""
        from adaptive_slam.modules import BernoulliHeads, SharedTemporalEncoder
        from adaptive_slam.trainers.checkpoint import read_checkpoint

        state = read_checkpoint(path)
        spec = state.get("spec", {})
        if spec.get("env") != "LioGateEnv" or spec.get("heads") != "bernoulli":
            raise InputFormatError(
                Path(path), None, f"not a multitask_lio checkpoint (env {spec.get('env')!r})"
            )
        encoder = SharedTemporalEncoder(
            int(spec["imu_dim"]),
            int(spec["context_dim"]),
            d_model=int(spec["d_model"]),
            n_heads=int(spec["n_heads"]),
            imu_attends_context=bool(spec.get("imu_attends_context", False)),
        )
        encoder.load_state_dict(state["encoder"])
        heads = BernoulliHeads(encoder.policy_readout.out_features)
        heads.load_state_dict(state["heads"])
        return cls(encoder, heads), state.get("env_record", {})


def load_controller(
    path: str | Path, heads: str, loop_threshold: float | None
) -> tuple[LearnedGate, ObservationStats, GateConfig]:
    """The deployed controller of a checkpoint: (policy, statistics, gate settings) with the
    ``heads`` of an ablation row and τ. Refused (exit 2) before any work when it is not one."""
    if heads not in HEAD_ROWS:
        raise ConfigError(f"--heads {heads!r}: use one of {', '.join(HEAD_ROWS)}")
    policy, record = LearnedGate.from_checkpoint(path)
    bias, kf, lc = HEAD_ROWS[heads]
    overrides: dict[str, Any] = {"bias_head": bias, "keyframe_head": kf, "loop_head": lc}
    if loop_threshold is not None:
        if not 0.0 <= loop_threshold <= 1.0:
            raise ConfigError(f"--loop-threshold {loop_threshold!r}: must be in [0, 1]")
        overrides["loop_threshold"] = float(loop_threshold)
    stats, gate_cfg = gate_from_record(record, Path(path), **overrides)
    torch.set_num_threads(1)  # one decision at a time: one thread is the fastest (guide)
    return policy, stats, gate_cfg
