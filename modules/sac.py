"""SAC actor and critics with spectral normalisation on every linear layer.

The online LiDAR front-end adaptation paper trains SAC (automatic temperature) with an actor and a
critic that are both 2-hidden-layer, 256-unit perceptrons, and applies spectral normalisation to
both "constraining layer-wise operator norms and yielding a tighter Lipschitz bound", which reduces
sensitivity to input perturbations in the online setting. All modules take arbitrary leading batch
dimensions.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils import parametrize
from torch.nn.utils.parametrizations import _SpectralNorm, spectral_norm

__all__ = [
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "QCritic",
    "SacActor",
    "SpectralMLP",
    "TwinQCritic",
    "spectral_linear",
]

# Bounds of the actor's log standard deviation (pre-tanh Gaussian): e^-5 ~ 0.007 keeps the policy
# from collapsing to a point mass (which makes the TanhNormal log-prob blow up), e^2 ~ 7.4 is
# already far past the saturation of tanh, so larger values would only add useless noise.
LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0


class _VmapSafeSpectralNorm(_SpectralNorm):
    """Torch's spectral-norm parametrisation with a power iteration that works under ``vmap``.

    Same buffers (``_u``, ``_v``), initialisation (15 power iterations), forward
    (``W / (u^T W v)``) and state-dict layout as ``torch.nn.utils.parametrizations.spectral_norm``;
    only the in-place buffer update uses ``copy_`` instead of ``out=``. TorchRL's ``SACLoss`` runs
    its twin Q-networks with ``torch.func.vmap`` over stacked parameters, and the stock
    implementation fails there ("Batching rule not implemented for aten::div.out").
    """

    @torch.autograd.no_grad()
    def _power_method(self, weight_mat: Tensor, n_power_iterations: int) -> None:
        # In place (copy_) for the same reason as upstream: the buffers must persist across module
        # replicas and, here, across the stacked parameter tensordict that vmap batches over.
        for _ in range(n_power_iterations):
            self._u.copy_(F.normalize(torch.mv(weight_mat, self._v), dim=0, eps=self.eps))
            self._v.copy_(F.normalize(torch.mv(weight_mat.H, self._u), dim=0, eps=self.eps))


def spectral_linear(
    layer: nn.Linear, n_power_iterations: int = 1, vmap_safe: bool = True
) -> nn.Linear:
    """Register spectral normalisation on ``layer.weight`` and return the layer.

    With ``vmap_safe=False`` this is exactly ``torch.nn.utils.parametrizations.spectral_norm``;
    with ``vmap_safe=True`` (default) the same parametrisation with a ``vmap``-compatible power
    iteration (needed by TorchRL's ``SACLoss``, see ``_VmapSafeSpectralNorm``). The power iteration
    runs once per weight access in train mode, so the normalised weight's largest singular value
    approaches 1 from above as training proceeds (within 1e-3 after ~20 forward passes at 256x256).
    """
    if not vmap_safe:
        spectral_norm(layer, n_power_iterations=n_power_iterations)
    else:
        parametrize.register_parametrization(
            layer, "weight", _VmapSafeSpectralNorm(layer.weight, n_power_iterations, 0, 1e-12)
        )
    return layer


class SpectralMLP(nn.Module):
    """Perceptron whose every linear layer, the output layer included, is spectrally normalised.

    Maps (..., in_dim) to (..., out_dim) through ``len(hidden)`` hidden layers with ``activation``.
    Normalising every layer (not only the hidden ones) is what gives the paper's tighter Lipschitz
    bound: with 1-Lipschitz activations (ReLU) the whole network is 1-Lipschitz in its input, so a
    perturbed observation moves the action / Q-value at most by the size of the perturbation.
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        hidden: Sequence[int] = (256, 256),
        activation: type[nn.Module] = nn.ReLU,
        *,
        n_power_iterations: int = 1,
        vmap_safe: bool = True,
    ) -> None:
        super().__init__()
        dims = [in_dim, *hidden, out_dim]
        layers: list[nn.Module] = []
        for i, (d_in, d_out) in enumerate(zip(dims[:-1], dims[1:], strict=True)):
            layers.append(spectral_linear(nn.Linear(d_in, d_out), n_power_iterations, vmap_safe))
            if i < len(dims) - 2:
                layers.append(activation())
        self.net = nn.Sequential(*layers)

    def linear_layers(self) -> list[nn.Linear]:
        """The spectrally normalised ``nn.Linear`` layers, input to output (for checks/logging)."""
        return [m for m in self.net if isinstance(m, nn.Linear)]

    def forward(self, x: Tensor) -> Tensor:
        """(..., in_dim) -> (..., out_dim)."""
        return self.net(x)


