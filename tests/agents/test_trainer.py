import numpy as np
import pytest
import torch

from feddpr_agents.client import LocalTrainer
from feddpr_agents.evaluation import evaluate
from feddpr_agents.networks import build_layout, init_parameters
from feddpr_agents.toy_env import PointMassFleet

from helpers import TOY_OBS_DIM, toy_config, train_rounds

METHODS = ["fedavg", "fedprox", "fedkl", "fmarl", "feddpr"]


@pytest.mark.parametrize("method", METHODS)
def test_batched_equals_alone_bitwise(method):
    cfg = toy_config(method)
    batched, _ = train_rounds(cfg, [0, 1, 2], rounds=2)
    together = batched.local_params()
    for j in range(3):
        alone, _ = train_rounds(cfg, [j], rounds=2)
        assert alone.local_params()[0].tobytes() == together[j].tobytes(), f"client {j}"


def test_same_seed_same_parameters_and_seed_matters():
    cfg = toy_config("feddpr")
    a, _ = train_rounds(cfg, [0, 1], rounds=2, seed=3)
    b, _ = train_rounds(cfg, [0, 1], rounds=2, seed=3)
    c, _ = train_rounds(cfg, [0, 1], rounds=2, seed=4)
    assert a.local_params().tobytes() == b.local_params().tobytes()
    assert a.local_params().tobytes() != c.local_params().tobytes()
    assert a.num_samples().tolist() == [3 * 20, 3 * 20]


@pytest.mark.parametrize("method", ["fedkl", "feddpr"])
def test_state_dict_round_trip_resumes_exactly(method):
    cfg = toy_config(method)
    straight, _ = train_rounds(cfg, [0, 1], rounds=2)
    first, _ = train_rounds(cfg, [0, 1], rounds=1)
    state = first.state_dict()
    assert set(state) >= {"beta", "method", "rng_states"}
    if method == "fedkl":
        assert len(state["method"]["sigma"]) == 2
    layout = build_layout(TOY_OBS_DIM, cfg.ppo)
    resumed = LocalTrainer(cfg, layout, [0, 1], seed=0)
    resumed.load_state_dict(state)
    resumed, _ = train_rounds(cfg, [0, 1], rounds=1, trainer=resumed, start_round=1)
    assert resumed.local_params().tobytes() == straight.local_params().tobytes()
    with pytest.raises(ValueError):
        LocalTrainer(cfg, layout, [0, 2], seed=0).load_state_dict(state)


def test_beta_stays_bounded_and_adapts():
    cfg = toy_config("fedavg")
    trainer, stats = train_rounds(cfg, [0, 1], rounds=2)
    betas = np.array([s["beta"] for s in stats])
    assert np.all(betas >= cfg.ppo.kl_beta_min) and np.all(betas <= cfg.ppo.kl_beta_max)
    assert betas[-1].max() < cfg.ppo.kl_beta_init      # tiny SGD KL pushes beta down


def _learning_run(cfg, iterations, clients=(0, 1)):
    layout = build_layout(TOY_OBS_DIM, cfg.ppo)
    world = PointMassFleet(len(clients), cfg.env.episode_steps, TOY_OBS_DIM)
    params = init_parameters(layout, 0)
    seeds = [900_001, 900_002, 900_003]
    before = evaluate(cfg, layout, params, seeds, world=world)["fleet"]["cumulative_reward"]
    trainer = LocalTrainer(cfg, layout, clients, seed=0)
    trainer.start_round(0, params, 0.0)
    for it in range(iterations):
        trainer.collect_and_update(world, [it])
    after = evaluate(cfg, layout, trainer.local_params().mean(0), seeds, world=world)
    return before, after["fleet"]["cumulative_reward"]


LEARN = {"env.episode_steps": 40, "ppo.learning_rate": 0.05, "ppo.gamma": 0.9,
         "ppo.gae_lambda": 0.9, "ppo.reward_scale": 0.01}


