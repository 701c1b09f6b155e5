"""Tests of adaptive_slam.modules: SAC nets, temporal encoder, PPO heads, TorchRL wrappers."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import cast

import pytest
import torch
from adaptive_slam.modules import (
    LOG_STD_MAX,
    LOG_STD_MIN,
    BernoulliHeads,
    QCritic,
    SacActor,
    SharedTemporalEncoder,
    SpectralMLP,
    TwinQCritic,
    ValueHeads,
    encoder_primer,
    encoder_tdmodule,
    make_bernoulli_composite,
    ppo_actor_tdmodule,
    ppo_value_tdmodule,
    sac_actor_tdmodule,
    sac_qvalue_tdmodule,
    sac_twin_qvalue_tdmodules,
)
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_composite_lp_aggregate, set_interaction_type
from torch import nn
from torch.nn.utils import parametrize
from torch.nn.utils.parametrizations import _SpectralNorm
from torchrl.data import Bounded
from torchrl.objectives import ClipPPOLoss, SACLoss
from torchrl.objectives.value import GAE

IMU_DIM, CTX_DIM = 6, 11
ATOL = 1e-6


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    # The nets are tiny: intra-op threads only add spin-wait contention on a shared CI machine.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _encoder(seed: int = 0, **kwargs: bool) -> SharedTemporalEncoder:
    torch.manual_seed(seed)
    return SharedTemporalEncoder(IMU_DIM, CTX_DIM, **kwargs).eval()


def _inputs(batch: int, steps: int, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(batch, steps, IMU_DIM, generator=g), torch.randn(batch, CTX_DIM, generator=g)


def _close(a: torch.Tensor, b: torch.Tensor, atol: float = ATOL) -> bool:
    return torch.allclose(a, b, atol=atol, rtol=0.0)


# --------------------------------------------------------------------------- encoder


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("steps", [1, 7, 20])
@pytest.mark.parametrize("masked", [False, True])
def test_encoder_shapes(batch: int, steps: int, masked: bool) -> None:
    enc = _encoder()
    imu, ctx = _inputs(batch, steps)
    mask = None
    if masked:
        mask = torch.rand(batch, steps, generator=torch.Generator().manual_seed(2)) > 0.3
    out = enc(imu, ctx, mask)
    assert out.bias.shape == (batch, 6)
    assert out.policy_obs.shape == (batch, 64)
    assert out.state[0].shape == out.state[1].shape == (1, batch, 64)
    assert out.sequence.shape == (batch, steps + 1, 64)
    for t in (out.bias, out.policy_obs, out.sequence, *out.state):
        assert torch.isfinite(t).all()
    # The readouts are the affine maps of the documented positions.
    assert _close(out.policy_obs, enc.policy_readout(out.sequence[:, steps]))
    assert _close(out.bias, enc.bias_head(out.sequence[:, steps - 1]))


@pytest.mark.parametrize("imu_attends_context", [False, True])
@pytest.mark.parametrize("masked", [False, True])
def test_encoder_causal_in_imu(imu_attends_context: bool, masked: bool) -> None:
    enc = _encoder(imu_attends_context=imu_attends_context)
    steps = 9
    imu, ctx = _inputs(2, steps)
    mask = None
    if masked:
        mask = torch.ones(2, steps, dtype=torch.bool)
        mask[0, 1] = mask[1, 6] = False
    ref = enc(imu, ctx, mask).sequence
    for j in range(steps):
        bumped = imu.clone()
        bumped[:, j] += 3.0
        seq = enc(bumped, ctx, mask).sequence
        assert _close(seq[:, :j], ref[:, :j]), f"IMU token {j} leaked into earlier positions"
        if not masked:
            assert not _close(seq[:, j:], ref[:, j:])  # ... and it does reach its own position on


def test_encoder_context_causality_switch() -> None:
    steps = 7
    imu, ctx = _inputs(2, steps)
    other_ctx = ctx + 1.0
    strict = _encoder(imu_attends_context=False)
    a, b = strict(imu, ctx).sequence, strict(imu, other_ctx).sequence
    assert _close(a[:, :steps], b[:, :steps])  # no IMU position sees the context token
    assert not _close(a[:, steps], b[:, steps])
    mutual = _encoder(imu_attends_context=True)
    a, b = mutual(imu, ctx).sequence, mutual(imu, other_ctx).sequence
    assert not _close(a[:, 0], b[:, 0])  # documented: IMU tokens attend to the current context


def test_masked_entries_do_not_matter() -> None:
    enc = _encoder()
    imu, ctx = _inputs(3, 12)
    mask = torch.ones(3, 12, dtype=torch.bool)
    mask[0, [0, 4, 5]] = False  # leading and interior gaps
    mask[1, 9:] = False  # trailing gap
    mask[2, ::2] = False  # every other sample
    ref = enc(imu, ctx, mask)
    for row in range(3):  # rows of different lengths (packed LSTM) == each row alone (unpacked)
        alone = enc(imu[row : row + 1], ctx[row : row + 1], mask[row : row + 1])
        assert _close(alone.sequence, ref.sequence[row : row + 1])
        assert _close(alone.state[1], ref.state[1][:, row : row + 1])
    for fill in (torch.randn_like(imu) * 100.0, torch.full_like(imu, float("nan"))):
        changed = torch.where(mask.unsqueeze(-1), imu, fill)
        out = enc(changed, ctx, mask)
        assert _close(out.bias, ref.bias)
        assert _close(out.policy_obs, ref.policy_obs)
        assert _close(out.state[0], ref.state[0]) and _close(out.state[1], ref.state[1])
        assert _close(out.sequence, ref.sequence)


def test_masking_equals_deleting_and_holds_state() -> None:
    enc = _encoder()
    imu, ctx = _inputs(1, 10)
    h0 = torch.randn(1, 1, 64) * 0.3
    state = (h0, torch.randn(1, 1, 64) * 0.3)
    mask = torch.ones(1, 10, dtype=torch.bool)
    mask[0, [2, 3, 9]] = False
    masked = enc(imu, ctx, mask, state)
    deleted = enc(imu[:, mask[0]], ctx, None, state)
    assert _close(masked.policy_obs, deleted.policy_obs)
    assert _close(masked.bias, deleted.bias)  # last VALID position (8), not position 9
    assert _close(masked.state[0], deleted.state[0]) and _close(masked.state[1], deleted.state[1])
    # A missing sample holds the LSTM output of the last valid one before it.
    assert _close(masked.sequence[:, 2], masked.sequence[:, 1])
    assert _close(masked.sequence[:, 3], masked.sequence[:, 1])
    assert _close(masked.sequence[:, 9], masked.sequence[:, 8])


def test_all_true_mask_equals_no_mask() -> None:
    enc = _encoder()
    imu, ctx = _inputs(3, 7)
    a = enc(imu, ctx)
    b = enc(imu, ctx, torch.ones(3, 7, dtype=torch.bool))
    assert _close(a.sequence, b.sequence) and _close(a.bias, b.bias)


def test_fully_masked_window_is_finite() -> None:
    enc = _encoder().train()
    imu, ctx = _inputs(2, 5)
    mask = torch.zeros(2, 5, dtype=torch.bool)
    mask[1, 2] = True  # one row empty, one row with a single sample
    state = enc.init_state(2)
    out = enc(imu.requires_grad_(), ctx, mask, state)
    for t in (out.bias, out.policy_obs, out.sequence, *out.state):
        assert torch.isfinite(t).all()
    (out.bias.sum() + out.policy_obs.sum() + out.state[0].sum()).backward()
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in enc.parameters())
    assert imu.grad is not None and torch.isfinite(imu.grad).all()
    assert (imu.grad[0] == 0).all()  # masked samples get no gradient
    # The empty row sees only its context token: same as a window with no IMU samples at all, and
    # its bias is the readout of the held (carried) state.
    empty = enc(imu[:1, :0].detach(), ctx[:1], None, (state[0][:, :1], state[1][:, :1]))
    assert _close(out.policy_obs[:1], empty.policy_obs)
    assert _close(out.bias[0], enc.bias_head(state[0][0, 0]))


def test_state_none_equals_zero_and_state_matters() -> None:
    enc = _encoder()
    imu, ctx = _inputs(3, 7)
    first = enc(imu, ctx, state=None)
    zero = enc(imu, ctx, state=enc.init_state(3))
    assert _close(first.sequence, zero.sequence) and _close(first.state[0], zero.state[0])
    imu2, ctx2 = _inputs(3, 7, seed=5)
    carried = enc(imu2, ctx2, state=first.state)
    fresh = enc(imu2, ctx2, state=None)
    assert not _close(carried.policy_obs, fresh.policy_obs)
    assert not _close(carried.bias, fresh.bias)
    assert not _close(carried.state[0], first.state[0])
    # Carrying is deterministic: the same stream replayed gives the same outputs.
    again = enc(imu2, ctx2, state=enc(imu, ctx).state)
    assert _close(again.policy_obs, carried.policy_obs)


def test_residual_norm_switch() -> None:
    enc = _encoder(residual_norm=True)
    imu, ctx = _inputs(2, 6)
    out = enc(imu, ctx)
    assert isinstance(enc.attn_norm, nn.LayerNorm) and torch.isfinite(out.sequence).all()


# --------------------------------------------------------------------------- SAC


def _spectral_layers(module: nn.Module) -> list[nn.Linear]:
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


@pytest.mark.parametrize("vmap_safe", [True, False])
def test_spectral_norm_on_every_layer(vmap_safe: bool) -> None:
    torch.manual_seed(0)
    nets = [
        SpectralMLP(9, 3, vmap_safe=vmap_safe),
        SacActor(9, 3, vmap_safe=vmap_safe),
        QCritic(9, 3, vmap_safe=vmap_safe),
    ]
    x, a = torch.randn(16, 9), torch.randn(16, 3)
    for net in nets:
        net.train()
        layers = _spectral_layers(net)
        assert len(layers) == 3  # two hidden layers and the output layer
        for layer in layers:
            assert parametrize.is_parametrized(layer, "weight")
            plist = cast(nn.ModuleDict, layer.parametrizations)["weight"]
            sn = cast(nn.ModuleList, plist)[0]
            assert isinstance(sn, _SpectralNorm)
            assert vmap_safe or type(sn) is _SpectralNorm  # the stock torch parametrisation
        for _ in range(30):  # power iteration advances once per forward in train mode
            net(x, a) if isinstance(net, QCritic) else net(x)
        for layer in layers:
            sigma = torch.linalg.matrix_norm(layer.weight.detach(), ord=2)
            assert sigma <= 1.0 + 1e-3, f"largest singular value {sigma.item()}"


def test_sac_shapes_with_leading_dims() -> None:
    torch.manual_seed(0)
    # eval: in train mode each forward advances the power iteration and so moves the weights.
    actor, critic, twin = SacActor(5, 2).eval(), QCritic(5, 2).eval(), TwinQCritic(5, 2).eval()
    obs, act = torch.randn(4, 3, 5) * 50.0, torch.rand(4, 3, 2)
    loc, scale = actor(obs)
    assert loc.shape == scale.shape == (4, 3, 2)
    assert (scale >= math.exp(LOG_STD_MIN) - 1e-7).all()
    assert (scale <= math.exp(LOG_STD_MAX) + 1e-5).all()
    assert critic(obs, act).shape == (4, 3, 1)
    assert critic(obs[:1], act).shape == (4, 3, 1)  # leading dims broadcast
    q1, q2 = twin(obs, act)
    assert q1.shape == q2.shape == (4, 3, 1) and not _close(q1, q2)
    assert _close(twin.min_q(obs, act), torch.minimum(q1, q2))


def test_tanh_normal_samples_inside_bounds() -> None:
    torch.manual_seed(0)
    spec = Bounded(low=torch.tensor([-0.5, 0.0, 1.0]), high=torch.tensor([0.5, 2.0, 1.2]))
    policy = sac_actor_tdmodule(SacActor(4, 3), spec, return_log_prob=True)
    td = TensorDict({"observation": torch.randn(512, 4) * 10.0}, [512])
    with set_interaction_type(InteractionType.RANDOM):
        out = policy(td)
    action = out["action"]
    assert action.shape == (512, 3)
    assert (action >= spec.space.low).all() and (action <= spec.space.high).all()
    assert torch.isfinite(out["action_log_prob"]).all()
    det = policy(TensorDict({"observation": torch.randn(8, 4)}, [8]))["action"]
    assert spec.is_in(det)


@pytest.mark.parametrize("twin", [True, False])
def test_sac_loss_runs_with_spectral_norm(twin: bool) -> None:
    torch.manual_seed(0)
    spec = Bounded(low=-1.0, high=1.0, shape=(2,))
    actor = sac_actor_tdmodule(SacActor(3, 2, hidden=(32, 32)), spec)
    if twin:
        qnets = sac_twin_qvalue_tdmodules(TwinQCritic(3, 2, hidden=(32, 32)))
        loss = SACLoss(actor, qnets, num_qvalue_nets=2, action_spec=spec)
    else:
        qnet = sac_qvalue_tdmodule(QCritic(3, 2, hidden=(32, 32)))
        loss = SACLoss(actor, qnet, num_qvalue_nets=2, action_spec=spec)
    b = 8
    td = TensorDict(
        {
            "observation": torch.randn(b, 3),
            "action": torch.rand(b, 2) * 2 - 1,
            "next": {
                "observation": torch.randn(b, 3),
                "reward": torch.randn(b, 1),
                "done": torch.zeros(b, 1, dtype=torch.bool),
                "terminated": torch.zeros(b, 1, dtype=torch.bool),
            },
        },
        [b],
    )
    out = loss(td)
    total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
    assert torch.isfinite(total)
    total.backward()
    grads = [p.grad for p in loss.qvalue_network_params.values(True, True) if p.requires_grad]
    assert grads and all(g is not None and torch.isfinite(g).all() for g in grads)


# --------------------------------------------------------------------------- PPO heads


def _ppo_batch(batch: int, steps: int) -> TensorDict:
    g = torch.Generator().manual_seed(3)
    return TensorDict(
        {
            "imu": torch.randn(batch, steps, IMU_DIM, generator=g),
            "imu_mask": torch.rand(batch, steps, generator=g) > 0.2,
            "context": torch.randn(batch, CTX_DIM, generator=g),
            "recurrent_state_h": torch.randn(batch, 1, 64, generator=g) * 0.1,
            "recurrent_state_c": torch.randn(batch, 1, 64, generator=g) * 0.1,
        },
        [batch],
    )


def test_bernoulli_composite_ppo_loss_trains_both_heads_and_encoder() -> None:
    torch.manual_seed(0)
    with set_composite_lp_aggregate(False):
        enc = SharedTemporalEncoder(IMU_DIM, CTX_DIM)
        heads, values = BernoulliHeads(), ValueHeads()
        actor = ppo_actor_tdmodule(enc, heads)
        critic = ppo_value_tdmodule(enc, values)
        batch = 6
        td = _ppo_batch(batch, 7)
        with torch.no_grad(), set_interaction_type(InteractionType.RANDOM):
            actor(td)
            critic(td)
        for name in ("keyframe", "loop"):
            action = td["action", name]
            assert action.shape == (batch, 1) and ((action == 0) | (action == 1)).all()
            assert td["action", f"{name}_log_prob"].shape == (batch, 1)
            assert td["params", name, "logits"].shape == (batch, 1)
        assert td["bias"].shape == (batch, 6)
        assert td["next", "recurrent_state_h"].shape == (batch, 1, 64)
        assert td["state_value"].shape == (batch, 2)
        td["advantage"] = torch.randn(batch, 2)  # per-branch advantages [A_kf, A_lc]
        td["value_target"] = torch.randn(batch, 2)
        loss = ClipPPOLoss(
            actor,
            critic,
            clip_epsilon=0.2,
            entropy_coeff=0.01,
            loss_critic_type="smooth_l1",
            normalize_advantage=True,
            normalize_advantage_exclude_dims=(-1,),
        )
        assert set(loss.tensor_keys.sample_log_prob) == {
            ("action", "keyframe_log_prob"),
            ("action", "loop_log_prob"),
        }
        out = loss(td)
        total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
        assert total.shape == () and torch.isfinite(total)
        assert set(out["composite_entropy"].keys(True, True)) == {
            ("action", "keyframe_entropy"),
            ("action", "loop_entropy"),
        }
        total.backward()

    def reached(module: nn.Module) -> bool:
        return all(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())

    assert reached(heads.keyframe_head) and reached(heads.loop_head)
    assert reached(values.keyframe_value) and reached(values.loop_value)
    assert reached(enc.imu_embed) and reached(enc.context_embed) and reached(enc.lstm)
    assert reached(enc.policy_readout)
    assert enc.bias_head.weight.grad is None  # the bias head is trained by its own (IMU) loss


def test_make_bernoulli_composite() -> None:
    params = TensorDict(
        {"keyframe": {"logits": torch.zeros(4, 1)}, "loop": {"logits": torch.full((4, 1), 20.0)}},
        [4],
    )
    dist = make_bernoulli_composite(params)
    sample = dist.sample()
    assert sample["action", "keyframe"].shape == (4, 1)
    assert (sample["action", "loop"] == 1).all()
    with set_composite_lp_aggregate(False):
        lp = dist.log_prob(sample)
    assert _close(lp["action", "keyframe_log_prob"], torch.full((4, 1), math.log(0.5)))


def test_gae_per_branch_values() -> None:
    enc = _encoder()
    critic = ppo_value_tdmodule(enc, ValueHeads())
    n_env, horizon, steps = 2, 4, 5

    def obs() -> dict[str, torch.Tensor]:
        return {
            "imu": torch.randn(n_env, horizon, steps, IMU_DIM),
            "imu_mask": torch.rand(n_env, horizon, steps) > 0.2,
            "context": torch.randn(n_env, horizon, CTX_DIM),
        }

    flags = torch.zeros(n_env, horizon, 2, dtype=torch.bool)
    td = TensorDict(
        {
            **obs(),
            "next": {**obs(), "reward": torch.randn(n_env, horizon, 2), "done": flags},
        },
        [n_env, horizon],
    )
    td["next", "terminated"] = flags.clone()
    GAE(gamma=0.99, lmbda=0.95, value_network=critic, deactivate_vmap=True)(td)
    assert td["advantage"].shape == td["value_target"].shape == (n_env, horizon, 2)
    joint = ppo_value_tdmodule(enc, ValueHeads(), stack=False)(td.clone())
    assert joint["state_value"].shape == (n_env, horizon, 1)


# --------------------------------------------------------------------------- wrappers


def test_encoder_tdmodule_leading_dims_and_state_keys() -> None:
    enc = _encoder()
    module = encoder_tdmodule(enc)
    imu = torch.randn(2, 3, 7, IMU_DIM)
    ctx = torch.randn(2, 3, CTX_DIM)
    td = TensorDict({"imu": imu, "context": ctx}, [2, 3])  # no mask, no state: first step
    module(td)
    assert td["bias"].shape == (2, 3, 6) and td["policy_obs"].shape == (2, 3, 64)
    h1 = td["next", "recurrent_state_h"]
    assert h1.shape == td["next", "recurrent_state_c"].shape == (2, 3, 1, 64)
    direct = enc(imu.reshape(6, 7, IMU_DIM), ctx.reshape(6, CTX_DIM))
    assert _close(td["policy_obs"].reshape(6, 64), direct.policy_obs)
    assert _close(h1.reshape(6, 64), direct.state[0][0])
    # Second step: the state comes from the root keys (after step_mdp), is_init resets rows.
    td2 = TensorDict(
        {
            "imu": imu,
            "context": ctx,
            "imu_mask": torch.ones(2, 3, 7, dtype=torch.bool),
            "recurrent_state_h": h1,
            "recurrent_state_c": td["next", "recurrent_state_c"],
            "is_init": torch.tensor([[True, False, False], [False, False, True]]).unsqueeze(-1),
        },
        [2, 3],
    )
    module(td2)
    direct2 = enc(imu.reshape(6, 7, IMU_DIM), ctx.reshape(6, CTX_DIM), state=direct.state)
    reset = td2["is_init"].reshape(6)
    got = td2["policy_obs"].reshape(6, 64)
    assert _close(got[reset], direct.policy_obs[reset])  # reset rows == fresh start
    assert _close(got[~reset], direct2.policy_obs[~reset])  # others carried the state
    primer = encoder_primer(enc)
    assert primer.primers["recurrent_state_h"].shape[-2:] == (1, 64)


def test_same_seed_same_init() -> None:
    def build() -> list[nn.Module]:
        torch.manual_seed(123)
        return [
            SharedTemporalEncoder(IMU_DIM, CTX_DIM),
            BernoulliHeads(),
            ValueHeads(),
            SacActor(4, 2),
            TwinQCritic(4, 2),
        ]

    for a, b in zip(build(), build(), strict=True):
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys()
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
