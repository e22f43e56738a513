import numpy as np
import pytest
import torch

from feddpr_core.config import ConfigError
from feddpr_agents.client import LocalTrainer
from feddpr_agents.methods import available_methods, get_method
from feddpr_agents.methods.base import (MinibatchContext, RowBlocks, add_proximal_gradient,
                                        add_proximal_gradients, proximal_term)
from feddpr_agents.methods.fedkl import SQRT_EPS
from feddpr_agents.networks import build_layout, init_parameters
from feddpr_agents.ppo import diag_gaussian_kl

from helpers import TOY_OBS_DIM, toy_config, train_rounds


def test_registry_lists_names_on_unknown():
    assert available_methods() == ["fedavg", "feddpr", "fedkl", "fedprox", "fmarl"]
    with pytest.raises(ConfigError) as err:
        get_method("fedsgd")
    for name in available_methods():
        assert name in str(err.value)
    assert get_method("fmarl").policy_objective == "clip"
    assert all(get_method(n).policy_objective == "penalty" for n in ("fedavg", "fedprox", "fedkl",
                                                                     "feddpr"))


def test_proximal_term_gradient_is_mu_times_difference():
    g = torch.Generator().manual_seed(0)
    theta = torch.randn(3, 50, generator=g, requires_grad=True)
    ref = torch.randn(3, 50, generator=g)
    proximal_term(theta, ref, 0.7).sum().backward()
    torch.testing.assert_close(theta.grad, 0.7 * (theta.detach() - ref))


def test_blocked_proximal_gradients_match_anchor_by_anchor_bit_for_bit():
    # FedDPR's two anchors, 5 clients (blocks of 2, 2, 1): the cache-blocked version must
    # give exactly the bits of whole-tensor passes, so runs stay reproducible across versions
    g = torch.Generator().manual_seed(1)
    theta, old, glob, grad = (torch.randn(5, 997, generator=g) for _ in range(4))
    anchors = [(1e-3, old), (0.0, theta), (5e-3, glob)]
    expected = grad.clone()
    for mu, ref in anchors:
        add_proximal_gradient(expected, theta, ref, mu)
    blocked = grad.clone()
    add_proximal_gradients(blocked, theta, anchors, torch.empty(2, 997))
    assert torch.equal(blocked, expected)
    torch.testing.assert_close(blocked - grad, 1e-3 * (theta - old) + 5e-3 * (theta - glob))


def _random_trainer_gradient(method, mu_global=3e-2):
    cfg = toy_config(method, **{"method.fedprox_mu": 0.05, "method.mu_local": 0.02})
    layout = build_layout(TOY_OBS_DIM, cfg.ppo)
    trainer = LocalTrainer(cfg, layout, [0, 1], seed=0)
    trainer.start_round(0, init_parameters(layout, 1), mu_global)
    g = torch.Generator().manual_seed(5)
    # random current, old and global models (all different)
    trainer.theta.add_(0.1 * torch.randn(trainer.theta.shape, generator=g))
    trainer.theta_old.copy_(trainer.theta_global
                            + 0.1 * torch.randn(trainer.theta.shape, generator=g))
    mb = {"obs": torch.randn(2, 8, TOY_OBS_DIM, generator=g),
          "actions": torch.randn(2, 8, 2, generator=g),
          "old_mean": torch.randn(2, 8, 2, generator=g) * 0.1,
          "old_logp": torch.randn(2, 8, generator=g),
          "adv": torch.randn(2, 8, generator=g), "returns": torch.randn(2, 8, generator=g),
          "old_log_std": torch.zeros(2, 1, 2)}
    trainer.minibatch_gradient(mb, torch.tensor([1.0, 0.5]))
    return trainer, trainer.theta_grad.clone()


def test_fedprox_and_feddpr_gradients_equal_their_formulas():
    base, grad_avg = _random_trainer_gradient("fedavg")
    prox, grad_prox = _random_trainer_gradient("fedprox")
    dpr, grad_dpr = _random_trainer_gradient("feddpr", mu_global=3e-2)
    theta = base.theta
    torch.testing.assert_close(grad_prox - grad_avg, 0.05 * (theta - base.theta_global),
                               rtol=1e-4, atol=1e-7)
    expected = 0.02 * (theta - dpr.theta_old) + 3e-2 * (theta - base.theta_global)
    torch.testing.assert_close(grad_dpr - grad_avg, expected, rtol=1e-4, atol=1e-7)
    assert expected.abs().max() > 1e-3   # the check is not vacuous


