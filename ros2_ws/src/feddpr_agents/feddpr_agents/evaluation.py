"""Deterministic evaluation of a global model (or one model per UAV) on held-out layouts.

``ppo.eval_action`` picks the action: "sample" (default) draws a ~ N(mu(s), std^2) as in
training, with noise from a generator seeded by the evaluation seed alone (so an evaluation
is a pure function of the model and the seeds); "mean" acts with mu(s) (no noise). All J UAVs
run as one batched forward pass per step. Metrics are the world's ``episode_metrics()`` after
each full episode, averaged over the seeds (fl.eval_seed + k in the trainer, never used in
training).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

from feddpr_sim.config import ExperimentConfig

from feddpr_agents.action_space import ActionAdapter
from feddpr_agents.networks import BatchedModel, ModelLayout


def _as_tree(metrics: Any) -> Any:
    """Convert a NamedTuple / dict / number / array to nested dicts of float or float arrays."""
    if hasattr(metrics, "_asdict"):
        metrics = metrics._asdict()
    if isinstance(metrics, dict):
        return {k: _as_tree(v) for k, v in metrics.items()}
    return np.asarray(metrics, dtype=np.float64)


def _mean_tree(trees: list) -> Any:
    if isinstance(trees[0], dict):
        return {k: _mean_tree([t[k] for t in trees]) for k in trees[0]}
    mean = np.mean(np.stack(trees), axis=0)
    return float(mean) if mean.ndim == 0 else mean


EVAL_NOISE_STREAM = 0xE7A1    # spawn key of the evaluation noise: SeedSequence([seed, this])


def evaluate(cfg: ExperimentConfig, layout: ModelLayout, params: np.ndarray,
             seeds: Sequence[int], world=None, action: str | None = None) -> dict[str, Any]:
    """Evaluate ``params`` on the world's episodes of ``seeds``.

    ``params`` (P,) is the global model for every UAV, or (J, P) one per UAV. Returns the
    world's episode metrics averaged over ``seeds`` (for FleetWorld: ``per_uav`` arrays (J,)
    and ``fleet`` scalars of energy efficiency [Kbits/J], average AoI [s], cumulative reward,
    ...) plus ``num_episodes``. ``world`` defaults to a fresh ``FleetWorld(cfg.env)``;
    ``action`` ("sample" | "mean") overrides ``cfg.ppo.eval_action``.
    """
    action_mode = cfg.ppo.eval_action if action is None else action
    if action_mode not in ("sample", "mean"):
        raise ValueError(f"unknown evaluation action {action_mode!r}")
    if world is None:
        from feddpr_sim.world import FleetWorld
        world = FleetWorld(cfg.env)
    if len(seeds) == 0:
        raise ValueError("evaluate needs at least one seed")
    params = np.asarray(params, dtype=np.float32)
    j = world.num_uavs
    if params.shape == (layout.total_size,):
        params = np.broadcast_to(params, (j, layout.total_size))
    if params.shape != (j, layout.total_size):
        raise ValueError(f"params must be ({layout.total_size},) or ({j}, {layout.total_size}), "
                         f"got {params.shape}")
    adapter = ActionAdapter.for_config(cfg)
    model = BatchedModel(layout)
    theta = torch.from_numpy(np.ascontiguousarray(params))
    tensors = model.split(theta)
    policy = model.layers(tensors, "policy")
    std = torch.exp(model.log_std(tensors)[:, 0]).numpy()          # (J, 2)
    obs_t = torch.zeros(j, 1, layout.obs_dim)
    results = []
    with torch.inference_mode():
        for seed in seeds:
            obs = world.reset(int(seed))
            rng = np.random.default_rng(np.random.SeedSequence([int(seed), EVAL_NOISE_STREAM]))
            done = False
            while not done:
                obs_t.copy_(torch.from_numpy(np.asarray(obs, dtype=np.float32)).unsqueeze(1))
                action = model.mlp(obs_t, policy)[:, 0].numpy()
                if action_mode == "sample":
                    action = action + std * rng.standard_normal(action.shape, dtype=np.float32)
                action = adapter(np.clip(action, -1.0, 1.0), obs)
                result = world.step(action)
                obs, done = result.obs, bool(result.done)
            results.append(_as_tree(world.episode_metrics()))
    summary = _mean_tree(results)
    summary["num_episodes"] = len(results)
    return summary
