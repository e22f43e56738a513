"""Scenario builders shared by the simulator tests."""
from __future__ import annotations

import dataclasses

import numpy as np

from feddpr_core.config import EnvConfig, load_config
from feddpr_sim.world import FleetWorld

FAR_CORNER_M = (1.0, 1.0)  # park UEs here when a test wants them out of coverage


def env_config(**overrides) -> EnvConfig:
    """Table 2 defaults with overrides (e.g. no obstacles, few UEs)."""
    return dataclasses.replace(load_config().env, **overrides)


def blank_world(num_ues: int = 5, uav_ids=(1,), **overrides) -> FleetWorld:
    """Return a world without random no-fly zones; UEs parked in a corner; reset with seed 0."""
    cfg = env_config(num_ues=num_ues, obstacles_min=0, obstacles_max=0, **overrides)
    world = FleetWorld(cfg, uav_ids=list(uav_ids))
    world.reset(0)
    j = world.num_uavs
    world.set_state(ue_positions_m=np.broadcast_to(FAR_CORNER_M, (j, num_ues, 2)))
    return world
