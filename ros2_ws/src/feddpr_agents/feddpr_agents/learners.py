"""What a client learns (``fl.learner``): the PPO policy or the target critic (ROS-free).

The agent session, the server and the in-process run ask here for the federated vector's
layout, theta^(0), the clients' trainer, the episodes of a round and a global model's
evaluation, so that neither knows which learner it federates.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from feddpr_core.config import ExperimentConfig
from feddpr_sim.observation import ObservationLayout

from .networks import ModelLayout, build_layout


def is_critic(cfg: ExperimentConfig) -> bool:
    return cfg.fl.learner == "target_critic"


def model_layout(cfg: ExperimentConfig) -> ModelLayout:
    """Return the layout of the vector the clients upload and the server aggregates."""
    if is_critic(cfg):
        from .critic_learner import critic_layout
        return critic_layout()
    return build_layout(ObservationLayout(cfg.env).obs_dim, cfg.ppo)


def initial_parameters(cfg: ExperimentConfig, layout: ModelLayout) -> np.ndarray:
    """theta^(0): the PPO initialisation, or the critic's zeros (no fit yet)."""
    if is_critic(cfg):
        return np.zeros(layout.total_size, dtype=np.float32)
    from .imitation import initial_parameters as ppo_initial
    return ppo_initial(cfg, layout)


def make_trainer(cfg: ExperimentConfig, layout: ModelLayout, rows: Sequence[int], seed: int):
    """Return the batched clients of world ``rows`` (0-based): LocalTrainer or the critic's."""
    if is_critic(cfg):
        from .critic_learner import TargetCriticLearner
        return TargetCriticLearner(cfg, layout, rows, seed)
    from .client import LocalTrainer
    return LocalTrainer(cfg, layout, rows, seed)


def episodes_per_update(cfg: ExperimentConfig) -> int:
    """Episodes between two ``update`` calls: a PPO iteration's, or the critic's round."""
    return 1 if is_critic(cfg) else cfg.ppo.episodes_per_iteration


def round_episode_seeds(cfg: ExperimentConfig, round_index: int) -> list[list[int]]:
    """Return a round's world seeds, a list per update: episode e is episode_seed(seed, e)."""
    from .client import episode_seeds_for
    if is_critic(cfg):
        from feddpr_sim.world import episode_seed
        return [[int(episode_seed(cfg.fl.seed, round_index))]]
    return [episode_seeds_for(cfg, round_index, i) for i in range(cfg.fl.local_iterations)]


def max_num_samples(cfg: ExperimentConfig) -> int:
    """Return the most samples an upload can claim: a round's transitions, or every episode."""
    if is_critic(cfg):
        return cfg.fl.rounds
    return cfg.episodes_per_round * cfg.env.episode_steps


def evaluate(cfg: ExperimentConfig, layout: ModelLayout, params: np.ndarray,
             seeds: Sequence[int], world=None) -> dict[str, Any]:
    """Evaluate a global model on the episodes of ``seeds`` (evaluation.evaluate's result)."""
    from .evaluation import evaluate as evaluate_policy
    if not is_critic(cfg):
        return evaluate_policy(cfg, layout, params, seeds, world)
    from .critic_learner import CriticPilot
    from .evaluation import fly_episodes
    if world is None:
        from feddpr_sim.world import FleetWorld
        world = FleetWorld(cfg.env)
    return fly_episodes(world, seeds, CriticPilot(cfg, params, world.num_uavs))
