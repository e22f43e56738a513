"""The Gymnasium view and the package's import hygiene."""
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import feddpr_sim.gym_env as gym_env
from feddpr_core.config import load_config
from feddpr_sim.world import FleetWorld

from sim_scenarios import env_config

PACKAGE_DIR = Path(gym_env.__file__).parent


def test_env_checker_passes_without_warnings():
    env = gym.make(gym_env.ENV_ID, uav_id=10)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_registered_id_makes_the_env():
    env = gym.make("feddpr/UavMec-v0", env_cfg=env_config(num_ues=20), uav_id=2)
    assert isinstance(env.unwrapped, gym_env.UavMecEnv)
    assert env.observation_space.shape == (8 + 4 * 20 + 15,)
    assert env.action_space.shape == (2,)


def test_single_uav_view_matches_the_fleet():
    env = gym_env.UavMecEnv(uav_id=7)
    fleet = FleetWorld(load_config().env)
    obs, _ = env.reset(seed=321)
    np.testing.assert_array_equal(obs, fleet.reset(321)[6])
    action = np.array([0.3, -1.0], dtype=np.float32)
    actions = np.zeros((10, 2))
    actions[6] = action
    obs, reward, terminated, truncated, info = env.step(action)
    result = fleet.step(actions)
    np.testing.assert_array_equal(obs, result.obs[6])
    assert reward == result.reward[6] and not terminated and not truncated
    assert info["energy_j"] == result.info.energy_j[6]


def test_episode_truncates_at_the_time_limit():
    env = gym_env.UavMecEnv(env_cfg=env_config(episode_steps=4), uav_id=1)
    env.reset(seed=0)
    flags = [env.step(env.action_space.sample())[2:4] for _ in range(4)]
    assert flags == [(False, False)] * 3 + [(False, True)]
    with pytest.raises(RuntimeError):
        env.step(env.action_space.sample())


def test_unseeded_reset_is_reproducible_from_the_first_seed():
    a, b = gym_env.UavMecEnv(uav_id=1), gym_env.UavMecEnv(uav_id=1)
    a.reset(seed=5)
    b.reset(seed=5)
    np.testing.assert_array_equal(a.reset()[0], b.reset()[0])


@pytest.mark.parametrize("bad_id", [0, 11, 2.5])
def test_uav_id_must_name_a_fleet_member(bad_id):
    with pytest.raises(ValueError):
        gym_env.UavMecEnv(uav_id=bad_id)


def test_make_fleet_env_returns_the_vectorized_world():
    fleet = gym_env.make_fleet_env(env_config(num_uavs=3))
    assert isinstance(fleet, FleetWorld) and fleet.num_uavs == 3 and fleet.uav_ids == (1, 2, 3)


def test_package_import_is_light():
    code = ("import sys; import feddpr_core, feddpr_sim, feddpr_sim.world; "
            "heavy = {'gymnasium', 'torch', 'rclpy'} & set(sys.modules); "
            "assert not heavy, heavy")
    src = PACKAGE_DIR.parent.parent
    subprocess.run([sys.executable, "-c", code], check=True,
                   env={"PYTHONPATH": f"{PACKAGE_DIR.parent}:{src / 'feddpr_core'}"})
