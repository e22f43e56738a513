"""The sim node's episode loop (episode_loop.py) without ROS: fake outputs, a fake clock."""
import numpy as np
import pytest

from feddpr_core.config import config_json, load_config
from feddpr_sim.episode_loop import EpisodeLoop, first_episode_of_round
from feddpr_sim.world import FleetWorld, episode_seed

J, STEPS = 3, 5
OURS, THEIRS = "0123456789abcdef", "fedcba9876543210"


def small_config(**extra):
    return load_config(overrides={"env.num_uavs": J, "fl.min_clients": J, "env.num_ues": 20,
                                  "env.episode_steps": STEPS, **extra})


class Outputs:
    """Records what the loop asks of its node (SimOutputs)."""

    def __init__(self):
        self.loop = None
        self.published = []       # (episode, step, done) of each published step
        self.done, self.logs, self.drops, self.ends = [], [], [], []
        self.drop_details = []

    def publish_observations(self):
        world = self.loop.world
        self.published.append((self.loop.episode, world.step_index, world.done))

    def publish_monitoring(self):
        pass

    def episode_done(self, timing):
        self.done.append((self.loop.episode, timing))

    def log(self, level, text):
        self.logs.append((level, text))

    def drop(self, reason, detail):
        self.drops.append(reason)
        self.drop_details.append(detail)

    def end(self, text, code=0):
        self.ends.append((code, text))


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def make_loop(mode="lockstep", cfg=None, **kwargs):
    out, clock = Outputs(), Clock()
    loop = EpisodeLoop(cfg or small_config(), mode, out, clock=clock, run_id=OURS, **kwargs)
    out.loop = loop
    loop.reset_episode(0)
    return loop, out, clock


def answer_all(loop, value=0.5, ids=(1, 2, 3)):
    loop.take_fleet_action(tuple(ids), loop.episode, loop.world.step_index,
                           np.full(2 * len(ids), value, np.float32))


def test_lockstep_steps_once_every_live_agent_answered_and_chains_episodes():
    loop, out, clock = make_loop()
    loop.set_alive(np.ones(J, bool))
    assert out.published == [(0, 0, False)]
    loop.take_fleet_action((1, 2), 0, 0, np.full(4, 0.5, np.float32))
    assert out.published == [(0, 0, False)]          # UAV 3 has not answered
    for t in range(STEPS):
        clock.now += 0.01
        answer_all(loop, ids=(3,) if t == 0 else (1, 2, 3))
    # every step published once, the episode's metrics, then episode 1 at once
    assert out.published == [(0, t, t == STEPS) for t in range(STEPS + 1)] + [(1, 0, False)]
    (episode, timing), = out.done
    assert episode == 0 and timing["steps"] == STEPS - 1
    assert timing["latency_ms"]["median"] == pytest.approx(10.0)
    # episode 1 is the in-process run's episode 1: the same seed, the same world
    reference = FleetWorld(loop.cfg.env)
    np.testing.assert_array_equal(loop.obs, reference.reset(episode_seed(loop.cfg.fl.seed, 1)))


def test_a_silent_agent_hovers_after_the_deadline_mid_episode_only():
    loop, out, clock = make_loop()
    loop.set_alive(np.ones(J, bool))
    loop.take_fleet_action((1, 2), 0, 0, np.full(4, 0.5, np.float32))
    clock.now += 100.0
    loop.lockstep_tick(deadline_s=5.0, stall_warning_s=1e9)
    assert len(out.published) == 1                   # step 0 has no deadline
    answer_all(loop, ids=(3,))
    loop.take_fleet_action((1, 2), 0, 1, np.full(4, 0.5, np.float32))
    clock.now += 4.0
    loop.lockstep_tick(deadline_s=5.0, stall_warning_s=1e9)
    assert len(out.published) == 2
    clock.now += 1.5
    loop.lockstep_tick(deadline_s=5.0, stall_warning_s=1e9)
    assert len(out.published) == 3 and loop.active.tolist() == [True, True, False]
    assert any("UAVs [3] hover" in text for _, text in out.logs)


