"""The target critic as a client (fl.learner: target_critic), driven step by step."""
import numpy as np
import pytest

from feddpr_agents import learners
from feddpr_agents.critic_learner import TargetCriticLearner, critic_layout
from feddpr_agents.target_critic import HEADS, candidates
from feddpr_core.config import ConfigError, load_config, preset_path
from feddpr_sim.step_state import step_state
from feddpr_sim.world import FleetWorld

SMALL = {"env.num_uavs": 3, "fl.min_clients": 3, "env.episode_steps": 40, "fl.rounds": 6}


def critic_config(**extra):
    return load_config(preset_path("critic"), overrides={**SMALL, **extra})


def fly(world, seed: int, learners_by_rows: list[tuple[list[int], TargetCriticLearner]]):
    """Fly one episode with each learner acting for its rows; return the world's metrics."""
    obs = world.reset(seed)
    state = step_state(world)
    done = False
    for rows, learner in learners_by_rows:
        learner.take_step_state(state.rows(rows))
    while not done:
        actions = np.zeros((world.num_uavs, 2), dtype=np.float32)
        for rows, learner in learners_by_rows:
            actions[rows] = learner.act(obs[rows])
        step = world.step(actions)
        state, done = step_state(world, step.info), bool(step.done)
        for rows, learner in learners_by_rows:
            learner.take_step_state(state.rows(rows))
            learner.observe(step.reward[rows], done)
        obs = step.obs
    return world.episode_metrics().per_uav


def test_the_recorded_outcome_is_the_worlds_episode_bit_for_bit():
    cfg = critic_config()
    world = FleetWorld(cfg.env)
    learner = learners.make_trainer(cfg, learners.model_layout(cfg), [0, 1, 2], cfg.fl.seed)
    learner.start_round(0, learners.initial_parameters(cfg, learner.layout), 0.0)
    metrics = fly(world, 11, [([0, 1, 2], learner)])
    # reward and energy as the world sums them, data in KB (the heads' unit)
    expected = np.stack([metrics.cumulative_reward, metrics.total_data_kb,
                         metrics.total_energy_j])
    assert learner.outcome.tobytes() == expected.tobytes()
    assert learner.num_samples().tolist() == [1, 1, 1]
    gram = learner.clients.gram[0]
    assert gram[0, 0] == 1.0 and np.array_equal(gram, np.outer(learner.flown[0],
                                                               learner.flown[0]))


def test_the_initial_model_is_no_fit_so_every_uav_flies_kmax_dashs_target_first():
    cfg = critic_config()
    world = FleetWorld(cfg.env)
    learner = TargetCriticLearner(cfg, critic_layout(), [0, 1, 2], 0, training=False)
    learner.start_round(0, np.zeros(critic_layout().total_size, np.float32), 0.005)
    assert learner.clients.global_weights is None          # no anchors, candidate 0
    world.reset(5)
    learner.take_step_state(step_state(world))
    kmax_targets = [candidates(world, row)[0][0] for row in range(3)]
    assert np.array_equal(np.array([[t.real, t.imag] for t in learner.policy.targets]),
                          np.array(kmax_targets))


def test_a_uavs_critic_does_not_depend_on_which_uavs_share_its_process():
    cfg = critic_config()
    layout = critic_layout()
    fleet = TargetCriticLearner(cfg, layout, [0, 1, 2], 0)
    alone = [([row], TargetCriticLearner(cfg, layout, [row], 0)) for row in range(3)]
    together, apart = FleetWorld(cfg.env), FleetWorld(cfg.env)
    global_params = np.zeros(layout.total_size, np.float32)
    for r in range(5):
        for learner in [fleet] + [lr for _, lr in alone]:
            learner.start_round(r, global_params, 0.005)
        fly(together, 100 + r, [([0, 1, 2], fleet)])
        fly(apart, 100 + r, alone)
        for learner in [fleet] + [lr for _, lr in alone]:
            learner.update()
        params = fleet.local_params()
        assert params.tobytes() == np.concatenate([lr.local_params() for _, lr in alone]).tobytes()
        global_params = params.mean(0)
    assert np.any(global_params) and fleet.num_samples().tolist() == [5, 5, 5]


def test_a_restored_learner_goes_on_exactly():
    cfg = critic_config()
    layout = critic_layout()
    first, world = TargetCriticLearner(cfg, layout, [0, 1, 2], 0), FleetWorld(cfg.env)
    global_params = np.zeros(layout.total_size, np.float32)
    for r in range(3):
        first.start_round(r, global_params, 0.005)
        fly(world, 200 + r, [([0, 1, 2], first)])
        first.update()
        global_params = first.local_params().mean(0)
    restored = TargetCriticLearner(cfg, layout, [0, 1, 2], 0)
    restored.load_state_dict(first.state_dict())
    for learner in (first, restored):
        learner.start_round(3, global_params, 0.005)
        fly(world, 203, [([0, 1, 2], learner)])
        learner.update()
    assert first.local_params().tobytes() == restored.local_params().tobytes()
    with pytest.raises(ValueError, match="rows"):
        TargetCriticLearner(cfg, layout, [0, 1], 0).load_state_dict(first.state_dict())


def test_the_critic_learner_takes_one_episode_a_round_and_refuses_policy_space_methods():
    cfg = critic_config()
    assert cfg.episodes_per_round == 1 and learners.episodes_per_update(cfg) == 1
    assert [len(s) for s in learners.round_episode_seeds(cfg, 2)] == [1]
    assert learners.max_num_samples(cfg) == cfg.fl.rounds
    assert learners.model_layout(cfg).total_size == 24
    with pytest.raises(ConfigError, match="fedkl"):
        learners.make_trainer(critic_config(**{"method.name": "fedkl"}), critic_layout(),
                              [0], 0)
    with pytest.raises(ConfigError, match="fl.learner"):
        load_config(overrides={"fl.learner": "bandit"})
    assert len(HEADS) * 8 == critic_layout().total_size
