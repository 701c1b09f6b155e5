"""TensorDict wrappers that plug the plain modules into TorchRL (SAC and multitask PPO).

Recurrent-state convention (as TorchRL's ``LSTMModule``): the encoder reads its LSTM state from
``"recurrent_state_h"`` / ``"recurrent_state_c"`` and writes the new one to
``("next", "recurrent_state_h")`` / ``("next", "recurrent_state_c")``, so ``step_mdp`` moves it to
the root for the next step. In the tensordict the state is stored batch-first, (*batch, 1, d_model)
(1 = LSTM layers), and transposed to nn.LSTM's (1, B, d_model) inside. A missing state means zeros
(first step), and ``"is_init"`` (from ``InitTracker``) True zeroes it at episode starts.
``encoder_primer`` registers the two keys with the environment, like
``LSTMModule.make_tensordict_primer``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from tensordict.nn import (
    CompositeDistribution,
    InteractionType,
    TensorDictModule,
    TensorDictSequential,
)
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.data import Bounded, Unbounded
from torchrl.envs import TensorDictPrimer
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator

from .encoder import SharedTemporalEncoder
from .heads import (
    BERNOULLI_ACTIONS,
    BernoulliHeads,
    GaussianHead,
    ScalarValueHead,
    ValueHeads,
    bernoulli_composite_kwargs,
)
from .sac import QCritic, SacActor, TwinQCritic

__all__ = [
    "ENCODER_IN_KEYS",
    "ENCODER_OUT_KEYS",
    "ENCODER_OUTPUTS",
    "EncoderAdapter",
    "encoder_primer",
    "encoder_tdmodule",
    "ppo_actor_tdmodule",
    "ppo_gaussian_actor_tdmodule",
    "ppo_scalar_value_tdmodule",
    "ppo_value_tdmodule",
    "sac_actor_tdmodule",
    "sac_encoder_actor_tdmodule",
    "sac_encoder_qvalue_tdmodule",
    "sac_qvalue_tdmodule",
    "sac_twin_qvalue_tdmodules",
]

ENCODER_IN_KEYS: tuple[NestedKey, ...] = (
    "imu",
    "imu_mask",
    "context",
    "recurrent_state_h",
    "recurrent_state_c",
)
ENCODER_OUT_KEYS: tuple[NestedKey, ...] = (
    "bias",
    "policy_obs",
    ("next", "recurrent_state_h"),
    ("next", "recurrent_state_c"),
)


ENCODER_OUTPUTS: tuple[str, ...] = ("bias", "policy_obs", "state_h", "state_c")


class EncoderAdapter(nn.Module):
    """Tensor-level bridge from tensordict entries to ``SharedTemporalEncoder`` (any batch dims).

    ``imu`` (*batch, T, imu_dim), ``imu_mask`` (*batch, T) bool or None, ``context``
    (*batch, context_dim), ``state_h``/``state_c`` (*batch, 1, d_model) or None (zeros),
    ``is_init`` (*batch, 1) bool or None -> the tuple of the requested ``outputs`` among ``bias``
    (*batch, bias_dim), ``policy_obs`` (*batch, policy_dim) and the next ``state_h``, ``state_c``
    (*batch, 1, d_model). Leading batch dims are flattened into the encoder's B and restored.
    Not ``vmap``-compatible (``nn.LSTM`` has no batching rule; the mask path packs sequences).
    """

    def __init__(
        self, encoder: SharedTemporalEncoder, outputs: Sequence[str] = ENCODER_OUTPUTS
    ) -> None:
        super().__init__()
        unknown = set(outputs) - set(ENCODER_OUTPUTS)
        if unknown:
            raise ValueError(f"unknown encoder outputs {sorted(unknown)}; use {ENCODER_OUTPUTS}")
        self.encoder = encoder
        self.outputs = tuple(outputs)

    def forward(
        self,
        imu: Tensor,
        context: Tensor,
        imu_mask: Tensor | None = None,
        state_h: Tensor | None = None,
        state_c: Tensor | None = None,
        is_init: Tensor | None = None,
    ) -> tuple[Tensor, ...]:
        """See the class docstring."""
        batch = imu.shape[:-2]
        n = batch.numel()
        d = self.encoder.d_model
        flat_imu = imu.reshape(n, *imu.shape[-2:])
        flat_ctx = context.reshape(n, context.shape[-1])
        flat_mask = None if imu_mask is None else imu_mask.reshape(n, imu_mask.shape[-1]).bool()
        state = None
        if state_h is not None and state_c is not None:
            h = state_h.reshape(n, 1, d)
            c = state_c.reshape(n, 1, d)
            if is_init is not None:
                # A new episode must not inherit the previous one's memory.
                keep = ~is_init.reshape(n, 1, 1).bool()
                h = h * keep
                c = c * keep
            state = (h.transpose(0, 1).contiguous(), c.transpose(0, 1).contiguous())
        out = self.encoder(flat_imu, flat_ctx, flat_mask, state)
        h_n, c_n = out.state
        results = {
            "bias": out.bias.reshape(*batch, out.bias.shape[-1]),
            "policy_obs": out.policy_obs.reshape(*batch, out.policy_obs.shape[-1]),
            "state_h": h_n.transpose(0, 1).reshape(*batch, 1, d),
            "state_c": c_n.transpose(0, 1).reshape(*batch, 1, d),
        }
        return tuple(results[name] for name in self.outputs)


def encoder_tdmodule(
    encoder: SharedTemporalEncoder,
    in_keys: Sequence[NestedKey] = ENCODER_IN_KEYS,
    out_keys: Sequence[NestedKey] | Mapping[str, NestedKey] = ENCODER_OUT_KEYS,
    is_init_key: NestedKey | None = "is_init",
) -> TensorDictModule:
    """``TensorDictModule`` running the encoder (key convention in the module docstring).

    ``in_keys`` = (imu, imu_mask, context, state_h, state_c) in that order. ``out_keys`` = (bias,
    policy_obs, next_state_h, next_state_c) in that order (``"_"`` skips one), or a mapping from a
    subset of ``ENCODER_OUTPUTS`` names to keys, e.g. ``{"policy_obs": "policy_obs"}``. Missing
    inputs (mask, state, ``is_init_key``) are allowed: no mask = all valid, no state = zeros.
    """
    if len(in_keys) != 5:
        raise ValueError(f"encoder_tdmodule expects 5 in_keys, got {list(in_keys)}")
    if isinstance(out_keys, Mapping):
        outputs, keys = tuple(out_keys.keys()), list(out_keys.values())
    else:
        if len(out_keys) != 4:
            raise ValueError(f"encoder_tdmodule expects 4 out_keys, got {list(out_keys)}")
        outputs, keys = ENCODER_OUTPUTS, list(out_keys)
    names = ("imu", "imu_mask", "context", "state_h", "state_c")
    kwargs: dict[str, NestedKey] = dict(zip(names, in_keys, strict=True))
    if is_init_key is not None:
        kwargs["is_init"] = is_init_key
    return TensorDictModule(EncoderAdapter(encoder, outputs), in_keys=kwargs, out_keys=keys)


def encoder_primer(
    encoder: SharedTemporalEncoder,
    keys: tuple[NestedKey, NestedKey] = ("recurrent_state_h", "recurrent_state_c"),
) -> TensorDictPrimer:
    """Environment transform that creates zero recurrent states of shape (*batch, 1, d_model)."""
    shape = (1, encoder.d_model)
    return TensorDictPrimer(
        {keys[0]: Unbounded(shape=shape), keys[1]: Unbounded(shape=shape)}, expand_specs=True
    )


def sac_actor_tdmodule(
    actor: SacActor,
    action_spec: Bounded,
    in_keys: Sequence[NestedKey] = ("observation",),
    *,
    return_log_prob: bool = False,
) -> ProbabilisticActor:
    """``ProbabilisticActor`` reading ``"observation"`` and writing a ``TanhNormal`` ``"action"``.

    The module writes ``"loc"``/``"scale"``; the ``TanhNormal`` takes its ``low``/``high`` from
    ``action_spec.space`` so every sample lies inside the spec's bounds. The deterministic (eval)
    action is the distribution's ``deterministic_sample`` (the squashed location).
    """
    module = TensorDictModule(actor, in_keys=list(in_keys), out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=return_log_prob,
        default_interaction_type=InteractionType.DETERMINISTIC,
    )


def sac_qvalue_tdmodule(
    critic: QCritic, in_keys: Sequence[NestedKey] = ("observation", "action")
) -> ValueOperator:
    """``ValueOperator`` writing ``"state_action_value"`` (..., 1); give it to ``SACLoss``."""
    return ValueOperator(critic, in_keys=list(in_keys))


def sac_twin_qvalue_tdmodules(
    twin: TwinQCritic, in_keys: Sequence[NestedKey] = ("observation", "action")
) -> list[ValueOperator]:
    """The twin's two critics as ``ValueOperator``s, for ``SACLoss(qvalue_network=[q1, q2])``."""
    return [sac_qvalue_tdmodule(twin.q1, in_keys), sac_qvalue_tdmodule(twin.q2, in_keys)]


