"""Gymnasium view of the simulator: one UAV's task area, or the whole fleet.

``import feddpr_sim.gym_env`` registers ``feddpr/UavMec-v0``::

    import gymnasium as gym
    import feddpr_sim.gym_env
    env = gym.make("feddpr/UavMec-v0", uav_id=3)              # Table 2 defaults
    env = gym.make("feddpr/UavMec-v0", env_cfg=cfg.env, uav_id=10)

The single-UAV view is a ``FleetWorld`` holding only UAV ``uav_id``; since each task area depends
only on its UAV id and the seeds, it sees exactly what that UAV sees in the full fleet. The
episode ends by the time limit: ``truncated`` is True after ``env.episode_steps`` steps and
``terminated`` is always False (a collision is penalized, not terminal).

``make_fleet_env(env_cfg)`` returns the vectorized ``FleetWorld`` of all J UAVs, the form the
trainers use.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from feddpr_core.config import EnvConfig, load_config

from .world import FleetWorld

ENV_ID = "feddpr/UavMec-v0"


class UavMecEnv(gym.Env):
    """Single-UAV Gymnasium environment of the UAV-MEC model (paper section 2).

    Observation: ``Box(layout.low, layout.high, (obs_dim,), float32)`` (docs/simulator.md).
    Action: ``Box(-1, 1, (2,), float32)``, the normalized acceleration of eq. (4).
    Reward: eq. (10). ``info`` carries the step's physical quantities (energy_j, data_kb,
    num_served, aoi_served_mean_s, aoi_all_mean_s, collision, position_m, velocity_mps).
    """

    metadata = {"render_modes": []}

    def __init__(self, env_cfg: EnvConfig | None = None, uav_id: int = 1,
                 render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} is not supported (none are)")
        cfg = load_config().env if env_cfg is None else env_cfg
        if isinstance(uav_id, bool) or int(uav_id) != uav_id or not 1 <= uav_id <= cfg.num_uavs:
            raise ValueError(f"uav_id is 1-based and must lie in [1, {cfg.num_uavs}], "
                             f"got {uav_id!r}")
        self.render_mode = render_mode
        self.env_cfg = cfg
        self.uav_id = int(uav_id)
        self.world = FleetWorld(cfg, uav_ids=[self.uav_id])
        layout = self.world.layout
        self.observation_space = spaces.Box(low=layout.low.copy(), high=layout.high.copy(),
                                            dtype=np.float32)
        self.action_space = spaces.Box(low=-1.0, high=1.0, shape=(2,), dtype=np.float32)

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Without ``seed`` the world's seed is drawn from the env's own ``np_random``."""
        super().reset(seed=seed)
        world_seed = seed if seed is not None else int(self.np_random.integers(0, 2 ** 63 - 1))
        obs = self.world.reset(world_seed)
        return obs[0], {"world_seed": world_seed, "uav_id": self.uav_id}

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict]:
        result = self.world.step(np.asarray(action, dtype=np.float64).reshape(1, 2))
        info = result.info
        step_info = {
            "energy_j": float(info.energy_j[0]), "data_kb": float(info.data_kb[0]),
            "num_served": int(info.num_served[0]),
            "aoi_served_mean_s": float(info.aoi_served_mean_s[0]),
            "aoi_all_mean_s": float(info.aoi_all_mean_s[0]),
            "collision": bool(info.collision[0]),
            "position_m": info.position_m[0], "velocity_mps": info.velocity_mps[0],
        }
        return result.obs[0], float(result.reward[0]), False, bool(result.done), step_info


def make_fleet_env(env_cfg: EnvConfig | None = None) -> FleetWorld:
    """Return the whole fleet (UAVs 1..J) as one vectorized ``FleetWorld``."""
    return FleetWorld(load_config().env if env_cfg is None else env_cfg)


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point=f"{__name__}:UavMecEnv")
