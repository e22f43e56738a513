"""A policy that starts where a script already is: behaviour cloning of a scripted floor.

``ppo.init_from: densest_hover`` (ours; the paper starts from random weights) makes theta0
a policy whose mean action imitates that scripted policy (feddpr_sim.scripted). The
script flies ``ppo.bc_episodes`` episodes of the run's world, on seeds of their own. They
are neither training nor evaluation seeds. The policy MLP's mean is fitted to the
script's actions (in ``ppo.action_space``: the velocity they reach, or the script's waypoints
under ``position``) by least squares (Adam, ``ppo.bc_epochs`` passes, minibatches of 256),
and the log-std starts at ``ppo.initial_log_std``. The value network keeps its random
initialisation. PPO then starts from a policy that flies like the floor, and has to
improve on it: the standard kick-start of RL from demonstrations.

Deterministic given the seed: the demonstrations are the world's, the minibatch order and
nothing else come from a seeded generator, and one torch thread is used as everywhere.
"""

from __future__ import annotations

import numpy as np
import torch

from feddpr_core.config import ExperimentConfig
from feddpr_sim.scripted import POLICIES, make_policy
from feddpr_sim.world import FleetWorld, episode_seed

from feddpr_agents.action_space import ActionAdapter
from feddpr_agents.networks import BatchedModel, ModelLayout, init_parameters

DEMO_EPISODE_BASE = 2 ** 40      # episode indices of the demonstrations (training uses < 2^20)
BC_BATCH = 256
BC_LEARNING_RATE = 1e-3


def demonstrations(cfg: ExperimentConfig, policy_name: str, seed: int,
                   episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Record the scripted policy flying every UAV of the fleet for ``episodes`` episodes.

    Returns (observations (N, obs_dim) float32, policy outputs (N, 2) float32): its actions,
    expressed in ``ppo.action_space`` (the velocity commands they reach, under ``velocity``).
    """
    if policy_name not in POLICIES:
        raise ValueError(f"ppo.init_from: unknown scripted policy {policy_name!r}; known: "
                         f"none, {', '.join(POLICIES)}")
    world = FleetWorld(cfg.env)
    policy = make_policy(policy_name, cfg.env, seed)
    adapter = ActionAdapter.for_config(cfg)     # the output that asks for the script's action
    observations, actions = [], []
    for k in range(episodes):
        obs = world.reset(episode_seed(seed, DEMO_EPISODE_BASE + k))
        policy.reset(world)
        done = False
        while not done:
            action = policy.act(world)
            observations.append(np.array(obs, dtype=np.float32))
            if adapter.action_space == "position":
                points = policy.waypoints(world)
                if points is None:
                    raise ValueError(f"ppo.init_from: {policy_name} flies no waypoints, so it "
                                     "cannot be cloned under ppo.action_space: position")
                actions.append(adapter.output_for_waypoint(points))
            else:
                actions.append(adapter.output_for(np.asarray(action, dtype=np.float32), obs))
            step = world.step(action)
            obs, done = step.obs, bool(step.done)
    return np.concatenate(observations), np.concatenate(actions)


def behaviour_cloning_init(cfg: ExperimentConfig, layout: ModelLayout, seed: int) -> np.ndarray:
    """theta0 whose policy mean imitates the scripted policy ``cfg.ppo.init_from``."""
    theta = torch.from_numpy(init_parameters(layout, seed, cfg.ppo.initial_log_std))[None]
    obs, actions = demonstrations(cfg, cfg.ppo.init_from, seed, cfg.ppo.bc_episodes)
    obs_t, actions_t = torch.from_numpy(obs), torch.from_numpy(actions)
    model = BatchedModel(layout)
    policy_part = theta[:, :layout.policy_size].clone().requires_grad_(True)
    optimizer = torch.optim.Adam([policy_part], lr=BC_LEARNING_RATE)
    generator = torch.Generator().manual_seed(int(seed))
    rest = theta[:, layout.policy_size:]
    for _ in range(cfg.ppo.bc_epochs):
        order = torch.randperm(len(obs_t), generator=generator)
        for start in range(0, len(order), BC_BATCH):
            rows = order[start:start + BC_BATCH]
            tensors = model.split(torch.cat([policy_part, rest], dim=1))
            mean = model.policy_mean(tensors, obs_t[rows][None])[0]
            loss = ((mean - actions_t[rows]) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    out = theta.clone()
    out[:, :layout.policy_size] = policy_part.detach()
    out[0, layout.slice_of("policy.log_std")] = cfg.ppo.initial_log_std   # untouched by MSE
    return out[0].numpy().copy()


def initial_parameters(cfg: ExperimentConfig, layout: ModelLayout) -> np.ndarray:
    """theta0 of a run: random (``ppo.init_from: none``) or cloned from a scripted policy."""
    if cfg.ppo.init_from == "none":
        return init_parameters(layout, cfg.fl.seed, cfg.ppo.initial_log_std)
    return behaviour_cloning_init(cfg, layout, cfg.fl.seed)
