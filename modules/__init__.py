"""Neural networks as plain, typed ``nn.Module``s (installed as ``adaptive_slam.modules``).

The SAC actor / critics, the shared temporal encoder and its heads (Bernoulli keyframe / loop,
Gaussian, values), and their TensorDict wrappers for TorchRL. Modules here never import Hydra.
"""

from .encoder import EncoderOutput, LSTMState, SharedTemporalEncoder
from .heads import (
    BERNOULLI_ACTIONS,
    BernoulliHeads,
    GaussianHead,
    ImuBiasHead,
    ScalarValueHead,
    ValueHeads,
    bernoulli_composite_kwargs,
    make_bernoulli_composite,
)
from .sac import (
    LOG_STD_MAX,
    LOG_STD_MIN,
    QCritic,
    SacActor,
    SpectralMLP,
    TwinQCritic,
    spectral_linear,
)
from .tdmodules import (
    ENCODER_IN_KEYS,
    ENCODER_OUT_KEYS,
    ENCODER_OUTPUTS,
    EncoderAdapter,
    encoder_primer,
    encoder_tdmodule,
    ppo_actor_tdmodule,
    ppo_gaussian_actor_tdmodule,
    ppo_scalar_value_tdmodule,
    ppo_value_tdmodule,
    sac_actor_tdmodule,
    sac_encoder_actor_tdmodule,
    sac_encoder_qvalue_tdmodule,
    sac_qvalue_tdmodule,
    sac_twin_qvalue_tdmodules,
)

__all__ = [
    "BERNOULLI_ACTIONS",
    "ENCODER_IN_KEYS",
    "ENCODER_OUTPUTS",
    "ENCODER_OUT_KEYS",
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "BernoulliHeads",
    "EncoderAdapter",
    "EncoderOutput",
    "GaussianHead",
    "ImuBiasHead",
    "LSTMState",
    "QCritic",
    "SacActor",
    "ScalarValueHead",
    "SharedTemporalEncoder",
    "SpectralMLP",
    "TwinQCritic",
    "ValueHeads",
    "bernoulli_composite_kwargs",
    "encoder_primer",
    "encoder_tdmodule",
    "make_bernoulli_composite",
    "ppo_actor_tdmodule",
    "ppo_gaussian_actor_tdmodule",
    "ppo_scalar_value_tdmodule",
    "ppo_value_tdmodule",
    "sac_actor_tdmodule",
    "sac_encoder_actor_tdmodule",
    "sac_encoder_qvalue_tdmodule",
    "sac_qvalue_tdmodule",
    "sac_twin_qvalue_tdmodules",
    "spectral_linear",
]
