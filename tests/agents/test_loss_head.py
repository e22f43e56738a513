"""The hand-written loss-head gradient must give autograd's bits.

A user would notice any difference as runs that no longer reproduce the committed results.
"""

import pytest
import torch

from feddpr_agents.loss_head import head_gradients
from feddpr_agents.ppo import (clip_policy_loss, diag_gaussian_kl, gaussian_log_prob,
                               penalty_policy_loss, value_loss)

CLIP, VALUE_COEF = 0.2, 0.5


def _minibatch(c, b, seed, ties=False):
    g = torch.Generator().manual_seed(seed)
    mean = 0.3 * torch.randn(c, b, 2, generator=g)
    leaf = -0.5 + 0.2 * torch.randn(c, 2, generator=g)
    mb = {"actions": mean + 0.6 * torch.randn(c, b, 2, generator=g),
          "old_mean": mean + 0.05 * torch.randn(c, b, 2, generator=g),
          "old_log_std": (leaf + 0.05 * torch.randn(c, 2, generator=g)).unsqueeze(1),
          "adv": torch.randn(c, b, generator=g),
          "returns": torch.randn(c, b, generator=g)}
    mb["old_logp"] = gaussian_log_prob(mb["old_mean"], mb["old_log_std"], mb["actions"])
    # spread the ratio over and beyond the clip band (both sides, and inside it)
    mb["old_logp"] += 0.4 * torch.randn(c, b, generator=g)
    if ties:   # ratio exactly 1, exactly on the band's edges, and zero advantages
        mb["old_logp"][:, :4] = gaussian_log_prob(mean, leaf.unsqueeze(1), mb["actions"])[:, :4]
        mb["adv"][:, 4:6] = 0.0
    values = torch.randn(c, b, 1, generator=g)
    beta = torch.rand(c, generator=g) * 3.0
    return mean, leaf, values, beta, mb


def _autograd(objective, mean, leaf, values, beta, mb):
    mean = mean.clone().requires_grad_(True)
    leaf = leaf.clone().requires_grad_(True)
    values = values.clone().requires_grad_(True)
    log_std = leaf.unsqueeze(1)
    logp = gaussian_log_prob(mean, log_std, mb["actions"])
    if objective == "clip":
        policy = clip_policy_loss(logp, mb["old_logp"], mb["adv"], CLIP)
    else:
        kl = diag_gaussian_kl(mb["old_mean"], mb["old_log_std"], mean, log_std)
        policy = penalty_policy_loss(logp, mb["old_logp"], mb["adv"], kl, beta)
    v_loss = value_loss(values.squeeze(-1), mb["returns"], VALUE_COEF)
    (policy + v_loss).sum().backward()
    return mean.grad, leaf.grad, values.grad, policy.detach(), v_loss.detach()


def _same_bits(a, b):
    return a.shape == b.shape and a.dtype == b.dtype and torch.equal(
        a.contiguous().view(torch.int32), b.contiguous().view(torch.int32))


@pytest.mark.parametrize("objective", ["penalty", "clip"])
@pytest.mark.parametrize("c, b", [(10, 64), (10, 22), (3, 64), (1, 7), (2, 1)])
def test_head_gradients_are_autograds_bits(objective, c, b):
    for seed in range(6):
        mean, leaf, values, beta, mb = _minibatch(c, b, seed, ties=b >= 6 and seed % 2 == 1)
        expected = _autograd(objective, mean, leaf, values, beta, mb)
        got = head_gradients(objective, mb, mean, leaf.unsqueeze(1), values, beta, CLIP,
                             VALUE_COEF, losses=True)
        log_std_grad = torch.zeros(c, 2)
        log_std_grad += got.log_std.squeeze(1)       # as AccumulateGrad adds into the grad
        for name, mine, theirs in zip(("mean", "log_std", "value", "policy_loss", "value_loss"),
                                      (got.mean, log_std_grad, got.value, got.policy_loss,
                                       got.value_loss), expected):
            assert _same_bits(mine, theirs), (name, seed, (mine - theirs).abs().max())


def test_clip_objective_exercises_every_branch():
    # the test above is only as good as its inputs: ratios below, inside and above the band,
    # exact ties between the clipped and unclipped products
    mean, leaf, values, beta, mb = _minibatch(10, 64, 1, ties=True)
    logp = gaussian_log_prob(mean, leaf.unsqueeze(1), mb["actions"])
    ratio = torch.exp(logp - mb["old_logp"])
    assert (ratio < 1 - CLIP).any() and (ratio > 1 + CLIP).any()
    assert ((ratio > 1 - CLIP) & (ratio < 1 + CLIP)).any() and (ratio == 1.0).any()


def test_losses_are_only_computed_when_asked_and_objective_is_checked():
    mean, leaf, values, beta, mb = _minibatch(2, 5, 0)
    got = head_gradients("penalty", mb, mean, leaf.unsqueeze(1), values, beta, CLIP, VALUE_COEF)
    assert got.policy_loss is None and got.value_loss is None
    with pytest.raises(ValueError, match="objective"):
        head_gradients("trust-region", mb, mean, leaf.unsqueeze(1), values, beta, CLIP,
                       VALUE_COEF)


@pytest.mark.parametrize("method", ["fedavg", "feddpr", "fmarl"])
def test_trainer_gradient_by_hand_equals_the_autograd_path(method):
    # the whole flat gradient of a LocalTrainer minibatch (MLPs, log-std, proximal terms),
    # hand-written head against the autograd head the trainer keeps for extra-loss methods
    import numpy as np
    from feddpr_agents.client import LocalTrainer
    from feddpr_agents.networks import build_layout, init_parameters
    from helpers import TOY_OBS_DIM, toy_config

    cfg = toy_config(method, **{"method.mu_local": 0.02})
    layout = build_layout(TOY_OBS_DIM, cfg.ppo)
    grads = []
    for hand in (True, False):
        trainer = LocalTrainer(cfg, layout, [0, 1, 2], seed=0)
        assert trainer._hand_head
        trainer._hand_head = hand
        trainer.start_round(0, init_parameters(layout, 1), 3e-2)
        g = torch.Generator().manual_seed(7)
        trainer.theta.add_(0.1 * torch.randn(trainer.theta.shape, generator=g))
        trainer.theta_old.copy_(trainer.theta_global
                                + 0.1 * torch.randn(trainer.theta.shape, generator=g))
        _, _, _, beta, mb = _minibatch(3, 9, 3, ties=True)
        mb["obs"] = torch.randn(3, 9, TOY_OBS_DIM, generator=g)
        parts = trainer.minibatch_gradient(mb, beta)
        grads.append((trainer.theta_grad.clone(), parts))
    (hand_grad, hand_parts), (auto_grad, auto_parts) = grads
    assert _same_bits(hand_grad, auto_grad)
    for name in ("policy_loss", "value_loss", "extra_loss"):
        assert _same_bits(hand_parts[name], auto_parts[name]), name
    assert np.isfinite(hand_grad.numpy()).all() and hand_grad.abs().max() > 0


def test_methods_with_an_extra_loss_keep_autograd():
    from feddpr_agents.client import LocalTrainer
    from feddpr_agents.networks import build_layout
    from helpers import TOY_OBS_DIM, toy_config

    cfg = toy_config("fedkl")
    trainer = LocalTrainer(cfg, build_layout(TOY_OBS_DIM, cfg.ppo), [0], seed=0)
    assert not trainer._hand_head
