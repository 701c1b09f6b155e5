"""TorchRL's SAC loss for the paper's spectrally normalised MLPs, in plain torch.

:class:`PlainSacLoss` computes what ``torchrl.objectives.SACLoss`` (version 2: no value network,
twin critics given as a list, automatic temperature) computes for ``OnlineSacTrainer``'s
networks — ``SacActor`` under a ``TanhNormal`` and two ``QCritic``s, every linear layer
spectrally normalised — reading and writing the *same* tensors that the ``SACLoss`` holds
(parameters, spectral-norm power-iteration vectors ``_u``/``_v``, target copies, ``log_alpha``),
so that optimisers, ``SoftUpdate``, checkpoints and the acting actor see no difference. It skips
what costs time there and adds nothing to the math: the tensordict plumbing, the ``vmap`` over the
twin critics (here each twin's own matrix products, on views of the stacked weights) and the
distribution objects. It assumes what ``modules/sac.py`` builds (one power-iteration step per
forward pass, ε = 1e-12, ``SpectralMLP`` layer names) and refuses a loss that differs.

The math, step by step and in ``SACLoss.forward``'s order (the order matters: every forward pass
of a spectrally normalised layer in train mode advances its power iteration by one step, in
place, and the two action samples draw from torch's global RNG in this order):

1. target (no grad): the actor on s' (actor power iteration, sample a' ~ π(s'), log π(a'|s')),
   the target critics on (s', a') (target power iteration);
   y = r + γ (1 − terminated) · min_i (Q̄_i(s', a') − α log π(a'|s'));
2. critic loss: Σ_i ℓ(Q_i(s, a), y), averaged over the batch (critic power iteration; ℓ is
   ``loss_function``: ``"l2"`` squared error, ``"l1"``, ``"smooth_l1"``);
3. actor loss: the actor on s (second actor power iteration, ã ~ π(s) reparameterised), the
   critics with *detached* weights (second critic power iteration):
   mean(α log π(ã|s) − min_i Q_i(s, ã));
4. temperature loss: mean(−log α · (log π(ã|s) + target entropy)), log π detached;

α = exp(log α) is detached everywhere but in 4. A spectrally normalised weight is
W / (uᵀ W v) after one power-iteration step u ← normalise(W v), v ← normalise(Wᵀ u), done under
no-grad; the target critics' weights and biases follow the critics by Polyak averaging
(``SoftUpdate``), their ``_u``/``_v`` only by their own power iteration, as in TorchRL.
``tests/test_sac_speed_equivalence.py`` checks the losses, every gradient, the power-iteration
vectors and the targets after several steps against ``SACLoss`` on the same batches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from adaptive_slam.modules import LOG_STD_MAX, LOG_STD_MIN
from torch import Tensor
from torch.nn.utils.parametrizations import _SpectralNorm
from torchrl.modules.distributions.utils import safetanh_noeps
from torchrl.objectives import SACLoss, SoftUpdate

__all__ = ["PlainSacLoss", "SacLosses"]

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))
_LOG2 = math.log(2.0)


@dataclass
class _Layer:
    """One spectrally normalised linear layer (stacked over the twin critics: leading dim 2)."""

    weight: Tensor  # the parametrisation's "original": (out, in) or (2, out, in)
    bias: Tensor  # (out,) or (2, out)
    u: Tensor  # power-iteration vectors, updated in place: (out,) / (in,), or stacked
    v: Tensor
    eps: float = 1e-12
    # (W, u, v) per network, detached views of the tensors above (the power iteration's operands)
    views: list[tuple[Tensor, Tensor, Tensor]] = field(default_factory=list)

    # the power iteration's W v and Wᵀ u (shaped as u and v), and their per-network rows
    wv: Tensor = field(init=False)
    wtu: Tensor = field(init=False)
    wv_rows: list[Tensor] = field(default_factory=list)
    wtu_rows: list[Tensor] = field(default_factory=list)

    def __post_init__(self) -> None:
        w = self.weight.detach()
        self.wv, self.wtu = torch.empty_like(self.u), torch.empty_like(self.v)
        if w.dim() == 2:
            self.views = [(w, self.u, self.v)]
            self.wv_rows, self.wtu_rows = [self.wv], [self.wtu]
        else:
            self.views = [(w[i], self.u[i], self.v[i]) for i in range(w.shape[0])]
            self.wv_rows, self.wtu_rows = list(self.wv.unbind(0)), list(self.wtu.unbind(0))


@dataclass
class SacLosses:
    """The four outputs of one loss evaluation (the losses keep their graphs)."""

    loss_actor: Tensor
    loss_qvalue: Tensor
    loss_alpha: Tensor
    alpha: Tensor
    entropy: Tensor


def _layers(params: object, prefix: tuple[str, ...]) -> list[_Layer]:
    """The linear layers of a ``SpectralMLP`` (``net.net.<i>``) from a loss' parameter tree."""
    get = params.get  # type: ignore[attr-defined]
    layers: list[_Layer] = []
    i = 0
    while True:
        base = (*prefix, "net", "net", str(i))
        bias = get((*base, "bias"), None)
        if bias is None:
            break
        sn = (*base, "parametrizations", "weight")
        layers.append(
            _Layer(
                weight=get((*sn, "original")),
                bias=bias,
                u=get((*sn, "0", "_u")),
                v=get((*sn, "0", "_v")),
            )
        )
        i += 2  # Linear, activation, Linear, ... (SpectralMLP's Sequential)
    if not layers:
        raise ValueError(f"no spectrally normalised MLP under {prefix} in the SACLoss parameters")
    return layers