def test_fedkl_extra_loss_is_sigma_mean_sqrt_kl_with_finite_gradient():
    cfg = toy_config("fedkl")
    method = get_method("fedkl")(cfg, 2)
    method.sigma = np.array([0.5, 2.0])
    g = torch.Generator().manual_seed(2)
    mean = torch.randn(2, 6, 2, generator=g, requires_grad=True)
    log_std = torch.zeros(2, 1, 2, requires_grad=True)
    gmean = torch.randn(2, 6, 2, generator=g)
    ctx = MinibatchContext(None, None, None, 0, None, mean, log_std, gmean, torch.zeros(2, 1, 2))
    loss = method.extra_loss(ctx)
    kl = diag_gaussian_kl(gmean, torch.zeros(2, 1, 2), mean, log_std)
    expected = torch.tensor([0.5, 2.0]) * torch.sqrt(kl.clamp(min=0) + SQRT_EPS).mean(1)
    torch.testing.assert_close(loss, expected)
    ctx.mean = gmean.clone().requires_grad_(True)      # pi_theta == pi_global
    method.extra_loss(ctx).sum().backward()
    assert torch.isfinite(ctx.mean.grad).all()


def test_fmarl_decay_per_sgd_step_and_reset_each_round():
    cfg = toy_config("fmarl", steps=40, **{"fl.local_iterations": 2})  # 40 samples: 1 minibatch
    trainer, _ = train_rounds(cfg, [0], rounds=1)
    per_iteration = cfg.ppo.epochs * 1
    assert trainer.sgd_steps == 2 * per_iteration
    np.testing.assert_allclose(trainer.last_step_scales,
                               0.98 ** np.arange(per_iteration, 2 * per_iteration))
    trainer, _ = train_rounds(cfg, [0], rounds=1, trainer=trainer, start_round=1)
    assert trainer.sgd_steps == 2 * per_iteration      # counter restarted at round 1


def test_fmarl_step_is_scaled_by_decay_power():
    cfg = toy_config("fmarl", steps=40, **{"ppo.epochs": 1, "fl.local_iterations": 1})
    deltas = []
    for k in (0, 5):
        layout = build_layout(TOY_OBS_DIM, cfg.ppo)
        trainer = LocalTrainer(cfg, layout, [0], seed=0)
        g = init_parameters(layout, 1)
        trainer.start_round(0, g, 0.0)
        trainer.sgd_steps = k
        from feddpr_agents.toy_env import PointMassFleet
        trainer.collect_and_update(PointMassFleet(1, 40, TOY_OBS_DIM), [3])
        deltas.append(trainer.local_params()[0] - g)
    # float32 theta + delta - theta is exact only to ~1e-8, hence the norm ratio
    assert (np.linalg.norm(deltas[1]) / np.linalg.norm(deltas[0])
            == pytest.approx(0.98 ** 5, rel=1e-3))
    np.testing.assert_allclose(deltas[1], 0.98 ** 5 * deltas[0], atol=2e-7)
    assert np.abs(deltas[0]).max() > 0


def test_row_blocks_reuse_views_of_tensors_changed_in_place():
    # the trainer keeps one RowBlocks for its whole life: views made on the first step must
    # still see the values written into theta / grad in place afterwards
    g = torch.Generator().manual_seed(2)
    theta, old, grad = (torch.randn(5, 301, generator=g) for _ in range(3))
    blocks, scratch = RowBlocks(5), torch.empty(2, 301)
    for _ in range(2):
        expected = grad.clone()
        add_proximal_gradient(expected, theta, old, 2e-3)
        add_proximal_gradients(grad, theta, [(2e-3, old)], scratch, blocks)
        assert torch.equal(grad, expected)
        theta.mul_(0.5)
        old.add_(1.0)


def test_one_objective_for_every_method_when_asked():
    from helpers import toy_config, train_rounds

    # the paper's section 4: FMARL on PPO-Clip, the others on PPO-Penalty
    assert get_method("fmarl")(toy_config("fmarl"), 2).policy_objective == "clip"
    assert get_method("feddpr")(toy_config("feddpr"), 2).policy_objective == "penalty"
    for name in available_methods():
        for objective in ("penalty", "clip"):
            cfg = toy_config(name, **{"method.policy_objective": objective})
            assert get_method(name)(cfg, 2).policy_objective == objective
    own, _ = train_rounds(toy_config("fmarl"), [0], rounds=1)
    penalty, stats = train_rounds(toy_config("fmarl", **{"method.policy_objective": "penalty"}),
                                  [0], rounds=1)
    assert not np.array_equal(own.local_params(), penalty.local_params())
    assert stats[-1]["beta"][0] != toy_config().ppo.kl_beta_init     # beta adapts under it
    with pytest.raises(ConfigError, match="policy_objective"):
        toy_config("fedavg", **{"method.policy_objective": "trpo"})
