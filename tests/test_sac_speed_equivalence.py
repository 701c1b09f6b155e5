"""The fast SAC gradient step computes what TorchRL's ``SACLoss`` computes (issue 15 E).

``OnlineSacTrainer._grad_step`` runs :class:`PlainSacLoss` (plain torch on ``SACLoss``'s own
tensors), gathers batches from the replay buffer's storage directly and publishes the actor
tensor by tensor. These tests hold each shortcut to its reference: the losses and every gradient
against ``SACLoss`` on the same batch and random draws, the spectral-norm power-iteration vectors
and the Polyak-averaged targets after several steps against ``SACLoss`` + ``SoftUpdate`` and
against the recursion written out, the batches against ``rb.sample()``, and same seed → same
bits. No timing here: ``benchmarks/sac_speed.py`` measures the speed.
"""

from __future__ import annotations

from typing import Any

import pytest
import torch
from adaptive_slam.trainers import OnlineSacTrainer, SacConfig
from adaptive_slam.trainers.sac_fast import PlainSacLoss
from adaptive_slam.trainers.sac_online import BATCH_KEYS
from tensordict import TensorDict, TensorDictBase
from torch.nn.utils.parametrizations import _SpectralNorm
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

OBS, ACT, BATCH = 6, 3, 32


class _VectorEnv(EnvBase):
    """Random observations, an action box [low, high]^ACT, random rewards, no episode end."""

    def __init__(self, low: float = -1.0, high: float = 1.0) -> None:
        super().__init__(device="cpu")
        self.observation_spec = Composite(observation=Unbounded(shape=(OBS,)))
        self.action_spec = Bounded(low=low, high=high, shape=(ACT,))
        self.reward_spec = Unbounded(shape=(1,))

    def _reset(self, tensordict: TensorDictBase | None = None) -> TensorDictBase:
        return TensorDict({"observation": torch.randn(OBS)}, [])

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        return TensorDict(
            {
                "observation": torch.randn(OBS) * 3,
                "reward": torch.randn(1),
                "done": torch.zeros(1, dtype=torch.bool),
                "terminated": torch.rand(1) < 0.2,  # some terminal transitions in each batch
            },
            [],
        )

    def _set_seed(self, seed: int | None) -> None:
        torch.manual_seed(0 if seed is None else seed)


def _trainer(low: float = -1.0, high: float = 1.0, **overrides: Any) -> OnlineSacTrainer:
    fields: dict[str, Any] = {
        "batch_size": BATCH,
        "hidden": (16, 16),
        "warm_start_steps": 0,
        "random_steps": 8,
        "seed": 3,
        "num_threads": 1,
    }
    fields.update(overrides)
    trainer = OnlineSacTrainer(_VectorEnv(low, high), SacConfig(**fields))
    trainer.collect(40)  # random actions, then the policy's
    return trainer


def _loss_tensors(trainer: OnlineSacTrainer) -> dict[str, torch.Tensor]:
    """Every parameter and buffer of the loss (networks, power-iteration vectors, targets)."""
    out = dict(trainer.loss.named_parameters())
    out.update(dict(trainer.loss.named_buffers()))
    return out


def _reference_step(trainer: OnlineSacTrainer, batch: TensorDictBase) -> TensorDictBase:
    """The gradient step before issue 15 E: ``SACLoss`` forward, one backward, the optimisers,
    ``SoftUpdate``."""
    out = trainer.loss(batch)
    total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
    optims = (trainer.actor_optim, trainer.critic_optim, trainer.alpha_optim)
    for optim in optims:
        optim.zero_grad(set_to_none=True)
    total.backward()
    for optim in optims:
        optim.step()
    trainer.target_updater.step()
    return out


def _plain_step(trainer: OnlineSacTrainer, batch: TensorDictBase) -> Any:
    """The same step through ``PlainSacLoss`` on the same batch."""
    out = trainer.plain_loss(*(batch.get(key) for key in BATCH_KEYS))
    optims = (trainer.actor_optim, trainer.critic_optim, trainer.alpha_optim)
    for optim in optims:
        optim.zero_grad(set_to_none=True)
    (out.loss_actor + out.loss_qvalue + out.loss_alpha).backward()
    for optim in optims:
        optim.step()
    trainer.plain_loss.polyak()
    return out