def _power_iteration(layer: _Layer) -> Tensor:
    """One step of torch's spectral-norm power iteration, in place: u ← normalise(W v),
    v ← normalise(Wᵀ u), per network (a matrix-vector product per twin is several times faster
    than one batched product on a CPU; the twins' vectors are normalised together). Returns
    uᵀ W v for the new u, v, computed as (Wᵀ u)·v (no gradient)."""
    with torch.no_grad():
        for (w, _, v), out in zip(layer.views, layer.wv_rows, strict=True):
            torch.mv(w, v, out=out)
        F.normalize(layer.wv, dim=-1, eps=layer.eps, out=layer.u)
        for (w, u, _), out in zip(layer.views, layer.wtu_rows, strict=True):
            torch.mv(w.t(), u, out=out)
        F.normalize(layer.wtu, dim=-1, eps=layer.eps, out=layer.v)
        return (layer.wtu * layer.v).sum(-1)


def _normalised_weight(layer: _Layer, detach: bool) -> Tensor:
    """One power-iteration step, then W / (uᵀ W v) — torch's ``spectral_norm`` forward in train
    mode, for one weight or the stacked twin; σ = uᵀ W v is differentiable in W (∂σ/∂W = u vᵀ,
    u and v constants, as in torch) where W needs a gradient."""
    sigma = _power_iteration(layer)
    w = layer.weight.detach() if detach else layer.weight
    if w.requires_grad and torch.is_grad_enabled():
        if w.dim() == 2:
            # as torch does it (the clones keep autograd's saved u, v out of later updates)
            sigma = torch.vdot(layer.u.clone(), torch.mv(w, layer.v.clone()))
        else:
            # both twins at once (the outer product is a new tensor: nothing to clone)
            sigma = (w * (layer.u.unsqueeze(-1) * layer.v.unsqueeze(-2))).sum((-2, -1))
    return w / sigma if w.dim() == 2 else w / sigma[:, None, None]


def _actor_forward(layers: list[_Layer], obs: Tensor) -> tuple[Tensor, Tensor]:
    """``SacActor``: (loc, scale) of the pre-tanh normal."""
    h = obs
    last = len(layers) - 1
    for i, layer in enumerate(layers):
        h = F.linear(h, _normalised_weight(layer, detach=False), layer.bias)
        if i < last:
            h = torch.relu(h)
    loc, raw = h.chunk(2, dim=-1)
    log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(raw) + 1.0)
    return loc, log_std.exp()


def _twin_forward(layers: list[_Layer], x: Tensor, detach: bool = False) -> Tensor:
    """Both ``QCritic``s on the same input x (B, in): Q (2, B). Each twin runs its own
    matrix products on views of the stacked weights (on a CPU two ``addmm`` cost about half of
    one batched ``baddbmm``, backward included)."""
    hs = [x, x]
    last = len(layers) - 1
    for i, layer in enumerate(layers):
        ws = _normalised_weight(layer, detach).unbind(0)
        bs = (layer.bias.detach() if detach else layer.bias).unbind(0)
        hs = [F.linear(h, w, b) for h, w, b in zip(hs, ws, bs, strict=True)]
        if i < last:
            hs = [torch.relu(h) for h in hs]
    return torch.stack(hs).squeeze(-1)


