"""The C fleet step (feddpr_sim/native) gives the numpy step's bits, on every output."""
import os
import subprocess
import sys

import numpy as np
import pytest

from feddpr_sim import native
from feddpr_core.config import load_config
from feddpr_sim.world import FleetWorld


def _bits(array) -> bytes:
    return np.ascontiguousarray(array).view(np.uint8).tobytes()


def _numpy_world(env_cfg) -> FleetWorld:
    world = FleetWorld(env_cfg)
    world._native = None       # what a machine without a C compiler runs
    return world


def _first_difference(a, b) -> str | None:
    if _bits(a.obs) != _bits(b.obs):
        return "obs"
    if _bits(a.reward) != _bits(b.reward) or a.done != b.done:
        return "reward/done"
    for name in a.info._fields:
        if _bits(getattr(a.info, name)) != _bits(getattr(b.info, name)):
            return name
    return None


def test_the_c_step_is_built_here():
    assert native.load() is not None, native.unavailable_reason


CASES = {
    "paper": [],
    "k_max cut": ["env.k_max=2"],
    "backlog rule": ["env.service_rule=backlog"],
    "small map": ["env.map_size_m=160", "env.obstacles_max=10"],
    "no observed zones": ["env.observed_obstacles=0"],
    "fewer zones than observed": ["env.obstacles_min=2", "env.obstacles_max=3"],
    "homogeneous": ["env.heterogeneity_alpha=0.0"],
    "3 UAVs, 7 UEs": ["env.num_uavs=3", "env.num_ues=7", "fl.min_clients=3"],
}


@pytest.mark.parametrize("overrides", CASES.values(), ids=CASES.keys())
def test_c_step_matches_numpy_bit_for_bit(overrides):
    cfg = load_config(None, overrides).env
    fast, reference = FleetWorld(cfg), _numpy_world(cfg)
    rng = np.random.default_rng(7)
    seen = {"collision": 0, "wall": 0, "cut": 0}
    for episode in range(3):
        assert _bits(fast.reset(episode)) == _bits(reference.reset(episode))
        assert fast._native_static is not None      # the C step is what is compared
        scale = (0.5, 3.0, 20.0)[episode]           # gentle, wall-bound, reckless flights
        for t in range(cfg.episode_steps):
            action = rng.standard_normal((cfg.num_uavs, 2)) * scale
            action = action.astype(np.float32 if t % 2 else np.float64)
            if t == 5:
                action[0, 0], action[-1, 1] = np.nan, -np.inf
            if t % 11 == 0:
                action[:] = 0.0
            if t % 17 == 0:   # signed zeros: numpy's complex product has rules of its own
                action[0], action[1] = (0.5, -0.0), (-0.0, -0.25)
            a, b = fast.step(action), reference.step(action)
            assert _first_difference(a, b) is None, (episode, t, _first_difference(a, b))
            seen["collision"] += int(b.info.collision.sum())
            seen["wall"] += int(((b.info.position_m == 0.0)
                                 | (b.info.position_m == cfg.map_size_m)).sum())
            seen["cut"] += int((b.info.served_ue_mask.sum(1) < (b.obs[:, 8 + 3 * cfg.num_ues:
                                8 + 4 * cfg.num_ues] > 0.5).sum(1)).any())
        assert repr(fast.episode_metrics()) == repr(reference.episode_metrics())
    # the branches that differ from the plain path were all taken
    assert seen["collision"] > 0 and seen["wall"] > 0
    if cfg.k_max == 2:
        assert seen["cut"] > 0


def test_state_with_fractional_aoi_steps_with_numpy_and_still_matches():
    cfg = load_config(None, []).env
    fast, reference = FleetWorld(cfg), _numpy_world(cfg)
    for world in (fast, reference):
        world.reset(3)
        world.set_state(ue_aoi_s=np.full((cfg.num_uavs, cfg.num_ues), 2.5))
    assert fast._native_static is None          # its row sums would not be exact
    action = np.full((cfg.num_uavs, 2), 0.3)
    assert _first_difference(fast.step(action), reference.step(action)) is None
    fast.reset(4)
    assert fast._native_static is not None      # a new episode is integer-valued again


def test_inactive_uavs_and_a_long_time_step_take_the_numpy_step():
    cfg = load_config(None, []).env
    world = FleetWorld(cfg)
    world.reset(0)
    active = np.ones(cfg.num_uavs, dtype=bool)
    active[2] = False
    reference = _numpy_world(cfg)
    reference.reset(0)
    action = np.full((cfg.num_uavs, 2), 0.8)
    a, b = world.step(action, active), reference.step(action, active)
    assert _first_difference(a, b) is None and not a.info.active[2]
    slow = FleetWorld(load_config(None, ["env.step_s=0.5"]).env)
    assert slow._native is None


def test_bad_action_shape_is_refused_on_the_c_path_too():
    world = FleetWorld(load_config(None, []).env)
    world.reset(0)
    with pytest.raises(ValueError, match=r"actions must have shape \(10, 2\)"):
        world.step(np.zeros((10, 3)))


def test_feddpr_native_0_turns_it_off(tmp_path):
    code = ("from feddpr_sim import native; m = native.load(); "
            "print(m is None, native.unavailable_reason)")
    env = {**os.environ, "FEDDPR_NATIVE": "0", "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout
    assert out.strip() == "True FEDDPR_NATIVE=0"


def test_a_missing_compiler_falls_back_with_a_warning(tmp_path):
    code = ("import warnings, numpy as np\n"
            "from feddpr_sim import native\n"
            "from feddpr_core.config import load_config\n"
            "from feddpr_sim.world import FleetWorld\n"
            "with warnings.catch_warnings(record=True) as caught:\n"
            "    warnings.simplefilter('always')\n"
            "    world = FleetWorld(load_config(None, []).env)\n"
            "world.reset(0); world.step(np.zeros((10, 2)))\n"
            "print(world._native is None, [str(w.message)[:40] for w in caught])\n")
    env = {**os.environ, "CC": str(tmp_path / "no-such-cc"),
           "FEDDPR_NATIVE_CACHE": str(tmp_path / "cache"),
           "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout
    assert out.startswith("True ['feddpr_sim: the C fleet step is unavai")