def test_refused_actions_are_dropped_with_their_reason():
    loop, out, _ = make_loop()
    loop.set_alive(np.ones(J, bool))
    loop.take_uav_action(0, 2, 0, 0, [0.1, 0.1])                  # UAV 2 on UAV 1's topic
    loop.take_fleet_action((1, 2, 3), 0, 0, np.full(5, 0.1, np.float32))
    loop.take_fleet_action((1, 2, 3), 0, 3, np.full(6, 0.1, np.float32))   # not the open step
    nan = np.full(6, 0.1, np.float32)
    nan[0] = np.nan
    loop.take_fleet_action((1, 2, 3), 0, 0, nan)
    assert out.drops == ["wrong uav id", "malformed", "stale step", "non-finite"]
    assert len(out.published) == 1                   # UAV 1's action was refused: no step
    loop.take_uav_action(0, 1, 0, 0, [0.1, 0.1])     # once answered on fleet_action: refused
    assert out.drops[-1] == "not its agent's channel" and len(out.published) == 1
    only_fleet, fleet_out, _ = make_loop(fleet_answers_only=True)
    only_fleet.take_uav_action(0, 1, 0, 0, [0.1, 0.1])
    assert fleet_out.drops == ["not its agent's channel"]
    # each refusal names the topic it came on, as the node resolved it
    named, named_out, _ = make_loop(action_topics=[f"/fleet_a/uav_{u}/action" for u in (1, 2, 3)],
                                    fleet_action_topic="/fleet_a/fleet_action")
    named.take_uav_action(1, 3, 0, 0, [0.1, 0.1])
    named.take_fleet_action((1, 2, 3), 0, 0, np.full(5, 0.1, np.float32))
    assert named_out.drop_details[0] == "uav_id 3 on /fleet_a/uav_2/action"
    assert named_out.drop_details[1].endswith("on /fleet_a/fleet_action")


def test_round_status_resumes_at_the_rounds_episode_ends_and_refuses_configurations():
    cfg = small_config()
    loop, out, _ = make_loop(cfg=cfg)
    loop.take_round_status(THEIRS, config_json(cfg), False, 4, "feddpr")
    assert loop.episode == 0 and len(out.logs) == 1 and THEIRS in out.logs[0][1]
    loop.take_round_status(OURS, config_json(cfg), False, 2, "feddpr")
    episodes_per_round = cfg.fl.local_iterations * cfg.ppo.episodes_per_iteration
    assert loop.episode == 2 * episodes_per_round and out.published[-1] == (loop.episode, 0,
                                                                            False)
    loop.take_round_status(OURS, config_json(cfg), True, 3, "feddpr")
    assert out.ends == [(0, "training complete (feddpr, 3 rounds): the simulation ends")]
    other, other_out, _ = make_loop(cfg=cfg)
    other.take_round_status(OURS, config_json(small_config(**{"env.k_max": 3})), False, 0, "x")
    (code, text), = other_out.ends
    assert code == 2 and "env.k_max" in text and other.finished


def test_max_episodes_ends_the_run_after_that_many():
    loop, out, _ = make_loop(mode="realtime", max_episodes=2)
    for _ in range(3 * (STEPS + 1)):
        loop.realtime_tick()
    assert out.ends == [(0, "2 episodes done")] and loop.finished
    assert [e for e, _ in out.done] == [0, 1] and out.done[0][1] is None   # no lockstep timing


