"""The sim node as a ROS user sees it, run as its installed executable.

Its graph, lockstep stepping equal to the core, bad input, parameter validation and
real-time mode.
"""
import subprocess
import sys

import numpy as np
import pytest

from ros_testing import REPO, ros_node, started_process, wait_until

SIM_EXE = REPO / "ros2_ws" / "install" / "feddpr_sim" / "lib" / "feddpr_sim" / "sim_node"
DISCOVERY_S = 30.0
NUM_UAVS, STEPS, SEED = 3, 6, 7
PARAMS = ["-p", f"env.num_uavs:={NUM_UAVS}", "-p", f"env.episode_steps:={STEPS}",
          "-p", f"fl.seed:={SEED}", "-p", "fl.min_clients:=1", "-p", "env.num_ues:=20"]


def scripted_action(episode, step, uav_id):
    angle = 0.7 * step + 1.3 * uav_id + 0.1 * episode
    return np.array([np.cos(angle), np.sin(angle)], dtype=np.float32)


def sim_cmd(*extra):
    return [sys.executable, str(SIM_EXE), "--ros-args", *PARAMS, *extra]


def expected_episode(episode):
    """Return the same episode stepped by the ROS-free core."""
    from feddpr_core.config import load_config
    from feddpr_sim.world import FleetWorld, episode_seed

    cfg = load_config(overrides={"env.num_uavs": NUM_UAVS, "env.episode_steps": STEPS,
                                 "env.num_ues": 20, "fl.min_clients": 1})
    world = FleetWorld(cfg.env)
    obs = [world.reset(episode_seed(SEED, episode))]
    rewards = []
    for step in range(STEPS):
        actions = np.stack([scripted_action(episode, step, j) for j in range(1, NUM_UAVS + 1)])
        result = world.step(actions)
        obs.append(result.obs)
        rewards.append(result.reward)
    return np.array(obs), np.array(rewards)


def test_lockstep_graph_matches_core_and_survives_bad_actions(tmp_path):
    from feddpr_msgs.msg import FleetState, UavAction, UavState
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from visualization_msgs.msg import MarkerArray

    with started_process(sim_cmd(), tmp_path / "sim.log") as sim, \
            ros_node("sim_test_driver") as node:
        state_qos = QoSProfile(depth=4, reliability=ReliabilityPolicy.RELIABLE)
        states: dict[tuple, UavState] = {}
        fleet: list[FleetState] = []
        pubs = {}
        for j in range(1, NUM_UAVS + 1):
            node.create_subscription(
                UavState, f"/feddpr/uav_{j}/state",
                lambda m: states.__setitem__((m.episode, m.step, m.uav_id), m), state_qos)
            pubs[j] = node.create_publisher(UavAction, f"/feddpr/uav_{j}/action", 10)
        node.create_subscription(FleetState, "/feddpr/fleet_state", fleet.append, 10)
        # monitoring topics are built only for subscribers: an RViz-like listener on UAV 1
        odoms, marker_arrays = [], []
        node.create_subscription(Odometry, "/feddpr/uav_1/odom", odoms.append,
                                 qos_profile_sensor_data)
        node.create_subscription(MarkerArray, "/feddpr/uav_1/markers", marker_arrays.append,
                                 qos_profile_sensor_data)
        wait_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()),
                   DISCOVERY_S, node.spin_once, "the sim node's action subscriptions")

        def send(j, episode, step, accel, uav_id=None):
            msg = UavAction(uav_id=j if uav_id is None else uav_id, episode=episode, step=step)
            msg.acceleration = np.asarray(accel, dtype=np.float32)
            pubs[j].publish(msg)

        for episode in (0, 1):
            for step in range(STEPS):
                wait_until(lambda: all((episode, step, j) in states for j in pubs), DISCOVERY_S,
                           node.spin_once, f"states of episode {episode} step {step}")
                if step == 1:  # bad input the node must drop and survive
                    send(1, episode, step, [float("nan"), 0.0])
                    send(2, episode, step, [0.5, 0.5], uav_id=3)
                    send(3, episode, step + 5, [1.0, 1.0])
                for j in pubs:
                    send(j, episode, step, scripted_action(episode, step, j))
            wait_until(lambda: all((episode, STEPS, j) in states for j in pubs), DISCOVERY_S,
                       node.spin_once, f"the end of episode {episode}")

        # Node names travel on their own discovery topic and can lag the endpoints that
        # carried the episodes above: wait for the name rather than take one snapshot.
        wait_until(lambda: ("uav_mec_sim", "/feddpr") in node.get_node_names_and_namespaces(),
                   DISCOVERY_S, node.spin_once, "the sim node's name on the graph")
        topics = dict(node.get_topic_names_and_types())
        services = dict(node.get_service_names_and_types())
        assert sim.poll() is None, (tmp_path / "sim.log").read_text()

    assert topics["/feddpr/fleet_state"] == ["feddpr_msgs/msg/FleetState"]
    for j in range(1, NUM_UAVS + 1):
        assert topics[f"/feddpr/uav_{j}/state"] == ["feddpr_msgs/msg/UavState"]
        assert topics[f"/feddpr/uav_{j}/odom"] == ["nav_msgs/msg/Odometry"]
        assert topics[f"/feddpr/uav_{j}/aoi"] == ["feddpr_msgs/msg/AoiReport"]
        assert topics[f"/feddpr/uav_{j}/markers"] == ["visualization_msgs/msg/MarkerArray"]
        assert topics[f"/feddpr/uav_{j}/action"] == ["feddpr_msgs/msg/UavAction"]
    assert services["/feddpr/reset_episode"] == ["feddpr_msgs/srv/ResetEpisode"]

    for episode in (0, 1):
        obs, rewards = expected_episode(episode)
        for step in range(STEPS + 1):
            for j in range(1, NUM_UAVS + 1):
                got = states[(episode, step, j)]
                np.testing.assert_array_equal(np.asarray(got.observation, np.float32),
                                              obs[step, j - 1])
                if step:
                    assert got.reward == rewards[step - 1, j - 1]
                    assert got.active
                assert got.done == (step == STEPS)
    assert any(m.done for m in fleet) and len(fleet[-1].uavs) == NUM_UAVS
    assert odoms and all(o.child_frame_id == "uav_1/base_link" for o in odoms)
    by_stamp = {(s.header.stamp.sec, s.header.stamp.nanosec): s for s in states.values()
                if s.uav_id == 1}
    odom = odoms[-1]
    state = by_stamp[(odom.header.stamp.sec, odom.header.stamp.nanosec)]
    assert (odom.pose.pose.position.x, odom.pose.pose.position.y) == (state.position.x,
                                                                      state.position.y)
    namespaces = {m.ns for m in marker_arrays[-1].markers}
    assert {"uav_1/uav", "uav_1/coverage", "uav_1/ues", "uav_1/no_fly_zones"} <= namespaces
    log = (tmp_path / "sim.log").read_text()
    for reason in ("non-finite", "wrong uav id", "stale step"):
        assert log.count(f"dropping action ({reason})") == 1, log  # logged once per kind


