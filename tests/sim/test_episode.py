"""Seeds, determinism, episode length, layouts and the read-only state of FleetWorld."""
import numpy as np
import pytest

from feddpr_sim import world as world_module
from feddpr_core.config import load_config
from feddpr_sim.world import FleetWorld, episode_seed

from sim_scenarios import env_config


def rollout(world: FleetWorld, seed: int, action_seed: int = 7, steps: int | None = None):
    rng = np.random.default_rng(action_seed)
    observations, rewards = [world.reset(seed)], []
    for _ in range(steps or world.cfg.episode_steps):
        result = world.step(rng.uniform(-1.0, 1.0, size=(world.num_uavs, 2)))
        observations.append(result.obs)
        rewards.append(result.reward)
    return np.array(observations), np.array(rewards)


def test_same_seed_gives_identical_trajectories():
    cfg = load_config().env
    obs_a, rew_a = rollout(FleetWorld(cfg), seed=42, steps=40)
    obs_b, rew_b = rollout(FleetWorld(cfg), seed=42, steps=40)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)


def test_reset_replays_an_episode_in_the_same_world():
    world = FleetWorld(load_config().env)
    obs_a, rew_a = rollout(world, seed=5, steps=20)
    rollout(world, seed=6, steps=3)
    obs_b, rew_b = rollout(world, seed=5, steps=20)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)


def test_different_seeds_draw_different_obstacles_and_starts():
    world = FleetWorld(load_config().env)
    world.reset(1)
    centers_1, starts_1 = np.array(world.obstacle_centers_m), np.array(world.position_m)
    world.reset(2)
    assert not np.array_equal(centers_1, world.obstacle_centers_m)
    assert not np.array_equal(starts_1, world.position_m)


def test_ue_layout_is_stationary_and_depends_on_layout_seed_and_uav():
    world = FleetWorld(load_config().env)
    world.reset(1)
    layout = np.array(world.ue_positions_m)
    world.reset(2)
    np.testing.assert_array_equal(layout, world.ue_positions_m)
    assert not np.array_equal(layout[0], layout[1])  # each area has its own layout
    other = FleetWorld(env_config(ue_layout_seed=99))
    assert not np.array_equal(layout, other.ue_positions_m)
    assert layout.min() >= 0.0 and layout.max() <= 300.0


def test_per_episode_layouts_are_drawn_from_the_episode_seed():
    fixed, fresh = FleetWorld(load_config().env), FleetWorld(env_config(ue_layout="per_episode"))
    fixed.reset(1)
    starts, layouts = {}, {}
    for seed in (1, 2, 1):
        fresh.reset(seed)
        starts.setdefault(seed, []).append(np.array(fresh.position_m))
        layouts.setdefault(seed, []).append(np.array(fresh.ue_positions_m))
    np.testing.assert_array_equal(layouts[1][0], layouts[1][1])      # replayable
    assert not np.array_equal(layouts[1][0], layouts[2][0])          # unseen at a new seed
    assert not np.array_equal(layouts[1][0], fixed.ue_positions_m)
    np.testing.assert_array_equal(starts[1][0], fixed.position_m)    # starts, zones unchanged
    fresh.reset(2)
    fresh.step(np.zeros((fresh.num_uavs, 2)))               # the step (C or numpy) sees it
    field = next(f for f in fresh.layout.fields if f.name == "ue_relative_position")
    expected = ((fresh.ue_positions_m - fresh.position_m[:, None]) / 300.0).reshape(
        fresh.num_uavs, -1).astype(np.float32)
    np.testing.assert_allclose(fresh.observe()[:, field.slice], expected, atol=1e-6)
    with pytest.raises(Exception, match="env.ue_layout"):
        env_config(ue_layout="shuffled")


def test_an_area_does_not_depend_on_the_rest_of_the_fleet():
    fleet = FleetWorld(load_config().env)
    single = FleetWorld(load_config().env, uav_ids=[4])
    obs_fleet, obs_single = fleet.reset(11), single.reset(11)
    np.testing.assert_array_equal(obs_fleet[3], obs_single[0])
    np.testing.assert_array_equal(fleet.obstacles(3)[0], single.obstacles(0)[0])


def test_obstacle_count_radius_and_start_clearance():
    cfg = load_config().env
    world = FleetWorld(cfg)
    for seed in range(30):
        world.reset(seed)
        counts = world.obstacle_count
        assert ((counts >= cfg.obstacles_min) & (counts <= cfg.obstacles_max)).all()
        for row in range(world.num_uavs):
            centers, radii = world.obstacles(row)
            assert len(radii) == counts[row]
            assert ((radii >= cfg.obstacle_radius_min_m)
                    & (radii <= cfg.obstacle_radius_max_m)).all()
            gap = np.linalg.norm(centers - world.position_m[row], axis=1) - radii
            assert gap.min() > 0.0  # no zone covers the start
        padded = world.obstacle_radii_m
        for row in range(world.num_uavs):
            assert (padded[row, counts[row]:] == 0.0).all()


