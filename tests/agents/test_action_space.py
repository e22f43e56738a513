"""ppo.action_space and ppo.shield: what a policy's output asks of the world (action_space.py)."""
import numpy as np
import pytest

from feddpr_core.config import ConfigError, load_config
from feddpr_sim.world import FleetWorld
from feddpr_agents.action_space import ActionAdapter

SMALL = {"env.num_uavs": 4, "fl.min_clients": 4, "env.num_ues": 20, "env.episode_steps": 60}


def world_and_cfg(**extra):
    cfg = load_config(overrides={**SMALL, **extra})
    return FleetWorld(cfg.env), cfg


def test_the_paper_setting_passes_the_clipped_output_through_bit_for_bit():
    world, cfg = world_and_cfg()
    adapter = ActionAdapter.for_config(cfg)
    assert adapter.identity
    obs = world.reset(3)
    output = np.array([[0.3, -2.0], [np.float32(0.1), 1.5], [-1.0, 0.0], [0.7, 0.7]],
                      dtype=np.float32)
    assert adapter(output, obs).tobytes() == np.clip(output, -1, 1).tobytes()


def test_the_state_decoded_from_the_observation_is_the_worlds():
    world, cfg = world_and_cfg()
    obs = world.reset(5)
    for _ in range(4):
        obs = world.step(np.full((4, 2), 0.6, dtype=np.float32)).obs
    here, vel, amax = ActionAdapter(cfg.env, "velocity").state(obs)
    np.testing.assert_allclose(np.stack([here.real, here.imag], -1), world.position_m, atol=1e-3)
    np.testing.assert_allclose(np.stack([vel.real, vel.imag], -1), world.velocity_mps, atol=1e-5)
    np.testing.assert_allclose(amax, world.max_accel_mps2, rtol=1e-6)


def test_a_velocity_command_is_reached_in_one_step_when_the_uav_can_and_zero_holds_a_hover():
    world, cfg = world_and_cfg()
    adapter = ActionAdapter(cfg.env, "velocity")
    obs = world.reset(7)
    command = np.array([[0.1, 0.0], [0.0, -0.1], [0.05, 0.05], [0.0, 0.0]])  # <= 2 m/s < a_j dt
    obs = world.step(adapter(command, obs)).obs
    np.testing.assert_allclose(world.velocity_mps, command * cfg.env.max_speed_mps, atol=1e-4)
    for _ in range(5):                                     # zero: brake, then stay put
        obs = world.step(adapter(np.zeros((4, 2)), obs)).obs
    np.testing.assert_allclose(world.velocity_mps, 0.0, atol=1e-4)


def test_a_command_beyond_the_uavs_acceleration_saturates_at_full_acceleration():
    world, cfg = world_and_cfg()
    obs = world.reset(7)
    action = ActionAdapter(cfg.env, "velocity")(np.array([[1.0, -1.0]] * 4), obs)
    np.testing.assert_allclose(action, [[1.0, -1.0]] * 4)


@pytest.mark.parametrize("space", ["acceleration", "velocity"])
def test_the_shield_keeps_a_fleet_of_random_commands_out_of_every_no_fly_zone(space):
    """Without it the same commands collide hundreds of times (the check can fail)."""
    world, cfg = world_and_cfg()
    collisions = {}
    for shield in ("none", "obstacles"):
        adapter = ActionAdapter(cfg.env, space, shield)
        rng = np.random.default_rng(0)
        total = 0
        for seed in range(4):
            obs, done, step = world.reset(seed), False, 0
            while not done:
                if step % 8 == 0:                          # commands that persist
                    command = rng.uniform(-1, 1, (4, 2))
                result = world.step(adapter(command, obs))
                obs, done, step = result.obs, result.done, step + 1
                total += int(result.info.collision.sum())
        collisions[shield] = total
    assert collisions["none"] > 20
    assert collisions["obstacles"] == 0