@pytest.mark.parametrize("method", ["fedavg", "fmarl"])
def test_ppo_raises_the_return_on_the_toy_task(method):
    cfg = toy_config(method, **LEARN, **({"method.fmarl_decay": 1.0} if method == "fmarl" else {}))
    before, after = _learning_run(cfg, iterations=100)
    # staying put (the initial policy) scores `before`; learning must close much of the gap
    assert before < -100 and after > 0.5 * before, (before, after)


def test_evaluate_shapes_and_per_uav_params():
    cfg = toy_config("fedavg")
    layout = build_layout(TOY_OBS_DIM, cfg.ppo)
    world = PointMassFleet(3, 20, TOY_OBS_DIM)
    params = init_parameters(layout, 0)
    out = evaluate(cfg, layout, params, [1, 2], world=world)
    assert out["num_episodes"] == 2 and out["per_uav"]["cumulative_reward"].shape == (3,)
    same = evaluate(cfg, layout, np.stack([params] * 3), [1, 2], world=world)
    np.testing.assert_array_equal(out["per_uav"]["cumulative_reward"],
                                  same["per_uav"]["cumulative_reward"])
    with pytest.raises(ValueError):
        evaluate(cfg, layout, np.stack([params] * 2), [1], world=world)


def test_diagnostics_report_losses_without_changing_training():
    # update(diagnostics=True) adds loss means, gradient norms and the proximal loss; the
    # parameters must be the same bits as without, and the proximal loss its formula
    cfg = toy_config("feddpr", **{"method.mu_local": 0.02})
    layout = build_layout(TOY_OBS_DIM, cfg.ppo)
    world = PointMassFleet(2, cfg.env.episode_steps, TOY_OBS_DIM)
    g = init_parameters(layout, 7)
    results = []
    for diagnostics in (False, True):
        trainer = LocalTrainer(cfg, layout, [0, 1], 0)
        trainer.start_round(0, g, 0.03)
        before = trainer.local_params()
        stats = trainer.collect_and_update(world, [5], diagnostics=diagnostics)
        results.append((trainer.local_params(), before, stats))
    (plain, _, lean), (diag, before, full) = results
    assert plain.tobytes() == diag.tobytes()
    assert "proximal_loss" not in lean and "kl" in lean and "beta" in lean
    for key in ("policy_loss", "value_loss", "grad_norm_policy", "grad_norm_value"):
        assert full[key].shape == (2,) and np.all(np.isfinite(full[key]))
    theta, old = diag.astype(np.float64), before.astype(np.float64)
    expected = (0.5 * 0.02 * ((theta - old) ** 2).sum(1)
                + 0.5 * 0.03 * ((theta - g.astype(np.float64)) ** 2).sum(1))
    np.testing.assert_allclose(full["proximal_loss"], expected, rtol=1e-4)


def test_adam_step_is_torch_adams_on_the_clipped_gradient():
    cfg = toy_config("fedavg", **{"ppo.optimizer": "adam", "ppo.learning_rate": 1e-3,
                                  "ppo.max_grad_norm": 1.0})
    layout = build_layout(TOY_OBS_DIM, cfg.ppo)
    trainer = LocalTrainer(cfg, layout, [0, 1], seed=0)
    trainer.start_round(0, init_parameters(layout, 3), 0.0)
    reference = torch.nn.Parameter(trainer.theta.clone())
    adam = torch.optim.Adam([reference], lr=1e-3, betas=(0.9, 0.999), eps=1e-8)
    g = torch.Generator().manual_seed(0)
    split = layout.policy_size
    for _ in range(3):
        grad = torch.randn(trainer.theta.shape, generator=g)
        trainer.theta_grad.copy_(grad)
        trainer._sgd_step()
        clipped = grad.clone()     # each part of each client clipped to norm 1 ("separate")
        for part in (slice(0, split), slice(split, None)):
            clipped[:, part] /= clipped[:, part].norm(dim=1, keepdim=True).clamp(min=1.0)
        reference.grad = clipped
        adam.step()
    torch.testing.assert_close(trainer.theta, reference.detach(), rtol=1e-5, atol=1e-7)
    trainer.start_round(1, init_parameters(layout, 3), 0.0)   # moments start afresh
    assert not trainer._adam_m.any() and not trainer._adam_v.any()


