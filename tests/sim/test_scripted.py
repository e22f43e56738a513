"""Scripted floors (feddpr_sim.scripted): what a learned policy has to beat."""
import json
from pathlib import Path

import numpy as np
import pytest

from feddpr_core.config import load_config
from feddpr_sim.scripted import POLICIES, densest_points, evaluate_floor, make_policy
from feddpr_sim.world import FleetWorld

RUNS = Path(__file__).resolve().parents[2] / "results" / "runs"


@pytest.mark.parametrize("policy", ["hover", "random", "lawnmower"])
def test_the_committed_floors_come_out_of_the_module_bit_for_bit(policy):
    committed = sorted(RUNS.glob(f"floor-{policy}-k10-L300-a0.03-s1-*"))
    assert len(committed) == 1
    expected = json.loads((committed[0] / "floor.json").read_text())
    expected.pop("numerics", None)       # the machine that evaluated it, not the numbers
    assert evaluate_floor(load_config(overrides={"fl.seed": 1}), policy) == expected


def test_densest_point_holds_the_most_ues_outside_every_no_fly_zone():
    cfg = load_config(overrides={"env.num_uavs": 4, "fl.min_clients": 4})
    world = FleetWorld(cfg.env)
    world.reset(1_000_000)
    targets = densest_points(world)
    for row, target in enumerate(targets):
        ues, radius = world.ue_positions_m[row], world.coverage_radius_m[row]
        covered = int((np.hypot(*(ues - target).T) <= radius).sum())
        for probe in ues:     # no UE-centred disc holds more (the grid is 5 m fine)
            assert (np.hypot(*(ues - probe).T) <= radius).sum() <= covered + 2
        centers, radii = world.obstacles(row)
        assert np.all(np.hypot(*(centers - target).T) > radii)


def test_densest_hover_flies_around_no_fly_zones_and_beats_the_plain_floors():
    cfg = load_config(overrides={"fl.eval_episodes": 2})
    world = FleetWorld(cfg.env)
    policy = make_policy("densest_hover", cfg.env, seed=0)
    for episode in range(2):
        world.reset(cfg.fl.eval_seed + episode)
        policy.reset(world)
        while not world.step(policy.act(world)).done:
            pass
        assert world.episode_metrics().fleet.collisions == 0
    densest, hover, random = (evaluate_floor(cfg, p) for p in ("densest_hover", "hover",
                                                               "random"))
    assert densest["eval_ee"] > 1.5 * hover["eval_ee"]
    assert densest["eval_reward"] > max(hover["eval_reward"], random["eval_reward"])
    assert densest["policy"] == "densest_hover" and len(densest["ee_per_uav"]) == 10


def test_every_policy_acts_within_the_action_box_and_unknown_names_are_refused():
    cfg = load_config(overrides={"env.num_uavs": 3, "fl.min_clients": 3, "env.episode_steps": 10})
    world = FleetWorld(cfg.env)
    for name in POLICIES:
        policy = make_policy(name, cfg.env, seed=0)
        world.reset(5)
        policy.reset(world)
        while True:
            action = policy.act(world)
            assert action.shape == (3, 2) and np.all(np.abs(action) <= 1.0)
            if world.step(action).done:
                break
    with pytest.raises(ValueError, match="densest_hover"):
        make_policy("teleport", cfg.env, seed=0)


def test_densest_dash_reaches_the_densest_point_sooner_than_densest_hover():
    from feddpr_core.config import load_config
    from feddpr_sim.scripted import densest_points, make_policy
    from feddpr_sim.world import FleetWorld
    cfg = load_config()
    arrival = {}
    for name in ("densest_hover", "densest_dash"):
        world = FleetWorld(cfg.env)
        world.reset(1_000_000)
        policy = make_policy(name, cfg.env, 0)
        policy.reset(world)
        target = densest_points(world)
        steps = np.full(world.num_uavs, cfg.env.episode_steps)
        for t in range(cfg.env.episode_steps):
            world.step(policy.act(world))
            near = np.linalg.norm(world.position_m - target, axis=1) < 5.0
            steps = np.where(near & (steps == cfg.env.episode_steps), t, steps)
        arrival[name] = steps
    # without densest_hover's sliding a UAV can be held off behind a disc, so: most of them
    assert np.median(arrival["densest_dash"]) < 0.8 * np.median(arrival["densest_hover"])


def test_kmax_dash_flies_to_the_nearest_disc_of_k_max_ues_and_earns_more_than_densest_dash():
    cfg = load_config()
    world = FleetWorld(cfg.env)
    k_max = cfg.env.k_max
    rewards = {"densest_dash": [], "kmax_dash": []}
    for seed in (1_000_000, 1_000_001, 1_000_002):
        world.reset(seed)
        densest, capped = densest_points(world), densest_points(world, cap=k_max)
        for row in range(world.num_uavs):
            ues, radius = world.ue_positions_m[row], world.coverage_radius_m[row]
            held = [int((np.linalg.norm(ues - p, axis=1) <= radius).sum())
                    for p in (densest[row], capped[row])]
            assert held[1] == min(held[0], k_max)     # as many UEs as can be served a step
            here = world.position_m[row]
            assert np.linalg.norm(capped[row] - here) <= np.linalg.norm(densest[row] - here)
        for name in rewards:
            world.reset(seed)
            policy = make_policy(name, cfg.env, 0)
            policy.reset(world)
            while not world.step(policy.act(world)).done:
                pass
            rewards[name].append(world.episode_metrics().fleet.cumulative_reward)
    # the nearer disc starts serving sooner and passes fewer UEs on the way (measured: +3 %)
    assert np.mean(rewards["kmax_dash"]) > np.mean(rewards["densest_dash"]) + 100.0
