"""Shared helpers for the agents tests: configs and a tiny training loop on the toy task."""

from feddpr_core.config import load_config
from feddpr_agents.client import LocalTrainer
from feddpr_agents.networks import build_layout, init_parameters
from feddpr_agents.toy_env import PointMassFleet

TOY_OBS_DIM = 6


def toy_config(method="fedavg", steps=20, **extra):
    overrides = {"method.name": method, "env.episode_steps": steps}
    overrides.update(extra)
    return load_config(overrides=overrides)


def train_rounds(cfg, client_ids, rounds, num_uavs=3, seed=0, trainer=None, start_round=0,
                 global_params=None):
    """Train locally without FedAvg: every round starts from the same fixed global model.

    So a client's result depends only on its own stream (what the determinism tests need).
    """
    layout = build_layout(TOY_OBS_DIM, cfg.ppo)
    world = PointMassFleet(num_uavs, cfg.env.episode_steps, TOY_OBS_DIM)
    if trainer is None:
        trainer = LocalTrainer(cfg, layout, client_ids, seed)
    g = init_parameters(layout, 7) if global_params is None else global_params
    stats = []
    for r in range(start_round, start_round + rounds):
        trainer.start_round(r, g, 2e-3)
        for i in range(cfg.fl.local_iterations):
            stats.append(trainer.collect_and_update(world, [1000 * r + i]))
    return trainer, stats