# Where a forged answer on uav_1/action comes: with lockstep_channel fleet (the launcher's)
# before UAV 1's first answer on fleet_action; with any, once it has answered there.
FORGED_AT = {"fleet": (0, 0), "any": (1, 1)}


@pytest.mark.parametrize("channel", ["fleet", "any"])
def test_fleet_channel_matches_core_one_message_per_agent_process(tmp_path, channel):
    """The lockstep training channel steps exactly as the core does, one message per process.

    One FleetObservation per step with every UAV's observation, answered by one FleetAction
    per agent process (here UAVs 1-2 in one, 3 in another); malformed, foreign and stale
    fleet actions, and answers on a UAV's action topic (lockstep_channel fleet, or any once
    the UAV answered on fleet_action; issue 21's injected 1e30), are dropped and logged once
    per kind; the sim logs its step latency per
    episode. The sim polls before it blocks here (lockstep_spin_s), which changes timing,
    never numbers.
    """
    from feddpr_msgs.msg import FleetAction, FleetObservation, UavAction
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    cmd = sim_cmd("-p", "monitoring_every_steps:=0", "-p", "lockstep_spin_s:=0.0005",
                  "-p", f"lockstep_channel:={channel}")
    with started_process(cmd, tmp_path / "sim.log") as sim, ros_node("fleet_test_driver") as node:
        qos = QoSProfile(depth=4, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        seen: dict[tuple, FleetObservation] = {}
        node.create_subscription(FleetObservation, "/feddpr/fleet_observation",
                                 lambda m: seen.__setitem__((m.episode, m.step), m), qos)
        actions = node.create_publisher(FleetAction, "/feddpr/fleet_action", 10)
        # What makes a UAV's agent live for the sim: a publisher on its action topic.
        alive = [node.create_publisher(UavAction, f"/feddpr/uav_{j}/action", 10)
                 for j in range(1, NUM_UAVS + 1)]
        wait_until(lambda: actions.get_subscription_count() > 0
                   and all(p.get_subscription_count() > 0 for p in alive), DISCOVERY_S,
                   node.spin_once, "the sim node's action subscriptions")

        def send(episode, step, ids, accel):
            msg = FleetAction(episode=episode, step=step, uav_ids=list(ids))
            msg.acceleration = np.asarray(accel, dtype=np.float32).ravel()
            actions.publish(msg)

        for episode in (0, 1):
            for step in range(STEPS):
                wait_until(lambda: (episode, step) in seen, DISCOVERY_S, node.spin_once,
                           f"the fleet observation of episode {episode} step {step}")
                if step == 1:
                    send(episode, step, [1, 2], [0.1, 0.2, 0.3])            # malformed
                    send(episode, step, [9], [0.5, 0.5])                    # not a UAV of the run
                    send(episode, step + 3, [3], [1.0, 1.0])                # stale step
                if (episode, step) == FORGED_AT[channel]:
                    # UAV 1's action topic takes no answer for it (see FORGED_AT)
                    forged = UavAction(uav_id=1, episode=episode, step=step)
                    forged.acceleration = np.full(2, 1e30, np.float32)
                    alive[0].publish(forged)
                    wait_until(lambda: "not its agent's channel" in
                               (tmp_path / "sim.log").read_text(), DISCOVERY_S,
                               node.spin_once, "the forged answer's refusal")
                scripted = {j: scripted_action(episode, step, j) for j in range(1, NUM_UAVS + 1)}
                send(episode, step, [1, 2], [scripted[1], scripted[2]])
                send(episode, step, [3], [scripted[3]])
            wait_until(lambda: (episode, STEPS) in seen, DISCOVERY_S, node.spin_once,
                       f"the end of episode {episode}")
        topics = dict(node.get_topic_names_and_types())
        assert sim.poll() is None, (tmp_path / "sim.log").read_text()

    assert topics["/feddpr/fleet_observation"] == ["feddpr_msgs/msg/FleetObservation"]
    assert topics["/feddpr/fleet_action"] == ["feddpr_msgs/msg/FleetAction"]
    for episode in (0, 1):
        obs, rewards = expected_episode(episode)
        for step in range(STEPS + 1):
            msg = seen[(episode, step)]
            assert list(msg.uav_ids) == list(range(1, NUM_UAVS + 1))
            got = np.frombuffer(msg.observation, np.float32).reshape(NUM_UAVS, msg.obs_dim)
            np.testing.assert_array_equal(got, obs[step])
            if step:
                np.testing.assert_array_equal(np.asarray(msg.reward), rewards[step - 1])
                assert all(msg.active)
            assert msg.done == (step == STEPS)
    log = (tmp_path / "sim.log").read_text()
    for reason in ("malformed", "wrong uav id", "stale step", "not its agent's channel"):
        assert log.count(f"dropping action ({reason})") == 1, log
    assert "episode 0 step latency: median" in log


@pytest.mark.parametrize("param, value", [("env.k_max", "0"), ("env.map_size_m", "-5.0"),
                                          ("mode", "warp"), ("lockstep_spin_s", "0.5")])
def test_invalid_parameters_are_refused_at_start_naming_the_parameter(param, value):
    proc = subprocess.run(sim_cmd("-p", f"{param}:={value}"), capture_output=True, text=True,
                          timeout=60, cwd=REPO)
    assert proc.returncode == 2
    assert param in proc.stderr


def test_realtime_mode_steps_on_its_own_holding_the_last_action(tmp_path):
    from feddpr_msgs.msg import FleetState

    received = []
    cmd = sim_cmd("-p", "mode:=realtime", "-p", "rate_hz:=50.0")
    with started_process(cmd, tmp_path / "sim.log"), ros_node("sim_test_monitor") as node:
        node.create_subscription(FleetState, "/feddpr/fleet_state", received.append, 10)
        wait_until(lambda: len({(m.episode, m.step) for m in received}) >= 2 * STEPS,
                   DISCOVERY_S, node.spin_once, "two real-time episodes")
    # It resets on its own (it may have stepped before this subscriber was discovered).
    assert len({m.episode for m in received}) >= 2
    assert not any(u.active is False for m in received for u in m.uavs)


def test_a_lockstep_that_waits_says_for_whom(tmp_path):
    """A lockstep that waits says for whom.

    Before the first episode and at an episode start nothing has a deadline: the sim logs
    which UAVs it waits for, first those without an agent, then those whose agent is silent.
    """
    from feddpr_msgs.msg import UavAction

    log_path = tmp_path / "sim.log"
    with started_process(sim_cmd("-p", "stall_warning_s:=1.0"), log_path), \
            ros_node("sim_test_quiet_agents") as node:
        node.create_publisher(UavAction, "/feddpr/uav_1/action", 10)
        wait_until(lambda: "for the agents of UAVs [2, 3] to appear" in log_path.read_text(),
                   DISCOVERY_S, node.spin_once, "a warning naming the UAVs without an agent")
        for j in (2, 3):
            node.create_publisher(UavAction, f"/feddpr/uav_{j}/action", 10)
        wait_until(lambda: "episode 0 step 0 has waited" in log_path.read_text(),
                   DISCOVERY_S, node.spin_once, "a warning naming the silent UAVs")
    assert "for UAVs [1, 2, 3]: their agents are on the graph but have not answered" in \
        log_path.read_text()