class _BranchValues(nn.Module):
    # Both branch values plus the "state_value" ClipPPOLoss reads: their stack (..., 2) for
    # per-branch rewards, or their sum (..., 1) for the summed reward r^kf + r^lc.
    def __init__(self, heads: ValueHeads, stack: bool) -> None:
        super().__init__()
        self.heads = heads
        self.stack = stack

    def forward(self, policy_obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        v_kf, v_lc = self.heads(policy_obs)
        joint = torch.cat([v_kf, v_lc], dim=-1) if self.stack else v_kf + v_lc
        return v_kf, v_lc, joint


#: The logit of a masked Bernoulli head (``ppo_actor_tdmodule``'s ``mask_key``): "no".
MASKED_LOGIT = -10.0


class _MaskedLogits(nn.Module):
    # the two heads' logits, each replaced by MASKED_LOGIT where its mask column is False
    def forward(self, kf: Tensor, lc: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
        m = mask.bool()
        off = torch.full_like(kf, MASKED_LOGIT)
        return torch.where(m[..., 0:1], kf, off), torch.where(m[..., 1:2], lc, off)


def ppo_actor_tdmodule(
    encoder: SharedTemporalEncoder,
    heads: BernoulliHeads,
    *,
    in_keys: Sequence[NestedKey] = ENCODER_IN_KEYS,
    out_keys: Sequence[NestedKey] = ENCODER_OUT_KEYS,
    names: tuple[str, str] = BERNOULLI_ACTIONS,
    action_key: str = "action",
    return_log_prob: bool = True,
    mask_key: NestedKey | None = None,
) -> ProbabilisticActor:
    """Multitask PPO policy: encoder -> ``BernoulliHeads`` -> ``CompositeDistribution``.

    ``mask_key``: an entry (..., 2) bool saying, per step, whether the keyframe / loop head
    decides there; where it is False the head's logit is replaced by the constant
    :data:`MASKED_LOGIT` (p ≈ 5e-5, no gradient), so that a step decided by someone else (a
    forced decision) adds nothing to the PPO ratio, the entropy or the heads' gradients — it is
    not trained on as the policy's. (Not 0: a Bernoulli's mode at p = 0.5 is NaN in torch.)

    Writes ``bias`` / ``policy_obs`` / next recurrent state (encoder), the logits at
    ``("params", name, "logits")`` (..., 1), and the float 0/1 actions at ``(action_key, name)``
    (..., 1) with names ("keyframe", "loop"); with ``return_log_prob`` their log-probs at
    ``(action_key, name + "_log_prob")`` (non-aggregated, see ``bernoulli_composite_kwargs``).
    The default interaction is the mode (p >= 0.5); the paper's deployment thresholds (0.85 for
    the keyframe, tau for the loop) are applied to sigmoid(logits) by the caller.
    """
    head_module = TensorDictModule(
        heads,
        in_keys=[out_keys[1]],
        out_keys=[("params", names[0], "logits"), ("params", names[1], "logits")],
    )
    modules: list[TensorDictModule] = [encoder_tdmodule(encoder, in_keys, out_keys), head_module]
    if mask_key is not None:
        logits = [("params", names[0], "logits"), ("params", names[1], "logits")]
        modules.append(
            TensorDictModule(_MaskedLogits(), in_keys=[*logits, mask_key], out_keys=logits)
        )
    backbone = TensorDictSequential(*modules)
    return ProbabilisticActor(
        backbone,
        in_keys=["params"],
        distribution_class=CompositeDistribution,
        distribution_kwargs=bernoulli_composite_kwargs(names, action_key),
        return_log_prob=return_log_prob,
        default_interaction_type=InteractionType.MODE,
    )


def ppo_value_tdmodule(
    encoder: SharedTemporalEncoder,
    value_heads: ValueHeads,
    *,
    in_keys: Sequence[NestedKey] = ENCODER_IN_KEYS,
    policy_obs_key: NestedKey = "policy_obs",
    value_key: NestedKey = "state_value",
    stack: bool = True,
) -> TensorDictSequential:
    """Critic for the multitask PPO: encoder -> ``ValueHeads`` (separate V^kf and V^lc).

    Writes ``"keyframe_value"``, ``"loop_value"`` (..., 1) and ``value_key``. With ``stack`` (the
    paper's separate value functions) ``value_key`` is [V_kf, V_lc] (..., 2): give GAE the reward
    [r^kf, r^lc] (..., 2) and done/terminated expanded to (..., 2) (GAE wants one shape), so each
    value learns its own return and the advantages are per branch (normalise with
    ``normalize_advantage_exclude_dims=(-1,)``); ``ClipPPOLoss`` multiplies both by the joint
    ratio. With ``stack=False`` it is V_kf + V_lc (..., 1), for the summed reward. Pass the actor's
    encoder to share it (the critic loss then also shapes it) or a second instance to keep the
    critic apart. No recurrent state is written. ``nn.LSTM`` has no ``vmap`` batching rule, so
    build GAE with ``deactivate_vmap=True`` (or ``shifted=True``): its default vmaps the critic
    over (root, "next").
    """
    enc = encoder_tdmodule(encoder, in_keys, {"policy_obs": policy_obs_key})
    values = ValueOperator(
        _BranchValues(value_heads, stack),
        in_keys=[policy_obs_key],
        out_keys=["keyframe_value", "loop_value", value_key],
    )
    return TensorDictSequential(enc, values)


#: The encoder inputs of a controller that does not carry the LSTM state across decisions (SAC's
#: replay buffer samples transitions out of order): the IMU window and the context only.
WINDOW_IN_KEYS: tuple[NestedKey, ...] = ("imu", "imu_mask", "context", "_no_state_h", "_no_state_c")


def ppo_gaussian_actor_tdmodule(
    encoder: SharedTemporalEncoder,
    head: GaussianHead,
    action_spec: Bounded,
    *,
    in_keys: Sequence[NestedKey] = ENCODER_IN_KEYS,
    out_keys: Sequence[NestedKey] = ENCODER_OUT_KEYS,
    return_log_prob: bool = True,
) -> ProbabilisticActor:
    """PPO policy for continuous actions: encoder -> ``GaussianHead`` -> ``TanhNormal`` inside
    ``action_spec``'s bounds, writing ``"action"`` and (``return_log_prob``) its log-prob; the
    encoder's outputs and next recurrent state as :func:`ppo_actor_tdmodule`. The default
    interaction is the deterministic action (the squashed location)."""
    head_module = TensorDictModule(head, in_keys=[out_keys[1]], out_keys=["loc", "scale"])
    backbone = TensorDictSequential(encoder_tdmodule(encoder, in_keys, out_keys), head_module)
    return ProbabilisticActor(
        backbone,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=return_log_prob,
        default_interaction_type=InteractionType.DETERMINISTIC,
    )


def ppo_scalar_value_tdmodule(
    encoder: SharedTemporalEncoder,
    value_head: ScalarValueHead,
    *,
    in_keys: Sequence[NestedKey] = ENCODER_IN_KEYS,
    value_key: NestedKey = "state_value",
) -> TensorDictSequential:
    """Critic V(s) (..., 1) at ``value_key`` on the shared encoder, for one reward (PPO on the
    race env); as :func:`ppo_value_tdmodule`, it writes no recurrent state."""
    enc = encoder_tdmodule(encoder, in_keys, {"policy_obs": "policy_obs"})
    return TensorDictSequential(
        enc, ValueOperator(value_head, in_keys=["policy_obs"], out_keys=[value_key])
    )


def sac_encoder_actor_tdmodule(
    encoder: SharedTemporalEncoder,
    actor: SacActor,
    action_spec: Bounded,
    *,
    return_log_prob: bool = False,
) -> ProbabilisticActor:
    """SAC's actor on the shared encoder: encoder (IMU window + context, from a zero LSTM state
    at every decision) -> ``policy_obs`` -> ``SacActor`` -> ``TanhNormal`` ``"action"`` inside
    ``action_spec``'s bounds (as :func:`sac_actor_tdmodule`)."""
    enc = encoder_tdmodule(encoder, WINDOW_IN_KEYS, {"policy_obs": "policy_obs"}, is_init_key=None)
    head = TensorDictModule(actor, in_keys=["policy_obs"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        TensorDictSequential(enc, head),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=return_log_prob,
        default_interaction_type=InteractionType.DETERMINISTIC,
    )


def sac_encoder_qvalue_tdmodule(
    encoder: SharedTemporalEncoder, critic: QCritic
) -> TensorDictSequential:
    """One SAC critic on its own encoder: encoder (as :func:`sac_encoder_actor_tdmodule`) ->
    ``"q_features"`` -> ``QCritic(q_features, action)`` -> ``"state_action_value"``. Give
    ``SACLoss`` two of them (independent encoders) with ``deactivate_vmap=True``: ``nn.LSTM``
    has no ``vmap`` batching rule."""
    enc = encoder_tdmodule(encoder, WINDOW_IN_KEYS, {"policy_obs": "q_features"}, is_init_key=None)
    return TensorDictSequential(enc, ValueOperator(critic, in_keys=["q_features", "action"]))