def test_the_twin_starts_where_the_vehicles_are_and_steps_their_measured_motion():
    loop, out, clock = make_loop(mode="twin", measured_deadline_s=1.0)
    loop.set_controlled(np.ones(J, bool))
    loop.realtime_tick()
    assert out.published == [] and "UAVs [1, 2, 3]" in out.logs[-1][1]
    starts = np.array([[50.0, 60.0], [70.0, 80.0], [90.0, 100.0]])
    for row, (x, y) in enumerate(starts):
        loop.take_measured(row, x, y, 1.0, 0.0)
    loop.realtime_tick()
    assert out.published == [(0, 0, False)]
    np.testing.assert_allclose(loop.world.position_m, starts)
    clock.now += 0.5
    for row, (x, y) in enumerate(starts):
        loop.take_measured(row, x + 1.0, y, 1.0, 0.0)
    loop.take_measured(2, float("nan"), 0.0, 0.0, 0.0)
    assert out.drops == ["non-finite measured state"]
    clock.now += 1.2                                 # UAV 3 last heard 1.2 s ago
    for row, (x, y) in enumerate(starts[:2]):
        loop.take_measured(row, x + 2.0, y, 1.0, 0.0)
    loop.realtime_tick()
    np.testing.assert_allclose(loop.world.position_m[:2], starts[:2] + [2.0, 0.0])
    assert loop.active.tolist() == [True, True, False]


def test_a_twin_on_the_clock_starts_an_episode_once_every_uav_has_a_controller():
    """A pilot slower to start than the vehicles (torch's import) still flies step 0."""
    loop, out, clock = make_loop(mode="twin", max_episodes=1)
    for row in range(J):
        loop.take_measured(row, 50.0 + 10 * row, 50.0, 0.0, 0.0)
    loop.set_controlled(np.array([True, False, True]))
    loop.realtime_tick()
    assert out.published == []
    assert out.logs[-1][1] == ("twin: episode 0 waits for a controller of UAVs [2] (a "
                               "publisher on uav_<j>/action: the pilot, the agents or your "
                               "own)")
    loop.set_controlled(np.ones(J, bool))
    clock.now += 0.5
    for row in range(J):
        loop.take_measured(row, 50.0 + 10 * row, 50.0, 0.0, 0.0)
    loop.realtime_tick()
    assert out.published == [(0, 0, False)]


def test_a_twin_paced_by_training_agents_steps_at_a_tick_once_all_answered():
    loop, out, clock = make_loop(mode="twin", twin_pacing="agents")
    loop.set_alive(np.ones(J, bool))
    for row in range(J):
        loop.take_measured(row, 50.0 + 10 * row, 50.0, 0.0, 0.0)
    loop.realtime_tick()
    assert out.published == [(0, 0, False)]
    loop.take_fleet_action((1, 2), 0, 0, np.full(4, 0.5, np.float32))
    loop.realtime_tick()
    assert len(out.published) == 1                   # UAV 3's agent has not answered
    answer_all(loop, ids=(3,))
    assert len(out.published) == 1                   # an answer alone never steps the twin
    loop.realtime_tick()
    assert out.published[-1] == (0, 1, False)
    loop.realtime_tick()
    assert len(out.published) == 2                   # nobody answered step 1 yet
    # mid-episode the step deadline holds, as in lockstep (the vehicles flew on, measured)
    for row in range(J):
        loop.take_measured(row, 51.0 + 10 * row, 50.0, 1.0, 0.0)
    clock.now += 0.5
    loop.realtime_tick(deadline_s=0.4)
    assert out.published[-1] == (0, 2, False)
    assert any("hover this step" in text for _, text in out.logs)
    # it follows the server's rounds: training over, the twin ends
    loop.take_round_status(OURS, "", True, 1, "feddpr")
    assert out.ends and out.ends[-1][0] == 0


def test_a_rounds_first_episode_follows_the_servers_learner():
    """PPO rounds fly I x E episodes, the target critic's one: a resumed sim starts there."""
    import json

    from feddpr_core.config import preset_path

    ppo = json.loads(config_json(small_config(**{"ppo.episodes_per_iteration": 2})))
    critic = json.loads(config_json(load_config(preset_path("critic"))))
    assert first_episode_of_round(4, ppo) == 4 * 3 * 2
    assert first_episode_of_round(4, critic) == 4
    assert first_episode_of_round(4, {}) is None
    assert first_episode_of_round(4, {**critic, "fl.learner": "bandit"}) is None
