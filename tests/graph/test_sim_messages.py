"""The sim's messages built without DDS: EpisodeMetrics, and the step state of the lockstep."""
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


def test_a_fleet_observation_carries_the_exact_step_state_and_the_maps_at_step_0():
    """What a planning client reads back is the world's state, float64 and unrounded."""
    from feddpr_msgs.msg import FleetObservation
    from feddpr_sim.sim_messages import fill_step_state, read_step_state
    from feddpr_sim.step_state import step_state

    cfg = load_config(None, {"env.num_uavs": 3, "fl.min_clients": 3, "env.episode_steps": 40})
    world = FleetWorld(cfg.env)
    world.reset(episode_seed(cfg.fl.seed, 0))
    at_reset = step_state(world)
    assert at_reset.position_m.tobytes() == np.array(world.position_m).tobytes()
    info = world.step(np.full((3, 2), 0.37)).info
    after_step = step_state(world, info)
    assert after_step.data_kbit.tolist() == (8 * info.data_kb).tolist()
    assert after_step.energy_j.min() > 0 and not after_step.areas
    for sent in (at_reset, after_step):
        msg = FleetObservation()
        fill_step_state(msg, sent, [1, 2, 3])
        got = read_step_state(msg)
        for name in ("position_m", "velocity_mps", "energy_j", "data_kbit"):
            assert getattr(got, name).tobytes() == getattr(sent, name).tobytes(), name
        assert [a.uav_id for a in msg.areas] == ([1, 2, 3] if sent is at_reset else [])
        for row, area in enumerate(got.areas):
            assert area.ue_positions_m.tobytes() == \
                np.array(world.ue_positions_m[row]).tobytes()
            centres, radii = world.obstacles(row)
            assert area.no_fly_centres_m.tobytes() == np.array(centres).tobytes()
            assert area.no_fly_radii_m.tobytes() == np.array(radii).tobytes()