def test_the_shield_only_intervenes_near_a_disc():
    world, cfg = world_and_cfg()
    adapter = ActionAdapter(cfg.env, "velocity", "obstacles")
    obs = world.reset(11)
    here, _, _ = adapter.state(obs)
    centres, radii = adapter.obstacles(obs, here)
    nearest_gap = (np.abs(centres - here[:, None]) - radii)[radii > 0].min()
    assert nearest_gap > 0
    # a gentle command the UAV can stop from within a metre changes nothing
    gentle = np.full((4, 2), 0.02)
    np.testing.assert_array_equal(adapter(gentle, obs),
                                  ActionAdapter(cfg.env, "velocity")(gentle, obs))


def test_output_for_inverts_the_velocity_map():
    world, cfg = world_and_cfg()
    adapter = ActionAdapter(cfg.env, "velocity")
    obs = world.reset(2)
    for _ in range(3):
        obs = world.step(np.full((4, 2), 0.5, dtype=np.float32)).obs
    action = np.array([[0.2, -0.4], [-0.9, 0.1], [0.0, 0.0], [0.5, 0.5]], dtype=np.float32)
    np.testing.assert_allclose(adapter(adapter.output_for(action, obs), obs), action, atol=1e-5)


def test_unknown_settings_are_refused_naming_the_key():
    with pytest.raises(ConfigError, match="ppo.action_space"):
        load_config(overrides={"ppo.action_space": "jerk"})
    with pytest.raises(ConfigError, match="ppo.shield"):
        load_config(overrides={"ppo.shield": "yes"})


def test_a_waypoint_output_flies_to_that_point_and_holds_it():
    world, cfg = world_and_cfg()
    adapter = ActionAdapter(cfg.env, "position", "obstacles")
    obs = world.reset(4)
    here, _, _ = adapter.state(obs)
    target = np.stack([here.real, here.imag], -1) + np.array([[40.0, 0.0], [0.0, -40.0],
                                                              [25.0, 25.0], [0.0, 0.0]])
    target = np.clip(target, 10, cfg.env.map_size_m - 10)
    output = adapter.output_for_waypoint(target)
    np.testing.assert_allclose(np.stack([adapter.waypoint(output).real,
                                         adapter.waypoint(output).imag], -1), target, atol=1e-4)
    blocked = np.zeros(4, dtype=bool)
    for _ in range(40):
        result = world.step(adapter(output, obs))
        obs = result.obs
        blocked |= result.info.collision
    assert not blocked.any()
    reached = np.linalg.norm(world.position_m - target, axis=1) < 2.0
    # a UAV whose straight path crosses a disc may be held off by the shield; most arrive
    assert reached.sum() >= 3
    np.testing.assert_allclose(world.velocity_mps[reached], 0.0, atol=0.5)


def test_a_script_without_waypoints_cannot_be_cloned_under_position():
    from feddpr_agents.imitation import demonstrations
    cfg = load_config(overrides={**SMALL, "env.episode_steps": 5, "ppo.action_space": "position"})
    with pytest.raises(ValueError, match="lawnmower flies no waypoints"):
        demonstrations(cfg, "lawnmower", seed=0, episodes=1)
    obs, outputs = demonstrations(cfg, "densest_dash", seed=0, episodes=1)
    assert outputs.shape == (5 * 4, 2) and np.all(np.abs(outputs) <= 1)


def test_a_zero_residual_flies_the_densest_dash_script_from_the_observation_alone():
    from feddpr_sim.scripted import DensestDash, densest_points

    cfg = load_config(overrides={**SMALL, "env.num_ues": 50})
    adapter = ActionAdapter(cfg.env, "dash_residual", "obstacles")
    script_world, residual_world = FleetWorld(cfg.env), FleetWorld(cfg.env)
    script = DensestDash(cfg.env, 0)
    for seed in (11, 12):
        script_world.reset(seed)
        script.reset(script_world)
        obs = residual_world.reset(seed)
        zero = np.zeros((4, 2), dtype=np.float32)
        adapter(zero, obs)
        # the target it computes from the observation is the script's, wherever the discs
        # that decide it are among the observed ones
        targets = np.stack([adapter._targets.real, adapter._targets.imag], -1)
        agree = np.linalg.norm(targets - densest_points(script_world), axis=1) < 1e-6
        assert agree.sum() >= 3
        for _ in range(cfg.env.episode_steps - 1):
            script_world.step(script.act(script_world))
            obs = residual_world.step(adapter(zero, obs)).obs
        assert residual_world.episode_metrics().fleet.collisions == 0
        # where the targets agree, both fly to the same point and hover on it
        np.testing.assert_allclose(residual_world.position_m[agree],
                                   script_world.position_m[agree], atol=0.5)
    # a residual output moves the UAV off the script's point
    script_world.step(script.act(script_world))
    residual_world.step(adapter(np.full((4, 2), 0.5, dtype=np.float32), obs))
    assert np.linalg.norm(residual_world.position_m - script_world.position_m, axis=1).min() > 1