def test_adam_runs_batched_equals_alone_too():
    cfg = toy_config("feddpr", **{"ppo.optimizer": "adam", "ppo.learning_rate": 1e-3})
    batched, _ = train_rounds(cfg, [0, 1], rounds=2)
    alone, _ = train_rounds(cfg, [1], rounds=2)
    assert alone.local_params()[0].tobytes() == batched.local_params()[1].tobytes()
    sgd, _ = train_rounds(toy_config("feddpr"), [1], rounds=2)
    assert not np.allclose(sgd.local_params(), alone.local_params())


def test_log_std_max_bounds_the_policy_noise():
    layout = build_layout(TOY_OBS_DIM, toy_config().ppo)
    free, _ = train_rounds(toy_config("fedavg", **{"ppo.learning_rate": 0.5}), [0], rounds=2)
    capped, _ = train_rounds(toy_config("fedavg", **{"ppo.learning_rate": 0.5,
                                                     "ppo.log_std_max": -0.49}), [0], rounds=2)
    sl = layout.slice_of("policy.log_std")
    assert free.local_params()[0, sl].max() > -0.49        # it does climb from -0.5 here
    assert capped.local_params()[0, sl].max() <= -0.49


@pytest.mark.parametrize("optimizer", ["sgd", "adam"])
def test_value_warmup_rounds_train_only_the_critic(optimizer):
    cfg = toy_config("feddpr", **{"ppo.value_warmup_rounds": 2, "ppo.optimizer": optimizer})
    layout = build_layout(TOY_OBS_DIM, cfg.ppo)
    start = init_parameters(layout, 7)
    split = layout.policy_size
    for r, policy_moves in ((0, False), (1, False), (2, True)):
        trainer, _ = train_rounds(cfg, [0, 1], rounds=1, start_round=r, global_params=start)
        theta = trainer.local_params()
        assert not np.array_equal(theta[:, split:], np.tile(start[split:], (2, 1)))  # critic
        assert np.array_equal(theta[:, :split], np.tile(start[:split], (2, 1))) != policy_moves


def test_client_state_through_its_json_store_resumes_exactly(tmp_path):
    from feddpr_agents.client_state import ClientStateStore

    cfg = toy_config("fedkl")
    straight, _ = train_rounds(cfg, [0, 1], rounds=2)
    first, _ = train_rounds(cfg, [0, 1], rounds=1)
    store = ClientStateStore(tmp_path, [1, 2])
    store.save("00ff00ff00ff00ff", 0, {"stale": True})
    store.save("00ff00ff00ff00ff", 1, first.state_dict())
    assert store.load("00ff00ff00ff00ff", 2) is None
    assert store.load("aaaaaaaaaaaaaaaa", 1) is None          # another run's states never
    resumed = LocalTrainer(cfg, build_layout(TOY_OBS_DIM, cfg.ppo), [0, 1], seed=0)
    resumed.load_state_dict(store.load("00ff00ff00ff00ff", 1))
    resumed, _ = train_rounds(cfg, [0, 1], rounds=1, trainer=resumed, start_round=1)
    assert resumed.local_params().tobytes() == straight.local_params().tobytes()
    store.save("00ff00ff00ff00ff", 3, first.state_dict())     # keeps rounds 2 and 3 only
    assert store.load("00ff00ff00ff00ff", 1) is None
    assert store.load("00ff00ff00ff00ff", 3) is not None
    # a file name stays short at any fleet size, and groups never share one
    names = {ClientStateStore(tmp_path, ids).path("00ff00ff00ff00ff", 299).name
             for ids in (range(1, 1001), [1, 2], [1, 3], [2, 1])}
    assert len(names) == 4 and max(map(len, names)) < 100