@pytest.mark.parametrize(
    ("low", "high", "loss_function"),
    [(-1.0, 1.0, "l2"), (-2.0, 0.5, "l2"), (-1.0, 1.0, "smooth_l1")],
)
def test_plain_loss_matches_sacloss_losses_and_gradients(
    low: float, high: float, loss_function: str
) -> None:
    ref = _trainer(low, high, loss_function=loss_function)
    fast = _trainer(low, high, loss_function=loss_function)
    ref_t, fast_t = _loss_tensors(ref), _loss_tensors(fast)
    assert all(torch.equal(ref_t[k], fast_t[k]) for k in ref_t)  # same seed, same start
    for step in range(4):
        batch = ref.rb.sample()
        torch.manual_seed(100 + step)  # the same two action samples in both
        out_ref = ref.loss(batch)
        torch.manual_seed(100 + step)
        out_fast = fast.plain_loss(*(batch.get(key) for key in BATCH_KEYS))
        for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"):
            torch.testing.assert_close(
                getattr(out_fast, key), out_ref[key], rtol=1e-5, atol=1e-6, msg=key
            )
        assert out_fast.loss_qvalue.requires_grad and out_fast.loss_actor.requires_grad
        for trainer in (ref, fast):
            for optim in (trainer.actor_optim, trainer.critic_optim, trainer.alpha_optim):
                optim.zero_grad(set_to_none=True)
        (out_ref["loss_actor"] + out_ref["loss_qvalue"] + out_ref["loss_alpha"]).backward()
        (out_fast.loss_actor + out_fast.loss_qvalue + out_fast.loss_alpha).backward()
        ref_p = dict(ref.loss.named_parameters())
        fast_p = dict(fast.loss.named_parameters())
        graded = 0
        for name, p in ref_p.items():
            q = fast_p[name]
            assert (p.grad is None) == (q.grad is None), name
            if p.grad is not None:
                assert q.grad is not None
                graded += 1
                scale = float(p.grad.abs().max()) + 1e-8
                torch.testing.assert_close(
                    q.grad, p.grad, rtol=1e-4, atol=1e-5 * scale, msg=f"grad {name}"
                )
        assert graded == len(ref_p)  # actor, both critics and log_alpha all get gradients
        # the power iterations advanced the same vectors the same number of times
        for name, b in dict(ref.loss.named_buffers()).items():
            torch.testing.assert_close(
                dict(fast.loss.named_buffers())[name], b, rtol=1e-5, atol=1e-6, msg=name
            )
        for trainer in (ref, fast):
            for optim in (trainer.actor_optim, trainer.critic_optim, trainer.alpha_optim):
                optim.step()
        ref.target_updater.step()
        fast.plain_loss.polyak()


def test_targets_after_polyak_updates_equal_the_reference() -> None:
    """After N steps the target critics equal (a) those of SACLoss + SoftUpdate run on the same
    batches and (b) the Polyak recursion θ̄ ← θ̄ + τ (θ − θ̄) applied to the critics' weights and
    biases after each step, while the targets' power-iteration vectors are not averaged (they
    follow their own power iteration, as in TorchRL)."""
    ref, fast = _trainer(), _trainer()
    tau = fast.config.tau
    names = [n for n, _ in fast.loss.target_qvalue_network_params.items(True, True)]
    assert any("_u" in str(n) for n in names) and any("original" in str(n) for n in names)
    target = {n: fast.loss.target_qvalue_network_params.get(n).clone() for n in names}
    n_steps = 12
    for step in range(n_steps):
        batch = ref.rb.sample()
        torch.manual_seed(7 + step)
        _reference_step(ref, batch)
        torch.manual_seed(7 + step)
        _plain_step(fast, batch)
        for n in names:
            if "original" in str(n) or "bias" in str(n):
                source = fast.loss.qvalue_network_params.get(n)
                target[n] = target[n] + tau * (source.detach() - target[n])
    for n in names:
        got = fast.loss.target_qvalue_network_params.get(n)
        torch.testing.assert_close(
            got, ref.loss.target_qvalue_network_params.get(n), rtol=1e-5, atol=1e-5, msg=str(n)
        )
        if "original" in str(n) or "bias" in str(n):
            torch.testing.assert_close(got, target[n], rtol=1e-6, atol=1e-7, msg=str(n))
            # and the targets did move: they are not the critics, nor their start
            assert not torch.equal(got, fast.loss.qvalue_network_params.get(n))
    # the whole state (actor, critics, log_alpha, vectors) still agrees after N steps
    ref_t, fast_t = _loss_tensors(ref), _loss_tensors(fast)
    for k in ref_t:
        torch.testing.assert_close(fast_t[k], ref_t[k], rtol=1e-4, atol=1e-5, msg=k)


def test_sample_batch_is_rb_sample() -> None:
    a, b = _trainer(), _trainer()
    for _ in range(3):
        fast = a._sample_batch()
        ref = b.rb.sample()
        assert len(fast) == len(BATCH_KEYS)
        for key, tensor in zip(BATCH_KEYS, fast, strict=True):
            assert torch.equal(tensor, ref.get(key)), key
            assert tensor.shape[0] == BATCH


