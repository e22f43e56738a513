"""The default configuration learns on FleetWorld (FedDPR, in-process Algorithm 1).

3 UAVs, full 150-step episodes, 50 rounds (~15-30 s on one core), evaluated on 3 held-out
seeds at round 0 and at the end. Deterministic from fl.seed, so not flaky. Measured (seed 0 /
seed 1): eval reward 1981 -> 3939 / 1600 -> 3414, eval EE 11.7 -> 14.8 / 11.2 -> 14.8 Kbits/J;
a policy that stays put (zero action) scores reward 6415, EE 10.6 on the same seeds.

Why two criteria: hovering over the start position serves the UEs under it every step with a
served-set AoI of 0, so its *reward* (6415) is above what 50 rounds of PPO reach; a model
that collapsed to "stay put" would pass a reward-only test. Its EE (10.6) is not above the
learned one, so the test asks for (a) reward clearly above round 0 and (b) EE clearly above
both round 0 and the stay-put policy, evaluated on the same seeds with the world core.
"""
import numpy as np

from feddpr_server.trainer import run_training
from feddpr_core.config import load_config
from feddpr_sim.world import FleetWorld

ROUNDS = 50
NUM_UAVS = 3


def _stay_put(cfg):
    """Zero action every step (the UAVs start at rest, so they never move)."""
    world = FleetWorld(cfg.env)
    rewards, ees = [], []
    for k in range(cfg.fl.eval_episodes):
        world.reset(cfg.fl.eval_seed + k)
        for _ in range(cfg.env.episode_steps):
            world.step(np.zeros((world.num_uavs, 2), dtype=np.float32))
        fleet = world.episode_metrics().fleet
        rewards.append(fleet.cumulative_reward)
        ees.append(fleet.energy_efficiency_kbits_per_j)
    return float(np.mean(rewards)), float(np.mean(ees))


def test_feddpr_defaults_learn_on_fleetworld(tmp_path):
    cfg = load_config(overrides={
        "method.name": "feddpr", "env.num_uavs": NUM_UAVS, "fl.min_clients": NUM_UAVS,
        "fl.rounds": ROUNDS, "fl.eval_interval": ROUNDS, "fl.eval_episodes": 3, "fl.seed": 0})
    summary = run_training(cfg, tmp_path / "run")
    assert summary["complete"]
    before, after = summary["initial_eval"], summary["final_eval"]
    hover_reward, hover_ee = _stay_put(cfg)

    assert after["reward"] > before["reward"] + 1000.0, (before, after)
    assert after["ee"] > before["ee"] + 2.0, (before, after)
    assert after["ee"] > hover_ee + 2.0, (hover_ee, after)
    # the stay-put policy itself fails the learning criterion: its EE is not above round 0's
    assert not hover_ee > before["ee"] + 2.0, (hover_reward, hover_ee, before)
