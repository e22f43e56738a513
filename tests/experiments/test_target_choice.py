"""scripts/target_choice.py: candidate 0 is the kmax_dash floor; the learners start there."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))


def test_candidate_zero_flies_the_kmax_dash_floor_and_the_oracle_is_no_worse(monkeypatch):
    import target_choice
    from feddpr_core.config import load_config, preset_path
    from feddpr_sim.scripted import evaluate_floor
    from feddpr_sim.world import FleetWorld

    monkeypatch.setattr(target_choice.target_critic, "CANDIDATES", 3)
    monkeypatch.setattr(target_choice, "OTHER_SEEDS", range(2_000_000, 2_000_002))
    cfg = load_config(preset_path("learner"), overrides={"fl.eval_episodes": 2})
    world = FleetWorld(cfg.env)
    held = target_choice.flown_candidates(cfg, world, [cfg.fl.eval_seed, cfg.fl.eval_seed + 1])
    zero = [np.zeros(cfg.env.num_uavs, int)] * 2
    ee, reward = target_choice.fleet(held, zero)
    floor = evaluate_floor(cfg, "kmax_dash")
    assert np.isclose(ee, floor["eval_ee"], rtol=1e-12)
    assert np.isclose(reward, floor["eval_reward"], rtol=1e-12)
    oracle = target_choice.fleet(held, [ep["reward"].argmax(0) for ep in held])
    assert oracle[1] >= reward
    # the EE-safe oracle: per UAV, no less efficient than candidate 0 and no less reward
    for ep in held:
        pick, uavs = target_choice.ee_safe_best(ep), np.arange(cfg.env.num_uavs)
        ee_per_uav = ep["data"] / ep["energy"]
        assert np.all(ee_per_uav[pick, uavs] >= ee_per_uav[0])
        assert np.all(ep["reward"][pick, uavs] >= ep["reward"][0])
    # the features of a candidate: the bias, its count up to K_max, its travel in 100 m
    assert held[0]["features"].shape == (3, cfg.env.num_uavs, 8)
    assert np.all(held[0]["features"][..., 0] == 1.0)
    assert np.all(held[0]["features"][..., 1] <= cfg.env.k_max)


def test_the_bandit_critic_flies_kmax_dash_until_its_first_fit(monkeypatch):
    import target_choice
    from feddpr_core.config import load_config, preset_path
    from feddpr_sim.scripted import evaluate_floor
    from feddpr_sim.world import FleetWorld

    monkeypatch.setattr(target_choice.target_critic, "CANDIDATES", 3)
    monkeypatch.setattr(target_choice, "BANDIT_EPISODES", 2)   # fewer than one refit
    cfg = load_config(preset_path("learner"), overrides={"fl.eval_episodes": 1})
    ee, reward = target_choice.bandit_critic(cfg, FleetWorld(cfg.env), 0, [cfg.fl.eval_seed])
    floor = evaluate_floor(cfg, "kmax_dash")
    assert np.isclose(ee, floor["eval_ee"], rtol=1e-12)
    assert np.isclose(reward, floor["eval_reward"], rtol=1e-12)


def test_ee_safe_oracle_takes_the_best_reward_among_the_efficient_candidates():
    import target_choice

    episode = {"reward": np.array([[10.0, 5.0], [30.0, 9.0], [20.0, 7.0]]),   # (cand, J)
               "data": np.array([[10.0, 10.0], [9.0, 12.0], [12.0, 11.0]]),
               "energy": np.ones((3, 2))}
    # UAV 0: candidate 1 has more reward but less EE than candidate 0, so candidate 2
    # UAV 1: candidates 1 and 2 are both more efficient; 1 has more reward
    assert target_choice.ee_safe_best(episode).tolist() == [2, 1]


def test_the_full_information_critic_finds_the_oracle_where_outcomes_are_linear():
    import target_choice

    rng = np.random.default_rng(5)
    truth = np.array([[1000.0, 800.0, 2000.0], *rng.uniform(-20.0, 20.0, (7, 3))])

    def episode():
        features = np.concatenate([np.ones((40, 10, 1)), rng.uniform(0, 5, (40, 10, 7))], -1)
        outcome = features @ truth                         # (cand, J, heads) exactly linear
        return {"features": features, "reward": outcome[..., 0], "data": outcome[..., 1],
                "energy": outcome[..., 2]}

    fitted_on, held = [episode() for _ in range(5)], [episode() for _ in range(3)]
    heads = target_choice.full_information_heads(fitted_on)
    picks = target_choice.ee_safe_critic_picks(heads, held)
    oracle = [target_choice.ee_safe_best(ep) for ep in held]
    # the ridge's shrinkage may flip a near tie; the fleet's outcome is the oracle's
    assert np.mean([(p == o).mean() for p, o in zip(picks, oracle)]) > 0.8
    assert np.allclose(target_choice.fleet(held, picks), target_choice.fleet(held, oracle),
                       rtol=1e-3)
    floor = target_choice.fleet(held, [np.zeros(10, int)] * 3)
    assert target_choice.fleet(held, oracle)[1] > floor[1] * 1.01   # there was room to find
    assert target_choice.ee_gain_error(heads, held) < 1e-3        # exact heads, no error
    for ep in held:                                                    # 5 % noise on the data
        ep["data"] = ep["data"] * rng.normal(1.0, 0.05, ep["data"].shape)
    assert 0.03 < target_choice.ee_gain_error(heads, held) < 0.2
