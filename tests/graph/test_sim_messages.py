"""The sim's EpisodeMetrics message: what a ROS user reads of an episode, built without DDS."""
import numpy as np
import pytest
from builtin_interfaces.msg import Time

from feddpr_core.config import load_config
from feddpr_sim.sim_messages import FleetMessages
from feddpr_sim.world import FleetWorld, episode_seed


def test_episode_metrics_carry_each_uavs_energy_data_and_collisions():
    """Fleet and per-UAV energy (J), data (kbit) and collisions add up to the EE it reports."""
    cfg = load_config(None, {"env.num_uavs": 3, "fl.min_clients": 3, "env.episode_steps": 40})
    world = FleetWorld(cfg.env)
    world.reset(episode_seed(cfg.fl.seed, 0))
    rng = np.random.default_rng(0)
    while not world.done:
        world.step(rng.uniform(-1.0, 1.0, (3, 2)))
    msg = FleetMessages(cfg, world, [1, 2, 3], "map", 100.0).episode_metrics(
        0, np.ones(3, bool), Time(sec=1))
    uav_energy, uav_data = np.array(msg.uav_energy_j), np.array(msg.uav_data_kbit)
    assert msg.energy_j == pytest.approx(uav_energy.sum()) and msg.energy_j > 0
    assert msg.data_kbit == pytest.approx(uav_data.sum())
    assert msg.energy_efficiency == pytest.approx(msg.data_kbit / msg.energy_j)
    np.testing.assert_allclose(msg.uav_energy_efficiency, uav_data / uav_energy)
    assert msg.collisions == sum(msg.uav_collisions)
    assert list(msg.uav_collisions) == world.episode_metrics().per_uav.collisions.tolist()