def test_kmax_offset_keeps_the_target_its_first_output_chose_and_zero_chooses_kmax_dash():
    from feddpr_sim.scripted import densest_points
    from feddpr_agents.action_space import OFFSET_RANGE_M, SNAP_RADIUS_M

    cfg = load_config(overrides={**SMALL, "env.num_ues": 50})
    world = FleetWorld(cfg.env)
    adapter = ActionAdapter(cfg.env, "kmax_offset", "obstacles")
    assert adapter.sticky and not ActionAdapter(cfg.env, "position").sticky
    obs = world.reset(11)
    adapter(np.zeros((4, 2), dtype=np.float32), obs)
    assert adapter.decided.all()
    targets = np.stack([adapter._targets.real, adapter._targets.imag], -1)
    script = densest_points(world, cap=cfg.env.k_max)
    assert (np.linalg.norm(targets - script, axis=1) < 1e-6).sum() >= 3
    first = chosen = adapter._targets.copy()
    for _ in range(20):        # later outputs choose nothing, unless a new disc blocks
        obs = world.step(adapter(np.full((4, 2), 0.9, dtype=np.float32), obs)).obs
        assert np.all((adapter._targets == chosen) | adapter.decided)
        chosen = adapter._targets.copy()
    # an offset output moves the next episode's target by about u * OFFSET_RANGE_M
    obs = world.reset(11)
    adapter(np.full((4, 2), 0.5, dtype=np.float32), obs)
    moved = np.abs(adapter._targets - first)
    assert np.all(np.abs(moved - np.hypot(0.5, 0.5) * OFFSET_RANGE_M) <= SNAP_RADIUS_M + 5.0)


def test_ppo_credits_only_the_steps_whose_output_chose_under_kmax_offset():
    import torch
    from feddpr_agents.client import LocalTrainer
    from feddpr_agents.networks import build_layout, init_parameters

    cfg = load_config(overrides={**SMALL, "env.episode_steps": 12,
                                 "ppo.action_space": "kmax_offset", "ppo.shield": "obstacles",
                                 "method.policy_objective": "clip", "method.name": "fedavg",
                                 "ppo.episodes_per_iteration": 1})
    world = FleetWorld(cfg.env)
    layout = build_layout(world.reset(0).shape[1], cfg.ppo)
    theta0 = init_parameters(layout, 0, cfg.ppo.initial_log_std)
    policies = []
    for tamper in (False, True):
        trainer = LocalTrainer(cfg, layout, [1, 2, 3, 4], seed=0)
        trainer.start_round(0, theta0, 0.0)
        obs = world.reset(3)
        for _ in range(cfg.env.episode_steps):
            step = world.step(trainer.act(obs))
            trainer.observe(step.reward, step.done)
            obs = step.obs
        assert trainer.buffer.decided[:, 0].all() and trainer.buffer.decided[:, 1:12].sum() < 4
        if tamper:     # actions that chose nothing: any other value must change nothing
            keep = torch.from_numpy(trainer.buffer.decided[:, :12, None] > 0)
            stored = trainer.buffer.actions[:, :12]
            other = torch.full_like(stored, 0.3)
            trainer.buffer.actions[:, :12] = torch.where(keep, stored, other)
        trainer.update()
        policies.append(trainer.theta[:, :layout.policy_size].clone())
    assert torch.equal(policies[0], policies[1])
    start = torch.from_numpy(theta0[:layout.policy_size])[None].expand(4, -1)
    assert not torch.equal(policies[0], start)
