import math

import numpy as np
import pytest
import torch

from feddpr_core.config import load_config
from feddpr_agents.ppo import (adapt_beta, clip_coefficients, clip_policy_loss, compute_gae,
                               diag_gaussian_kl, gaussian_log_prob, penalty_policy_loss)
from feddpr_agents.methods.fedkl import adapt_sigma


def test_log_prob_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mean, a = torch.randn(2, 5, 2, generator=g), torch.randn(2, 5, 2, generator=g)
    log_std = torch.randn(2, 1, 2, generator=g) * 0.3
    ref = torch.distributions.Normal(mean, log_std.exp()).log_prob(a).sum(-1)
    torch.testing.assert_close(gaussian_log_prob(mean, log_std, a), ref)


def test_closed_form_kl_matches_monte_carlo():
    g = torch.Generator().manual_seed(1)
    mp, mq = torch.tensor([[[0.3, -0.2]]]), torch.tensor([[[-0.1, 0.4]]])
    sp, sq = torch.tensor([[[-0.2, 0.1]]]), torch.tensor([[[0.3, -0.4]]])
    x = mp + sp.exp() * torch.randn(400_000, 2, generator=g, dtype=torch.float64).float()
    mc = (gaussian_log_prob(mp, sp, x) - gaussian_log_prob(mq, sq, x)).mean()
    exact = diag_gaussian_kl(mp, sp, mq, sq).item()
    assert exact > 0.1
    assert abs(mc.item() - exact) < 0.01 * exact + 2e-3
    assert diag_gaussian_kl(mp, sp, mp, sp).item() == pytest.approx(0.0, abs=1e-7)


def test_gae_against_hand_computation():
    gamma, lam = 0.9, 0.8
    r = np.array([[1.0, 2.0, 3.0, 4.0]])
    v = np.array([[0.5, 0.4, 0.3, 0.2]])
    ends = np.array([False, True, False, True])    # two episodes of two steps
    adv, ret = compute_gae(r, v, ends, gamma, lam)
    d1 = 2.0 - 0.4                                 # last step of episode 1: V_next = 0
    d0 = 1.0 + gamma * 0.4 - 0.5
    d3 = 4.0 - 0.2
    d2 = 3.0 + gamma * 0.2 - 0.3
    expected = np.array([[d0 + gamma * lam * d1, d1, d2 + gamma * lam * d3, d3]])
    np.testing.assert_allclose(adv, expected, rtol=1e-6)
    np.testing.assert_allclose(ret, expected + v, rtol=1e-6)


def test_penalty_and_clip_losses_against_formulas():
    logp = torch.tensor([[0.1, -0.3, 0.5]])
    old = torch.tensor([[0.0, 0.0, 0.0]])
    adv = torch.tensor([[1.0, -2.0, 0.5]])
    kl = torch.tensor([[0.01, 0.02, 0.03]])
    ratio = np.exp([0.1, -0.3, 0.5])
    expected = -np.mean(ratio * [1.0, -2.0, 0.5]) + 2.0 * 0.02
    assert penalty_policy_loss(logp, old, adv, kl, torch.tensor([2.0])).item() == \
        pytest.approx(expected, rel=1e-6)
    clipped = np.clip(ratio, 0.8, 1.2)
    expected_clip = -np.mean(np.minimum(ratio * [1.0, -2.0, 0.5], clipped * [1.0, -2.0, 0.5]))
    assert clip_policy_loss(logp, old, adv, 0.2).item() == pytest.approx(expected_clip, rel=1e-6)


def test_beta_rule_and_bounds():
    cfg = load_config().ppo          # target 3e-3, factor 2, bounds [1e-8, 20]
    beta = np.array([1.0, 1.0, 1.0, 16.0, 1e-8])
    kl = np.array([1.2 * 3e-3, 3e-3, 0.8 * 3e-3 / 1.1, 1.0, 0.0])
    np.testing.assert_allclose(adapt_beta(beta, kl, cfg), [2.0, 1.0, 0.5, 20.0, 1e-8])
    # the measured KL per iteration (1e-9..1e-6) drives beta down to its floor, not below
    b = np.array([1.0])
    for _ in range(100):
        b = adapt_beta(b, np.array([1e-9]), cfg)
    assert b[0] == cfg.kl_beta_min


def test_sigma_rule_and_bounds():
    sigma = np.array([0.5, 0.5, 0.5, 9.0, 0.0011])
    norm = np.array([0.2, 0.1, 0.05, 1.0, 0.0])
    out = adapt_sigma(sigma, norm, target=0.1, factor=1.5, sigma_min=1e-3, sigma_max=10.0)
    np.testing.assert_allclose(out, [0.75, 0.5, 0.5 / 1.5, 10.0, 1e-3])


def test_separate_and_joint_clip():
    grad = torch.tensor([[3.0, 4.0, 30.0, 40.0]])     # policy norm 5*... split at 2
    pc, vc, pn, vn = clip_coefficients(grad, 2, 5.0, "separate")
    assert pn.item() == pytest.approx(5.0) and vn.item() == pytest.approx(50.0)
    assert pc.item() == pytest.approx(1.0, abs=1e-6) and vc.item() == pytest.approx(0.1, rel=1e-5)
    pc, vc, _, _ = clip_coefficients(grad, 2, 5.0, "joint")
    assert pc.item() == vc.item() == pytest.approx(5.0 / math.hypot(5.0, 50.0), rel=1e-5)
