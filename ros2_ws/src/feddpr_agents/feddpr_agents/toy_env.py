"""A tiny batched continuous-control task with FleetWorld's interface, for tests and timing.

J independent 2-D point masses, each must reach its own goal. Row j depends only on the seed
and j, so training a subset of rows is the same task as training all of them.

obs_j = [p, v, g - p, 0...] (obs_dim >= 6, zero-padded); action = acceleration in [-1, 1]^2;
v <- 0.1 a, p <- clip(p + v, -1, 1); reward = reward_gain * (progress towards the goal this
step) - 0.1 * reward_gain * ||g - p||: dense, so a few dozen PPO iterations visibly learn it,
and staying put earns a clearly negative return.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class ToyStepResult(NamedTuple):
    obs: np.ndarray
    reward: np.ndarray
    done: bool
    info: dict


class PointMassFleet:
    action_dim = 2

    def __init__(self, num_uavs: int = 3, episode_steps: int = 150, obs_dim: int = 6,
                 reward_gain: float = 100.0):
        if obs_dim < 6:
            raise ValueError("obs_dim must be >= 6")
        self.num_uavs, self.episode_steps, self.obs_dim = num_uavs, episode_steps, obs_dim
        self.reward_gain = reward_gain
        self.step_index = 0
        self._obs = np.zeros((num_uavs, obs_dim), dtype=np.float32)

    def reset(self, seed: int) -> np.ndarray:
        starts, goals = [], []
        for j in range(self.num_uavs):
            rng = np.random.default_rng(np.random.SeedSequence([int(seed), j]))
            starts.append(rng.uniform(-0.9, 0.9, 2))
            goals.append(rng.uniform(-0.9, 0.9, 2))
        self.pos = np.array(starts)
        self.goal = np.array(goals)
        self.vel = np.zeros((self.num_uavs, 2))
        self.step_index = 0
        self.cumulative_reward = np.zeros(self.num_uavs)
        return self._observe()

    def _observe(self) -> np.ndarray:
        self._obs[:, 0:2] = self.pos
        self._obs[:, 2:4] = self.vel
        self._obs[:, 4:6] = self.goal - self.pos
        return self._obs.copy()

    def step(self, actions: np.ndarray, active: np.ndarray | None = None) -> ToyStepResult:
        accel = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        if active is not None:
            accel = accel * np.asarray(active, dtype=bool)[:, None]
        self.vel = 0.1 * accel
        before = np.linalg.norm(self.goal - self.pos, axis=1)
        self.pos = np.clip(self.pos + self.vel, -1.0, 1.0)
        distance = np.linalg.norm(self.goal - self.pos, axis=1)
        reward = (self.reward_gain * (before - distance - 0.1 * distance)).astype(np.float32)
        self.cumulative_reward += reward
        self.step_index += 1
        done = self.step_index >= self.episode_steps
        return ToyStepResult(self._observe(), reward, done, {"distance": distance})

    def episode_metrics(self) -> dict:
        """Return metrics nested as FleetWorld's EpisodeMetrics are (steps, per_uav, fleet)."""
        distance = np.linalg.norm(self.goal - self.pos, axis=1)
        return {"steps": self.step_index,
                "per_uav": {"cumulative_reward": self.cumulative_reward.copy(),
                            "final_distance": distance},
                "fleet": {"cumulative_reward": float(self.cumulative_reward.mean()),
                          "final_distance": float(distance.mean())}}
