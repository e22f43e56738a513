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

from feddpr_core.config import ExperimentConfig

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


class Pilot:
    """A trained model flying J UAVs: observation rows in, world actions out.

    ``params`` (P,) flies every UAV, (J, P) one model each; ``action`` ("sample" | "mean",
    default ``ppo.eval_action``). Sampled actions draw their noise from the generator that
    ``reset(seed)`` seeds, so a flight is a pure function of model, seed and observations.
    The policy's output goes through the configured ``ActionAdapter`` (velocity commands,
    the obstacle shield) as in training.
    """

    def __init__(self, cfg: ExperimentConfig, layout: ModelLayout, params: np.ndarray,
                 num_uavs: int, action: str | None = None):
        self.action_mode = cfg.ppo.eval_action if action is None else action
        if self.action_mode not in ("sample", "mean"):
            raise ValueError(f"unknown evaluation action {self.action_mode!r}")
        params = np.asarray(params, dtype=np.float32)
        j = num_uavs
        if params.shape == (layout.total_size,):
            params = np.broadcast_to(params, (j, layout.total_size))
        if params.shape != (j, layout.total_size):
            raise ValueError(f"params must be ({layout.total_size},) or ({j}, "
                             f"{layout.total_size}), got {params.shape}")
        self.adapter = ActionAdapter.for_config(cfg)
        self.model = BatchedModel(layout)
        tensors = self.model.split(torch.from_numpy(np.ascontiguousarray(params)))
        self.policy = self.model.layers(tensors, "policy")
        self.std = torch.exp(self.model.log_std(tensors)[:, 0]).numpy()          # (J, 2)
        self.obs_t = torch.zeros(j, 1, layout.obs_dim)
        self.rng = None

    def reset(self, seed: int) -> None:
        """Seed the action noise for an episode (``SeedSequence([seed, 0xE7A1])``)."""
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), EVAL_NOISE_STREAM]))

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Return the world actions (J, 2) for the observations (J, obs_dim)."""
        with torch.inference_mode():
            self.obs_t.copy_(torch.from_numpy(np.asarray(obs, dtype=np.float32)).unsqueeze(1))
            action = self.model.mlp(self.obs_t, self.policy)[:, 0].numpy()
        if self.action_mode == "sample":
            if self.rng is None:
                raise RuntimeError("Pilot.reset(seed) seeds the sampled actions; call it first")
            action = action + self.std * self.rng.standard_normal(action.shape,
                                                                  dtype=np.float32)
        return self.adapter(np.clip(action, -1.0, 1.0), obs)


def evaluate(cfg: ExperimentConfig, layout: ModelLayout, params: np.ndarray,
             seeds: Sequence[int], world=None, action: str | None = None) -> dict[str, Any]:
    """Evaluate ``params`` on the world's episodes of ``seeds``.

    ``params`` (P,) is the global model for every UAV, or (J, P) one per UAV. Returns the
    world's episode metrics averaged over ``seeds`` (for FleetWorld: ``per_uav`` arrays (J,)
    and ``fleet`` scalars of energy efficiency [Kbits/J], average AoI [s], cumulative reward,
    ...) plus ``num_episodes``. ``world`` defaults to a fresh ``FleetWorld(cfg.env)``;
    ``action`` ("sample" | "mean") overrides ``cfg.ppo.eval_action``.
    """
    if world is None:
        from feddpr_sim.world import FleetWorld
        world = FleetWorld(cfg.env)
    return fly_episodes(world, seeds, Pilot(cfg, layout, params, world.num_uavs, action))


def fly_episodes(world, seeds: Sequence[int], pilot) -> dict[str, Any]:
    """Fly ``pilot`` (reset(seed), act(obs)) on the episodes of ``seeds``; mean metrics.

    A pilot with ``wants_step_state`` (the target critic) also takes each step's
    ``feddpr_sim.step_state.StepState`` before it acts.
    """
    from feddpr_sim.step_state import step_state

    if len(seeds) == 0:
        raise ValueError("evaluate needs at least one seed")
    wants_state = getattr(pilot, "wants_step_state", False)
    results = []
    for seed in seeds:
        obs = world.reset(int(seed))
        pilot.reset(int(seed))
        if wants_state:
            pilot.take_step_state(step_state(world))
        done = False
        while not done:
            result = world.step(pilot.act(obs))
            obs, done = result.obs, bool(result.done)
            if wants_state:
                pilot.take_step_state(step_state(world, result.info))
        results.append(_as_tree(world.episode_metrics()))
    summary = _mean_tree(results)
    summary["num_episodes"] = len(results)
    return summary
