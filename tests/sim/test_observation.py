"""The observation layout: size, bounds and the meaning of each field."""
import numpy as np
import pytest

from feddpr_core.config import load_config
from feddpr_sim.observation import ObservationLayout
from feddpr_sim.world import FleetWorld

from sim_scenarios import blank_world, env_config


def test_obs_dim_and_field_order():
    layout = ObservationLayout(load_config().env)
    assert layout.obs_dim == 8 + 4 * 50 + 3 * 5 == 223
    names = [f.name for f in layout.fields]
    assert names == ["position", "velocity", "hardware", "time", "ue_relative_position",
                     "ue_aoi", "ue_in_coverage", "obstacles"]
    assert sum(f.size for f in layout.fields) == layout.obs_dim
    assert FleetWorld(load_config().env).obs_dim == 223


def test_parameter_count_of_the_model_for_this_obs_dim():
    d = ObservationLayout(load_config().env).obs_dim
    policy = d * 100 + 100 + 100 * 50 + 50 + 50 * 25 + 25 + 25 * 2 + 2 + 2
    value = d * 64 + 64 + 64 * 64 + 64 + 64 + 1
    assert policy + value == 47_340  # the number docs/simulator.md states


def test_every_observation_lies_in_the_bounds():
    world = FleetWorld(load_config().env)
    layout = world.layout
    rng = np.random.default_rng(1)
    for seed in range(3):
        obs = world.reset(seed)
        while True:
            assert obs.dtype == np.float32 and obs.shape == (10, layout.obs_dim)
            assert ((obs >= layout.low) & (obs <= layout.high)).all()
            if world.done:
                break
            obs = world.step(rng.choice([-1.0, 0.0, 1.0], size=(10, 2))).obs


def test_fields_encode_the_state():
    world = blank_world(num_ues=3, uav_ids=(1,))
    obs = world.set_state(position_m=[[75.0, 225.0]], velocity_mps=[[10.0, -5.0]],
                          ue_positions_m=[[[75.0, 265.0], [0.0, 0.0], [300.0, 300.0]]],
                          ue_aoi_s=[[0.0, 75.0, 150.0]],
                          obstacles=[(np.array([[100.0, 225.0], [75.0, 100.0]]),
                                      np.array([10.0, 20.0]))])[0]
    layout = world.layout

    def field(name):
        return obs[layout[name].slice]

    np.testing.assert_allclose(field("position"), [-0.5, 0.5])
    np.testing.assert_allclose(field("velocity"), [0.5, -0.25])
    np.testing.assert_allclose(field("hardware"), [0.06, 0.01, 0.05], atol=1e-6)
    assert field("time") == 0.0
    np.testing.assert_allclose(field("ue_relative_position"),
                               [0.0, 40 / 300, -0.25, -0.75, 0.75, 0.25], atol=1e-6)
    np.testing.assert_allclose(field("ue_aoi"), [0.0, 0.5, 1.0])
    np.testing.assert_array_equal(field("ue_in_coverage"), [1.0, 0.0, 0.0])
    # Nearest first (edge distances 15 m and 105 m), then three padded slots.
    np.testing.assert_allclose(field("obstacles"),
                               [25 / 300, 0.0, 0.5, 0.0, -125 / 300, 1.0] + [0.0] * 9,
                               atol=1e-6)
    world.step(np.zeros((1, 2)))
    assert world.observe()[0, layout["time"].start] == pytest.approx(1 / 150)


def test_obstacle_slots_pad_when_fewer_zones_than_observed():
    world = FleetWorld(env_config(obstacles_min=1, obstacles_max=2, observed_obstacles=4))
    obs = world.reset(0)
    slots = obs[:, world.layout["obstacles"].slice].reshape(10, 4, 3)
    counts = world.obstacle_count
    for row in range(10):
        assert (slots[row, :counts[row], 2] > 0).all()
        assert (slots[row, counts[row]:] == 0).all()


def test_hardware_bounds_grow_with_alpha():
    layout = ObservationLayout(env_config(heterogeneity_alpha=0.2))
    high = layout.high[layout["hardware"].slice]
    assert high[0] == pytest.approx(4.0)  # A_10 / 0.5 - 1 = 2 * 0.2 * 10
    world = FleetWorld(env_config(heterogeneity_alpha=0.2))
    obs = world.reset(0)
    assert ((obs >= layout.low) & (obs <= layout.high)).all()
