"""ppo.init_from: theta0 cloned from a scripted floor (feddpr_agents/imitation.py)."""
import numpy as np
import pytest
import torch

from feddpr_core.config import load_config
from feddpr_sim.world import FleetWorld
from feddpr_agents.imitation import demonstrations, initial_parameters
from feddpr_agents.networks import BatchedModel, build_layout, init_parameters

SMALL = {"env.num_uavs": 3, "fl.min_clients": 3, "env.episode_steps": 30, "env.num_ues": 20,
         "ppo.init_from": "densest_hover", "ppo.bc_episodes": 10, "ppo.bc_epochs": 40,
         "ppo.initial_log_std": -1.2}


def small(**extra):
    cfg = load_config(overrides={**SMALL, **extra})
    return cfg, build_layout(FleetWorld(cfg.env).obs_dim, cfg.ppo)


def mean_action_error(layout, theta, obs, actions):
    model = BatchedModel(layout)
    with torch.no_grad():
        mean = model.policy_mean(model.split(torch.from_numpy(theta)[None]),
                                 torch.from_numpy(obs)[None])[0].numpy()
    return float(((mean - actions) ** 2).mean())


def test_the_cloned_policy_flies_like_the_script_and_only_its_policy_changes():
    cfg, layout = small()
    theta = initial_parameters(cfg, layout)
    assert theta.tobytes() == initial_parameters(cfg, layout).tobytes()     # deterministic
    random = init_parameters(layout, cfg.fl.seed, cfg.ppo.initial_log_std)
    # on its demonstrations the fit is clear (0.21 against 0.32 here); on states it never
    # saw (other episode seeds) it is still nearer the script than a random policy is
    seen = demonstrations(cfg, "densest_hover", seed=cfg.fl.seed, episodes=10)
    unseen = demonstrations(cfg, "densest_hover", seed=99, episodes=5)
    assert mean_action_error(layout, theta, *seen) < 0.75 * mean_action_error(
        layout, random, *seen)
    assert mean_action_error(layout, theta, *unseen) < mean_action_error(layout, random, *unseen)
    np.testing.assert_array_equal(theta[layout.policy_size:], random[layout.policy_size:])
    np.testing.assert_array_equal(theta[layout.slice_of("policy.log_std")],
                                  np.float32([-1.2, -1.2]))


def test_init_from_none_is_the_papers_random_init_and_unknown_names_are_refused():
    cfg, layout = small(**{"ppo.init_from": "none"})
    assert initial_parameters(cfg, layout).tobytes() == init_parameters(
        layout, cfg.fl.seed, cfg.ppo.initial_log_std).tobytes()
    cfg, layout = small(**{"ppo.init_from": "teleport"})
    with pytest.raises(ValueError, match="densest_hover"):
        initial_parameters(cfg, layout)