class SacActor(nn.Module):
    """Gaussian policy for a ``TanhNormal``: observation -> (loc, scale) of the pre-tanh normal.

    ``obs`` (..., obs_dim) -> ``loc``, ``scale`` each (..., action_dim). The log-std is squashed
    smoothly into [LOG_STD_MIN, LOG_STD_MAX] = [-5, 2] with a tanh (rather than a hard clamp, whose
    gradient vanishes at the bounds) and ``scale = exp(log_std)`` lies in [6.7e-3, 7.39]. The tanh
    squashing and rescaling to the action bounds is the distribution's job (``TanhNormal``).
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden: Sequence[int] = (256, 256),
        *,
        vmap_safe: bool = True,
    ) -> None:
        super().__init__()
        self.action_dim = action_dim
        self.net = SpectralMLP(obs_dim, 2 * action_dim, hidden, vmap_safe=vmap_safe)

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """(..., obs_dim) -> (loc, scale), each (..., action_dim), scale > 0."""
        loc, raw = self.net(obs).chunk(2, dim=-1)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(raw) + 1.0)
        return loc, log_std.exp()


class QCritic(nn.Module):
    """State-action value Q(s, a): (..., obs_dim), (..., action_dim) -> (..., 1).

    One spectrally normalised MLP on the concatenation [s, a]. This is the module to wrap in a
    ``ValueOperator`` for TorchRL's ``SACLoss``: with one instance and ``num_qvalue_nets=2`` the
    loss itself builds the twin (it stacks two parameter copies, the second re-sampled, and runs
    them with ``vmap``); leading batch dims of ``obs`` and ``action`` are broadcast together.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden: Sequence[int] = (256, 256),
        *,
        vmap_safe: bool = True,
    ) -> None:
        super().__init__()
        self.net = SpectralMLP(obs_dim + action_dim, 1, hidden, vmap_safe=vmap_safe)

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        """(..., obs_dim), (..., action_dim) -> Q (..., 1)."""
        batch = torch.broadcast_shapes(obs.shape[:-1], action.shape[:-1])
        obs = obs.expand(*batch, obs.shape[-1])
        action = action.expand(*batch, action.shape[-1])
        return self.net(torch.cat([obs, action], dim=-1))


class TwinQCritic(nn.Module):
    """Two independently initialised ``QCritic``s (clipped double-Q): (Q1, Q2), each (..., 1).

    ``SACLoss`` does not need this (see ``QCritic``), but passing ``[q1, q2]`` as a list of two
    ``ValueOperator``s (``sac_twin_qvalue_tdmodules``) gives the loss two properly initialised
    networks instead of one copy re-sampled uniformly between the weights' min and max. Also handy
    outside TorchRL: ``min_q`` is the pessimistic target of the soft Bellman backup.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden: Sequence[int] = (256, 256),
        *,
        vmap_safe: bool = True,
    ) -> None:
        super().__init__()
        self.q1 = QCritic(obs_dim, action_dim, hidden, vmap_safe=vmap_safe)
        self.q2 = QCritic(obs_dim, action_dim, hidden, vmap_safe=vmap_safe)

    def forward(self, obs: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """(..., obs_dim), (..., action_dim) -> (Q1, Q2), each (..., 1)."""
        return self.q1(obs, action), self.q2(obs, action)

    def min_q(self, obs: Tensor, action: Tensor) -> Tensor:
        """Elementwise min(Q1, Q2), (..., 1)."""
        q1, q2 = self(obs, action)
        return torch.minimum(q1, q2)