def test_obstacle_placement_fails_loudly_when_it_cannot_finish(monkeypatch):
    monkeypatch.setattr(world_module, "_OBSTACLE_MAX_ROUNDS", 0)
    world = FleetWorld(env_config(obstacles_min=1, obstacles_max=2))
    with pytest.raises(RuntimeError, match="no-fly zones"):
        world.reset(0)


def test_episode_ends_after_episode_steps_and_refuses_more():
    world = FleetWorld(env_config(episode_steps=5))
    world.reset(3)
    dones = [world.step(np.zeros((10, 2))).done for _ in range(5)]
    assert dones == [False, False, False, False, True]
    assert world.done and world.step_index == 5
    with pytest.raises(RuntimeError, match="done"):
        world.step(np.zeros((10, 2)))
    world.reset(3)
    assert world.step_index == 0 and not world.done


def test_step_before_reset_is_refused():
    with pytest.raises(RuntimeError, match="reset"):
        FleetWorld(load_config().env).step(np.zeros((10, 2)))


def test_no_uav_ever_enters_a_no_fly_zone_or_leaves_its_area():
    world = FleetWorld(load_config().env)
    rng = np.random.default_rng(0)
    for seed in range(3):
        world.reset(seed)
        while not world.done:
            info = world.step(rng.choice([-1.0, 1.0], size=(10, 2))).info
            for row in range(10):
                centers, radii = world.obstacles(row)
                gap = np.linalg.norm(centers - info.position_m[row], axis=1) - radii
                assert gap.min() >= 0.0
            assert info.position_m.min() >= 0.0 and info.position_m.max() <= 300.0
            assert np.linalg.norm(info.velocity_mps, axis=1).max() <= 20.0 + 1e-9


def test_full_episode_metrics_are_consistent():
    world = FleetWorld(load_config().env)
    _, rewards = rollout(world, seed=9)
    m = world.episode_metrics()
    assert m.steps == 150
    np.testing.assert_allclose(m.per_uav.cumulative_reward, rewards.sum(axis=0))
    assert m.fleet.cumulative_reward == pytest.approx(rewards.sum(axis=0).mean())
    assert m.fleet.energy_efficiency_kbits_per_j == pytest.approx(
        8.0 * m.fleet.total_data_kb / m.fleet.total_energy_j)
    assert m.fleet.total_energy_j >= 150 * 10 * 125.0  # nobody flies below the power minimum
    # Never-served UEs hold the oldest AoI (t), so the all-UE mean bounds the served mean.
    assert (m.per_uav.avg_aoi_all_s >= m.per_uav.avg_aoi_s - 1e-9).all()
    assert (m.per_uav.avg_aoi_s >= 0.0).all()


def test_state_arrays_are_read_only():
    world = FleetWorld(load_config().env)
    world.reset(0)
    for array in (world.position_m, world.velocity_mps, world.ue_positions_m, world.ue_aoi_s,
                  world.obstacle_centers_m, world.obstacle_radii_m, world.rotor_area_m2):
        with pytest.raises(ValueError):
            array[...] = 0


def test_state_array_shapes():
    world = FleetWorld(load_config().env)
    world.reset(0)
    assert world.position_m.shape == (10, 2) and world.velocity_mps.shape == (10, 2)
    assert world.ue_positions_m.shape == (10, 50, 2) and world.ue_aoi_s.shape == (10, 50)
    assert world.obstacle_centers_m.shape[::2] == (10, 2)
    assert world.obstacle_radii_m.shape[0] == 10 and world.obstacle_count.shape == (10,)
    np.testing.assert_allclose(world.coverage_radius_m[[0, -1]], [50.5, 55.0])


def test_episode_seed_is_deterministic_and_spreads():
    seeds = {episode_seed(0, e) for e in range(1000)}
    assert len(seeds) == 1000
    assert episode_seed(3, 17) == episode_seed(3, 17)
    assert episode_seed(3, 17) != episode_seed(4, 17)
    assert all(0 <= s < 2 ** 63 for s in seeds)
    with pytest.raises(ValueError):
        episode_seed(-1, 0)


def test_reset_rejects_bad_seeds():
    world = FleetWorld(load_config().env)
    for bad in (-1, 1.5, "3", None):
        with pytest.raises(ValueError):
            world.reset(bad)
