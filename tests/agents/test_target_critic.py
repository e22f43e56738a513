"""The federated target critic: each method's local objective, its minimiser, the choice rule."""
import numpy as np
import pytest

from feddpr_agents.target_critic import (FEATURES, HEADS, TargetCriticClients, choose,
                                         local_fit, local_objective)
from feddpr_core.config import ConfigError, load_config

F, H = len(FEATURES), len(HEADS)


def clients_for(method: str, **overrides) -> TargetCriticClients:
    cfg = load_config(overrides={"method.name": method, "env.num_uavs": 2,
                                 "fl.min_clients": 2, **overrides})
    return TargetCriticClients(cfg, 2, seed=0)


def samples(n: int = 30, seed: int = 1):
    rng = np.random.default_rng(seed)
    x = np.column_stack([np.ones(n), rng.uniform(0, 10, (n, F - 1))])
    y = x @ rng.normal(size=(F, H)) + rng.normal(scale=0.1, size=(n, H))
    return x, y


def gradient(weights, x, y, anchors, ridge):
    """Return d L_j / d W, written out from the module's formula."""
    grad = x.T @ (x @ weights - y) / len(x) + ridge * weights
    return grad + sum(mu * (weights - ref) for mu, ref in anchors)


@pytest.mark.parametrize("method, expected", [
    ("fedavg", []),
    ("fedprox", [("method.fedprox_mu", "global")]),
    ("feddpr", [("method.mu_local", "old"), ("mu_global", "global")])])
def test_each_methods_anchors_are_its_proximal_terms_and_the_fit_minimises_them(
        method, expected):
    clients = clients_for(method)
    rng = np.random.default_rng(2)
    global_weights, old = rng.normal(size=(F, H)), rng.normal(size=(F, H))
    clients.start_round(3, global_weights.ravel(), mu_global=0.004)
    anchors = clients.anchors(old)
    mus = {"method.fedprox_mu": clients.cfg.method.fedprox_mu,
           "method.mu_local": clients.cfg.method.mu_local, "mu_global": 0.004}
    refs = {"global": global_weights, "old": old}
    assert len(anchors) == len(expected)
    for (mu, ref), (mu_name, ref_name) in zip(anchors, expected):
        assert mu == pytest.approx(mus[mu_name]) and np.array_equal(ref, refs[ref_name])

    x, y = samples()
    fit = local_fit(x.T @ x / len(x), x.T @ y / len(x), anchors, ridge=1e-3)
    assert np.abs(gradient(fit, x, y, anchors, 1e-3)).max() < 1e-8
    best = local_objective(fit, x, y, anchors, ridge=1e-3)
    for _ in range(5):     # and it is a minimum, not only a stationary point
        nudged = fit + 1e-3 * rng.normal(size=fit.shape)
        assert local_objective(nudged, x, y, anchors, ridge=1e-3) > best


def test_a_binding_global_term_keeps_the_local_critic_at_the_global_one():
    x, y = samples(n=8)
    rng = np.random.default_rng(3)
    global_weights = rng.normal(size=(F, H))
    free = clients_for("feddpr", **{"method.mu_local": 0.0})
    free.start_round(0, global_weights.ravel(), mu_global=0.0)
    held = clients_for("feddpr", **{"method.mu_local": 0.0})
    held.start_round(0, global_weights.ravel(), mu_global=1e6)
    for clients in (free, held):
        for xi, yi in zip(x, y):
            clients.record(0, xi, yi)
            clients.record(1, xi, yi)
    free_fit = free.update().reshape(2, F, H)[0]
    held_fit = held.update().reshape(2, F, H)[0]
    assert np.allclose(held_fit, global_weights, atol=1e-3)
    ridge_only = local_fit(x.T @ x / len(x), x.T @ y / len(x), [])
    assert np.allclose(free_fit, ridge_only, rtol=1e-5, atol=1e-4)
    assert np.abs(free_fit - global_weights).max() > 0.1


def test_the_choice_never_trades_the_floors_predicted_ee_for_reward():
    # heads: reward, data, energy; the features select one candidate's prediction each
    features = np.eye(4, F)
    weights = np.zeros((F, H))
    weights[:4] = [[10.0, 100.0, 10.0],    # candidate 0 (kmax_dash's): EE 10
                   [30.0, 100.0, 20.0],    # the highest reward, but EE 5
                   [20.0, 120.0, 10.0],    # EE 12: the one to fly
                   [15.0, 100.0, 10.0]]    # EE 10
    assert choose(features, weights) == 2
    weights[2, 0] = 5.0                    # below candidate 3 on reward now
    assert choose(features, weights) == 3
    assert choose(features, None) == 0     # no fit yet: kmax_dash's target


@pytest.mark.parametrize("method", ["fedkl", "fmarl"])
def test_methods_beyond_proximal_terms_are_refused_clearly(method):
    with pytest.raises(ConfigError, match="closed form.*fedavg, fedprox, feddpr"):
        clients_for(method)