def test_same_seed_gives_bit_identical_learners() -> None:
    # one after the other: a trainer seeds torch's global RNG, which both draw from
    first = _trainer()
    stats = [first.update(5), first.update(3)]
    second = _trainer()
    assert stats == [second.update(5), second.update(3)]
    for name, tensor in _loss_tensors(first).items():
        assert torch.equal(tensor, _loss_tensors(second)[name]), name
    for optim in ("actor_optim", "critic_optim", "alpha_optim"):
        s1 = getattr(first, optim).state_dict()["state"]
        s2 = getattr(second, optim).state_dict()["state"]
        for i in s1:
            for key in s1[i]:
                assert torch.equal(s1[i][key], s2[i][key]), (optim, i, key)
    acting1 = first.acting_actor.state_dict()
    for name, tensor in second.acting_actor.state_dict().items():
        assert torch.equal(tensor, acting1[name])
    # and a different seed learns something else
    other = _trainer(seed=4)
    other.update(8)
    a = dict(first.loss.named_parameters())
    assert any(not torch.equal(p, a[n]) for n, p in other.loss.named_parameters())


def test_update_publishes_the_trained_actor_to_the_cpu_acting_copy() -> None:
    trainer = _trainer(-2.0, 0.5)
    before = {k: v.clone() for k, v in trainer.acting_actor.state_dict().items()}
    trainer.update(3)
    trained = trainer.actor.state_dict()
    acting = trainer.acting_actor.state_dict()
    assert set(acting) == set(trained)
    assert any(not torch.equal(acting[k], before[k]) for k in acting)
    for k in acting:
        assert torch.equal(acting[k], trained[k]), k
        assert acting[k].device.type == "cpu"
    assert not trainer.acting_actor.training  # acting never advances the power iteration
    td = trainer.policy(trainer.env.reset())
    action = td["action"]
    assert action.device.type == "cpu"
    assert bool(((action >= -2.0) & (action <= 0.5)).all())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_learner_with_the_actor_acting_on_cpu() -> None:
    trainer = _trainer(-2.0, 0.5, device="cuda")
    assert all(p.device.type == "cuda" for p in trainer.loss.parameters())
    assert all(t.device.type == "cpu" for t in trainer.acting_actor.state_dict().values())
    assert trainer.acting_spec.device == torch.device("cpu")
    stats = trainer.update(4)
    assert set(stats) >= {"loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"}
    for k, v in trainer.acting_actor.state_dict().items():
        assert torch.equal(v, trainer.actor.state_dict()[k].cpu()), k
    trainer.collect(5)  # the CPU env steps with the CPU actor's actions
    assert trainer.total_steps == 45
    # the CUDA loss is still SACLoss's
    batch = trainer.rb.sample().to("cuda")
    vectors = {k: b.clone() for k, b in trainer.loss.named_buffers()}  # both start from here
    torch.manual_seed(1)
    ref = trainer.loss(batch)
    buffers = dict(trainer.loss.named_buffers())
    with torch.no_grad():
        for k, b in vectors.items():
            buffers[k].copy_(b)
    torch.manual_seed(1)
    out = trainer.plain_loss(*(batch.get(key) for key in BATCH_KEYS))
    torch.testing.assert_close(out.loss_qvalue, ref["loss_qvalue"], rtol=1e-4, atol=1e-5)


def test_plain_loss_follows_a_loaded_state() -> None:
    """``SACLoss.load_state_dict`` (checkpoint resume) copies into the tensors ``PlainSacLoss``
    holds, so after a load the fast step trains the loaded networks, not stale copies."""
    trained = _trainer()
    trained.update(4)
    fresh = _trainer()
    fresh.loss.load_state_dict(trained.loss.state_dict())
    for mine, theirs in (
        (fresh.plain_loss.actor, trained.plain_loss.actor),
        (fresh.plain_loss.critics, trained.plain_loss.critics),
        (fresh.plain_loss.targets, trained.plain_loss.targets),
    ):
        for a, b in zip(mine, theirs, strict=True):
            for x, y in ((a.weight, b.weight), (a.bias, b.bias), (a.u, b.u), (a.v, b.v)):
                assert torch.equal(x, y)
            for (w, _, _), (w2, _, _) in zip(a.views, b.views, strict=True):
                assert torch.equal(w, w2)
    for x, y in zip(
        fresh.plain_loss._polyak_targets, trained.plain_loss._polyak_targets, strict=True
    ):
        assert torch.equal(x, y)


def test_plain_loss_refuses_spectral_norms_it_does_not_reproduce() -> None:
    trainer = _trainer()
    norms = [m for m in trainer.loss.qvalue_network.modules() if isinstance(m, _SpectralNorm)]
    assert len(norms) == 3  # the critic's three layers
    norms[1].n_power_iterations = 2
    spec = trainer.action_spec
    with pytest.raises(ValueError, match="one power iteration"):
        PlainSacLoss(trainer.loss, trainer.target_updater, spec.space.low, spec.space.high)
