"""Task heads of the shared-encoder multitask controller (IMU bias, keyframe, loop trigger).

The paper's three heads read the shared temporal encoder: the IMU-bias head is the encoder's affine
readout ``b_t = W_b h_t + b_b`` of the last IMU position (``ImuBiasHead``, owned by
``SharedTemporalEncoder.bias_head``), and two Bernoulli policies with separate value functions read
the policy observation ``o_rl = W_r c + b_r`` of the context position: keyframe re-screening
(keep/skip) and loop-closure triggering (trigger/skip), trained jointly with PPO.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import CompositeDistribution
from torch import Tensor, nn

__all__ = [
    "BERNOULLI_ACTIONS",
    "BernoulliHeads",
    "GaussianHead",
    "ImuBiasHead",
    "ScalarValueHead",
    "ValueHeads",
    "bernoulli_composite_kwargs",
    "make_bernoulli_composite",
]

# Names of the two binary decisions; the params of each live at ("params", name, "logits") and the
# sampled action at ("action", name).
BERNOULLI_ACTIONS: tuple[str, str] = ("keyframe", "loop")


class ImuBiasHead(nn.Linear):
    """Affine IMU-bias readout ``b_t = W_b h_t + b_b``: (..., d_model) -> (..., bias_dim).

    A plain ``nn.Linear``; it exists as a named class because the paper names it a task head, and it
    is the ``bias_head`` of ``SharedTemporalEncoder`` (read at the last valid IMU position), so
    there is no separate bias head to attach. ``bias_dim = 6``: accelerometer and gyroscope bias.
    """

    def __init__(self, d_model: int = 64, bias_dim: int = 6) -> None:
        super().__init__(d_model, bias_dim)


def _small_mlp(in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    # ELU as in the encoder's projections: smooth and without dead units on the small heads.
    dims = [in_dim, *hidden]
    layers: list[nn.Module] = []
    for d_in, d_out in zip(dims[:-1], dims[1:], strict=True):
        layers += [nn.Linear(d_in, d_out), nn.ELU()]
    layers.append(nn.Linear(dims[-1], out_dim))
    return nn.Sequential(*layers)


class BernoulliHeads(nn.Module):
    """The two Bernoulli policy heads: ``policy_obs`` (..., policy_dim) -> two logits (..., 1).

    ``keyframe_head`` gives the logit of keeping a keyframe candidate the heuristic rejected
    (p_kf = sigmoid, deployed with the paper's fixed threshold 0.85), ``loop_head`` the logit of
    triggering loop verification (u_lc, deployed with a calibrated threshold tau). The paper feeds
    each branch its own "encoded vector"; here both read the same context-token readout, which
    already contains the whole context token (candidate-frame features and loop cues) and the IMU
    window it attended to. Each head is a small MLP (``hidden`` units, ELU).
    """

    def __init__(self, policy_dim: int = 64, hidden: Sequence[int] = (64,)) -> None:
        super().__init__()
        self.keyframe_head = _small_mlp(policy_dim, hidden, 1)
        self.loop_head = _small_mlp(policy_dim, hidden, 1)

    def forward(self, policy_obs: Tensor) -> tuple[Tensor, Tensor]:
        """(..., policy_dim) -> (keyframe_logits, loop_logits), each (..., 1)."""
        return self.keyframe_head(policy_obs), self.loop_head(policy_obs)


class ValueHeads(nn.Module):
    """Separate value functions V^kf and V^lc: ``policy_obs`` (..., policy_dim) -> two (..., 1).

    One small MLP per branch (``keyframe_value``, ``loop_value``), as the paper trains each
    Bernoulli branch against its own reward (r^kf, r^lc) with its own value function.
    """

    def __init__(self, policy_dim: int = 64, hidden: Sequence[int] = (64,)) -> None:
        super().__init__()
        self.keyframe_value = _small_mlp(policy_dim, hidden, 1)
        self.loop_value = _small_mlp(policy_dim, hidden, 1)

    def forward(self, policy_obs: Tensor) -> tuple[Tensor, Tensor]:
        """(..., policy_dim) -> (V_kf, V_lc), each (..., 1)."""
        return self.keyframe_value(policy_obs), self.loop_value(policy_obs)


class GaussianHead(nn.Module):
    """A Gaussian policy head for continuous actions: ``policy_obs`` (..., policy_dim) -> ``loc``
    and ``scale`` (..., action_dim) of the pre-tanh Gaussian (a ``TanhNormal`` squashes it into
    the action bounds). The log standard deviation is clamped to [``log_std_min``,
    ``log_std_max``] (SAC's bounds, :data:`~.sac.LOG_STD_MIN`): PPO on the race env's
    incremental parameter updates, read off the shared encoder as the Bernoulli heads are."""

    def __init__(
        self,
        policy_dim: int,
        action_dim: int,
        hidden: Sequence[int] = (64,),
        log_std_min: float = -5.0,
        log_std_max: float = 2.0,
    ) -> None:
        super().__init__()
        self.net = _small_mlp(policy_dim, hidden, 2 * action_dim)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def forward(self, policy_obs: Tensor) -> tuple[Tensor, Tensor]:
        """(..., policy_dim) -> (loc, scale), each (..., action_dim)."""
        loc, log_std = self.net(policy_obs).chunk(2, dim=-1)
        return loc, log_std.clamp(self.log_std_min, self.log_std_max).exp()


class ScalarValueHead(nn.Module):
    """One value function V(s): ``policy_obs`` (..., policy_dim) -> (..., 1), a small MLP (the
    single-reward counterpart of :class:`ValueHeads`)."""

    def __init__(self, policy_dim: int = 64, hidden: Sequence[int] = (64,)) -> None:
        super().__init__()
        self.value = _small_mlp(policy_dim, hidden, 1)

    def forward(self, policy_obs: Tensor) -> Tensor:
        """(..., policy_dim) -> (..., 1)."""
        return self.value(policy_obs)


def bernoulli_composite_kwargs(
    names: Sequence[str] = BERNOULLI_ACTIONS, action_key: str = "action"
) -> dict[str, dict]:
    """``distribution_kwargs`` for a ``ProbabilisticActor`` with ``CompositeDistribution``.

    Returns ``{"distribution_map": {name: Bernoulli}, "name_map": {name: (action_key, name)}}``:
    the actor reads ``("params", name, "logits")`` (..., 1) and writes the float 0/1 sample to
    ``(action_key, name)`` (..., 1). With ``tensordict.nn.composite_lp_aggregate()`` False (the
    tensordict 0.14 default; force it with ``set_composite_lp_aggregate(False).set()``) the
    log-probs go to ``(action_key, name + "_log_prob")``; ``ClipPPOLoss`` then picks up those keys
    from the actor, sums the per-head log-ratios into one joint ratio, and sums the per-head
    entropies (or weights them with a per-head ``entropy_coeff`` mapping), so one loss covers both.
    """
    return {
        "distribution_map": {name: torch.distributions.Bernoulli for name in names},
        "name_map": {name: (action_key, name) for name in names},
    }


def make_bernoulli_composite(
    params: TensorDictBase,
    names: Sequence[str] = BERNOULLI_ACTIONS,
    action_key: str = "action",
) -> CompositeDistribution:
    """Build the joint distribution of the binary actions from ``params`` (batch (...)).

    ``params[name]["logits"]`` has shape (..., 1) for each name; the returned
    ``CompositeDistribution`` samples a tensordict with ``(action_key, name)`` entries (..., 1).
    Same kwargs as ``bernoulli_composite_kwargs``; for use outside a ``ProbabilisticActor``.
    """
    return CompositeDistribution(params, **bernoulli_composite_kwargs(names, action_key))