class PlainSacLoss:
    """``SACLoss.forward`` for ``OnlineSacTrainer``'s networks, on ``loss``'s own tensors.

    ``loss``: the trainer's ``SACLoss`` (actor ``SacActor`` + ``TanhNormal`` inside
    ``action_low``/``action_high``, two ``QCritic``s, target critics, ``log_alpha``, a TD(0)
    value estimator with its ``gamma``); ``updater``: its ``SoftUpdate`` (its source/target pairs
    are what :meth:`polyak` averages). Call :meth:`__call__` on a batch of tensors, backpropagate
    the sum of the three losses, step the optimisers, then :meth:`polyak`.
    """

    def __init__(
        self,
        loss: SACLoss,
        updater: SoftUpdate,
        action_low: Tensor,
        action_high: Tensor,
    ) -> None:
        if loss.loss_function not in ("l2", "l1", "smooth_l1"):
            raise ValueError(f"unsupported loss_function {loss.loss_function!r}")
        for net in (loss.actor_network, loss.qvalue_network):
            for module in net.modules():
                if isinstance(module, _SpectralNorm) and (
                    module.n_power_iterations != 1 or module.eps != _Layer.eps
                ):
                    raise ValueError(
                        "PlainSacLoss needs spectral norms with one power iteration and eps "
                        f"{_Layer.eps}, got {module.n_power_iterations} and {module.eps}"
                    )
        self.loss = loss
        self.loss_function = loss.loss_function
        self.actor = _layers(loss.actor_network_params, ("module", "0", "module"))
        self.critics = _layers(loss.qvalue_network_params, ("module",))
        self.targets = _layers(loss.target_qvalue_network_params, ("module",))
        self.log_alpha = loss.log_alpha
        device = self.log_alpha.device
        self.target_entropy = loss.target_entropy.detach().clone().to(device)
        self.gamma = loss.value_estimator.gamma.detach().clone().to(device)
        low = action_low.detach().to(device)
        high = action_high.detach().to(device)
        # TanhNormal adds the affine map to [low, high] only where the bounds are not [-1, 1]
        self.affine = bool((low != -1.0).any() or (high != 1.0).any())
        self.act_loc = (high + low) / 2
        self.act_scale = (high - low) / 2
        self.log_act_scale = self.act_scale.abs().log()
        # SoftUpdate's pairs: the critics' weights and biases (not the power-iteration vectors)
        sources, targets = [], []
        for key, source in updater._sources.items(True, True):
            key = key if isinstance(key, tuple) else (key,)
            sources.append(source.data)
            targets.append(updater._targets.get((f"target_{key[0]}", *key[1:])).data)
        if not sources:
            raise ValueError("the SoftUpdate has no source/target pairs")
        self._polyak_sources, self._polyak_targets = sources, targets
        self.weight = 1 - float(updater.eps)  # SoftUpdate's lerp weight (its tau, as it rounds)

    def _sample(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """``TanhNormal(loc, scale, low, high).rsample_and_log_prob()``: action, log π."""
        loc, scale = _actor_forward(self.actor, obs)
        eps = torch.randn(loc.shape, dtype=loc.dtype, device=loc.device)
        x = loc + eps * scale
        # torchrl's safe tanh: tanh clamped to ±(1 − resolution), gradient (1 − t²) everywhere
        t = safetanh_noeps(x)
        base_lp = -((x - loc) ** 2) / (2 * scale**2) - scale.log() - _LOG_SQRT_2PI
        ladj = 2.0 * (_LOG2 - x - F.softplus(-2.0 * x))
        if self.affine:
            action = self.act_loc + self.act_scale * t
            ladj = ladj + self.log_act_scale.expand_as(ladj)
        else:
            action = t
        return action, base_lp.sum(-1) - ladj.sum(-1)

    def _distance(self, pred: Tensor, target: Tensor) -> Tensor:
        if self.loss_function == "l2":
            return F.mse_loss(pred, target, reduction="none")
        if self.loss_function == "l1":
            return F.l1_loss(pred, target, reduction="none")
        return F.smooth_l1_loss(pred, target, reduction="none")

    def __call__(
        self,
        obs: Tensor,
        action: Tensor,
        next_obs: Tensor,
        reward: Tensor,
        terminated: Tensor,
    ) -> SacLosses:
        """The losses on a batch: obs (B, n), action (B, m), next_obs (B, n), reward (B, 1),
        terminated (B, 1) bool."""
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            next_action, next_log_prob = self._sample(next_obs)
            q_next = _twin_forward(self.targets, torch.cat([next_obs, next_action], -1))
            next_value = (q_next - alpha * next_log_prob).min(0)[0]
            not_terminated = (~terminated).int()
            target = (reward + self.gamma * not_terminated * next_value.unsqueeze(-1)).squeeze(-1)
        pred = _twin_forward(self.critics, torch.cat([obs, action], -1))
        loss_qvalue = self._distance(pred, target.expand_as(pred)).sum(0).mean()
        new_action, log_prob = self._sample(obs)
        q_pi = _twin_forward(self.critics, torch.cat([obs, new_action], -1), detach=True)
        loss_actor = (alpha * log_prob - q_pi.min(0)[0]).mean()
        lp = log_prob.detach()
        loss_alpha = (-self.log_alpha * (lp + self.target_entropy)).mean()
        return SacLosses(loss_actor, loss_qvalue, loss_alpha, alpha, -lp.mean())

    @torch.no_grad()
    def polyak(self) -> None:
        """``SoftUpdate.step()``: target ← target + τ (source − target), on SoftUpdate's pairs."""
        torch._foreach_lerp_(self._polyak_targets, self._polyak_sources, self.weight)
