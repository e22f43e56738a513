"""Training over the node graph: same numbers as in process, what a ROS user sees, faults.

Every graph here runs on this test run's own ROS_DOMAIN_ID with localhost discovery, waits
on the graph (never on fixed sleeps) and ends only the processes it started.
"""
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ros_testing import (REPO, call_service, processes_naming, python_cmd, ros_node,
                         started_process, wait_until)

sys.path.insert(0, str(REPO / "scripts"))
import feddpr_graph  # noqa: E402
from feddpr_graph import GraphOptions, graph_environment, plan_nodes  # noqa: E402

SMALL = {"env.num_uavs": 3, "env.episode_steps": 20, "fl.rounds": 3, "fl.min_clients": 3,
         "fl.eval_interval": 2, "env.num_ues": 30}
GRAPH_S = 120.0


def small_config(**extra):
    from feddpr_core.config import load_config

    return load_config(overrides={**SMALL, **extra})


def options(**kwargs) -> GraphOptions:
    return GraphOptions(domain_id=int(os.environ["ROS_DOMAIN_ID"]), **kwargs)


def in_process_hash(cfg, out_dir):
    from feddpr_server.trainer import run_training

    return run_training(cfg, out_dir, resume=False)["final_model_sha256"]


def assert_all_stopped(processes):
    for node in processes:
        assert node.proc is not None and node.proc.poll() is not None, f"{node.name} still runs"
        with pytest.raises(ProcessLookupError):
            os.killpg(node.proc.pid, 0)  # its whole process group is gone too


@pytest.mark.parametrize("cores, agents_per_process, spinning", [
    (2, 10, True),     # the sim + one agent process: a core each
    (2, 1, False),     # 11 lockstep processes on 2 cores: polling would starve the sim
    (16, 1, True), (8, 1, False)])
def test_launcher_lets_lockstep_processes_poll_only_where_each_has_a_core(
        monkeypatch, cores, agents_per_process, spinning):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(cores)))
    cfg = small_config(**{"env.num_uavs": 10, "fl.min_clients": 2})
    nodes = feddpr_graph.plan_nodes(cfg, Path("/tmp/x"), Path("/tmp/x/p.yaml"),
                                    options(agents_per_process=agents_per_process))
    lockstep = [n for n in nodes if n.name != "fl_server"]
    expected = f"lockstep_spin_s:={feddpr_graph.LOCKSTEP_SPIN_S if spinning else 0.0}"
    assert all(expected in n.cmd for n in lockstep), [n.cmd for n in lockstep]
    forced = feddpr_graph.plan_nodes(cfg, Path("/tmp/x"), Path("/tmp/x/p.yaml"),
                                     options(agents_per_process=agents_per_process,
                                             lockstep_spin_s=0.0))
    assert all("lockstep_spin_s:=0.0" in n.cmd for n in forced if n.name != "fl_server")


# Fast DDS with its in-process delivery turned off, as a deployment's XML profile may do: a
# message between two nodes of one process then arrives after the publish, through the
# transport; layout (c) hands its lockstep messages over directly and must not depend on it.
NO_INTRAPROCESS_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <library_settings><intraprocess_delivery>OFF</intraprocess_delivery></library_settings>
</dds>
"""


@pytest.mark.parametrize("agents_per_process, sim_with_agents, intraprocess",
                         [(1, False, True), (3, False, True), (3, True, True), (3, True, False)],
                         ids=["process-per-agent", "one-executor", "sim-with-agents",
                              "sim-with-agents-no-intraprocess-delivery"])
def test_graph_run_equals_in_process_run_file_for_file(tmp_path, agents_per_process,
                                                       sim_with_agents, intraprocess):
    from feddpr_server.checkpoint import RunPaths
    from feddpr_server.metrics import read_round_timing

    cfg = small_config()
    extra_env = {}
    if not intraprocess:
        profile = tmp_path / "no_intraprocess.xml"
        profile.write_text(NO_INTRAPROCESS_XML)
        extra_env = {"FASTRTPS_DEFAULT_PROFILES_FILE": str(profile)}
    opts = options(agents_per_process=agents_per_process, sim_with_agents=sim_with_agents,
                   extra_env=extra_env)
    summary = feddpr_graph.run_graph(cfg, tmp_path / "graph", opts, say=lambda _: None)
    assert summary["complete"]
    assert summary["final_model_sha256"] == in_process_hash(cfg, tmp_path / "inproc")
    for name in ("metrics.csv", "models/global.npz", "models/uav1.npz"):
        assert (tmp_path / "graph" / name).read_bytes() == \
            (tmp_path / "inproc" / name).read_bytes(), name
    # the wall-clock times metrics.csv leaves out: one line per closed round, in order
    timing = read_round_timing(RunPaths(tmp_path / "graph").round_timing)
    assert [t["round"] for t in timing] == list(range(cfg.fl.rounds))
    assert all(t["uav_ids"] == [1, 2, 3] and t["duration_s"] > 0 for t in timing)
    assert all(a["closed_at_unix_s"] < b["closed_at_unix_s"] for a, b in zip(timing, timing[1:]))
    assert_all_stopped(opts.processes)


@pytest.mark.parametrize("agents_per_process, sim_with_agents", [(1, False), (3, True)],
                         ids=["process-per-agent", "sim-with-agents"])
def test_the_target_critic_over_the_graph_ends_on_the_in_process_hash(
        tmp_path, agents_per_process, sim_with_agents):
    """fl.learner: target_critic: the agents plan from fleet_observation's exact step state.

    Each agent its own process reads the positions, energy, data and maps off DDS and draws
    its own exploration; composed with the sim they are handed over. Both end where the
    in-process run ends, and the critics did learn (the global one is not theta^(0)).
    """
    from feddpr_core.config import load_config, preset_path
    from feddpr_server.checkpoint import load_model

    cfg = load_config(preset_path("critic"), overrides={**SMALL, "fl.rounds": 4,
                                                        "env.episode_steps": 40})
    opts = options(agents_per_process=agents_per_process, sim_with_agents=sim_with_agents)
    summary = feddpr_graph.run_graph(cfg, tmp_path / "graph", opts, say=lambda _: None)
    assert summary["complete"] and summary["param_count"] == 24
    assert summary["final_model_sha256"] == in_process_hash(cfg, tmp_path / "inproc")
    assert (tmp_path / "graph" / "metrics.csv").read_bytes() == \
        (tmp_path / "inproc" / "metrics.csv").read_bytes()
    assert np.any(load_model(tmp_path / "graph" / "models" / "global.npz")[0])
    assert_all_stopped(opts.processes)


def consecutive_steps(states) -> int:
    """Return how many of the messages follow their predecessor's step directly."""
    steps = [(m.episode, m.step) for m in states]
    return sum(b == (a[0], a[1] + 1) for a, b in zip(steps, steps[1:]))


def test_live_graph_as_a_ros_user_sees_it(tmp_path):
    """The live graph as a ROS user sees it while the main job trains, then stops it.

    Node, topic and service names with types, and a plain subscriber (default QoS) receives
    the fleet state; one on a UAV's state topic gets every step while it listens (the agents
    train on the fleet observation channel, docs/architecture.md).
    """
    from feddpr_msgs.msg import FleetAction, FleetObservation, FleetState, UavState

    # The main job's layout (the sim and the agents in one process), training until the
    # observer has seen enough and then stopped as a user would (below): a fixed number of
    # rounds could end before the observer's subscriptions are matched on a fast machine.
    out = tmp_path / "graph"
    settings = {**SMALL, "fl.rounds": 100000, "fl.eval_interval": 20}
    job_cmd = python_cmd(str(REPO / "scripts" / "train.py"), "--out", str(out),
                         "--domain-id", os.environ["ROS_DOMAIN_ID"],
                         *(f"--set={key}={value}" for key, value in settings.items()))
    log = tmp_path / "train.log"
    marker = str(out / "graph_params.yaml")     # on each node's command line
    with started_process(job_cmd, log) as job, ros_node("graph_test_observer") as node:
        received, uav_states, answers = [], [], []
        node.create_subscription(FleetState, "/feddpr/fleet_state", received.append, 10)
        node.create_subscription(UavState, "/feddpr/uav_2/state", uav_states.append, 50)
        # In this layout the agents hand their answers to the sim directly; they still
        # publish them for anyone else listening (what `ros2 topic echo` would show).
        node.create_subscription(FleetAction, "/feddpr/fleet_action", answers.append, 50)
        # ... and the sim hands them each step directly, publishing it as well for us.
        steps_seen = []
        node.create_subscription(FleetObservation, "/feddpr/fleet_observation",
                                 steps_seen.append, 50)
        expected_nodes = {("fl_server", "/feddpr"), ("uav_mec_sim", "/feddpr")} | {
            ("agent", f"/feddpr/uav_{j}") for j in (1, 2, 3)}

        def spin_while_training():
            assert job.poll() is None, f"the job ended; {log}:\n{log.read_text()[-3000:]}"
            node.spin_once()

        wait_until(lambda: expected_nodes <= set(node.get_node_names_and_namespaces()),
                   GRAPH_S, spin_while_training, "every node of the graph")
        wait_until(lambda: len(received) >= 5, GRAPH_S, spin_while_training,
                   "fleet states during training")
        # every step once the sim has counted this listener, not only at the monitoring
        # cadence (10) that the fleet_state subscription also asks for
        wait_until(lambda: consecutive_steps(uav_states) >= 10, GRAPH_S, spin_while_training,
                   "UAV 2's state at consecutive steps during training")
        wait_until(lambda: len(answers) >= 20, GRAPH_S, spin_while_training,
                   "the agents' answers on fleet_action during training")
        wait_until(lambda: len(steps_seen) >= 20, GRAPH_S, spin_while_training,
                   "the sim's steps on fleet_observation during training")
        topics = dict(node.get_topic_names_and_types())
        services = dict(node.get_service_names_and_types())
        nodes = processes_naming(marker)
        assert len(nodes) == 2, nodes            # the server, and the sim with the agents
        # SIGTERM, which the job handles as Ctrl-C: SIGINT itself is ignored by a job
        # started from a background shell (as CI may start the suite), and so by this one
        job.send_signal(signal.SIGTERM)
        assert job.wait(timeout=60) == 130, log.read_text()[-3000:]   # interrupted, resumable
    wait_until(lambda: not processes_naming(marker), 30.0, lambda: time.sleep(0.1),
               f"the nodes {nodes} to end")
    assert {tuple(a.uav_ids) for a in answers} == {(1, 2, 3)}
    steps = [(a.episode, a.step) for a in answers]
    assert steps == sorted(steps) and len(set(steps)) == len(steps)   # each step once, in order
    # (a listener this slow may lose samples from its keep-last queue, so no check for gaps)
    observed = [(m.episode, m.step) for m in steps_seen]
    assert observed == sorted(observed) and len(set(observed)) == len(observed)
    assert len({e for e, _ in observed}) >= 1 and any(k > 0 for _, k in observed)
    expected_topics = {
        "/feddpr/fleet_state": "feddpr_msgs/msg/FleetState",
        "/feddpr/fleet_observation": "feddpr_msgs/msg/FleetObservation",
        "/feddpr/fleet_action": "feddpr_msgs/msg/FleetAction",
        "/feddpr/episode_metrics": "feddpr_msgs/msg/EpisodeMetrics",
        "/feddpr/round_status": "feddpr_msgs/msg/RoundStatus",
        "/feddpr/evaluation": "feddpr_msgs/msg/EvaluationMetrics",
        "/feddpr/uav_2/state": "feddpr_msgs/msg/UavState",
        "/feddpr/uav_2/action": "feddpr_msgs/msg/UavAction",
        "/feddpr/uav_2/odom": "nav_msgs/msg/Odometry",
        "/feddpr/uav_2/aoi": "feddpr_msgs/msg/AoiReport",
        "/feddpr/uav_2/markers": "visualization_msgs/msg/MarkerArray",
    }
    for name, type_name in expected_topics.items():
        assert topics.get(name) == [type_name], name
    for name, type_name in {"/feddpr/get_global_model": "feddpr_msgs/srv/GetGlobalModel",
                            "/feddpr/upload_update": "feddpr_msgs/srv/UploadUpdate",
                            "/feddpr/reset_episode": "feddpr_msgs/srv/ResetEpisode"}.items():
        assert services.get(name) == [type_name], name
    assert {len(m.uavs) for m in received} == {3}
    assert {m.uav_id for m in uav_states} == {2}


# ---------------------------------------------------------------- a graph started by hand
class HandStartedGraph:
    """The launcher's processes, started one by one so a test can kill and restart them."""

    def __init__(self, cfg, out_dir: Path, **kw):
        self.cfg, self.out_dir = cfg, out_dir
        self.opts = options(**kw)
        self.env = graph_environment(self.opts)
        out_dir.mkdir(parents=True, exist_ok=True)
        params = feddpr_graph.write_params_file(cfg, out_dir)
        self.nodes = {n.name: n for n in plan_nodes(cfg, out_dir, params, self.opts)}

    def start(self, name):
        self.nodes[name].start(self.env)

    def kill(self, name):
        node = self.nodes[name]
        os.killpg(node.proc.pid, signal.SIGKILL)
        node.proc.wait()

    def restart(self, name):
        node = self.nodes[name]
        node.log_path = node.log_path.with_suffix(".restarted.log")
        node.start(self.env)

    def stop_all(self):
        for node in self.nodes.values():
            node.stop()


def watch_steps(node) -> list[int]:
    """Return the step numbers of the fleet observations from now on (the lockstep channel)."""
    from feddpr_msgs.msg import FleetObservation
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    steps: list[int] = []
    node.create_subscription(FleetObservation, "/feddpr/fleet_observation",
                             lambda m: steps.append(int(m.step)),
                             QoSProfile(depth=4, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    return steps


def watch_rounds(node, statuses):
    from feddpr_msgs.msg import RoundStatus
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(RoundStatus, "/feddpr/round_status", statuses.append, qos)


def test_server_killed_and_restarted_resumes_with_no_lost_round(tmp_path):
    # One layout: the agents' side of a restart (resend, retry) is the same ClientSession in
    # every layout, and the killed-agent test below runs the process-per-agent one. Layout (c)
    # runs a round of this size in 0.02-0.1 s, so the kill is timed by the file the server
    # appends as each round closes, not by round_status, which can arrive after the last
    # round on a fast machine.
    from feddpr_server.checkpoint import RunPaths

    rounds = 60
    cfg = small_config(**{"fl.rounds": rounds, "fl.eval_interval": 4})
    graph = HandStartedGraph(cfg, tmp_path / "graph", agents_per_process=3,
                             sim_with_agents=True)
    timing = RunPaths(tmp_path / "graph").round_timing

    def rounds_closed():     # complete lines only: the server may be appending one now
        return timing.read_text(encoding="utf-8").count("\n") if timing.exists() else 0

    statuses = []
    try:
        with ros_node("server_fault_observer") as node:
            watch_rounds(node, statuses)
            for name in graph.nodes:
                graph.start(name)
            wait_until(lambda: rounds_closed() >= 2, GRAPH_S,
                       lambda: node.spin_once(timeout_sec=0.002), "round 2 to be aggregated")
            graph.kill("fl_server")
            assert rounds_closed() < rounds, "killed too late: training was over"
            graph.restart("fl_server")
            wait_until(lambda: any(s.finished for s in statuses), GRAPH_S, node.spin_once,
                       "training to finish after the restart")
            ended = {name: (proc.alive(), proc.proc.returncode if proc.proc else None)
                     for name, proc in graph.nodes.items()}
            graph.stop_all()   # before this node is destroyed (see the agent-fault test)
        for name, proc in graph.nodes.items():
            # (the sim and the agents exit 0 once training is complete)
            alive, code = ended[name]
            assert alive or name == "fl_server" or code == 0, f"{name} died: {proc.tail()}"
    finally:
        graph.stop_all()
    from feddpr_server.metrics import read_summary

    summary = read_summary(tmp_path / "graph" / "summary.json")
    assert summary["complete"] and summary["rounds_completed"] == rounds
    assert "resumed" in graph.nodes["fl_server"].log_path.read_text()
    # No round lost or repeated: the run ends exactly where an uninterrupted one does, and its
    # per-round record (bytes down of the round in flight at the kill included) is the same.
    assert summary["final_model_sha256"] == in_process_hash(cfg, tmp_path / "inproc")
    assert (tmp_path / "graph" / "metrics.csv").read_bytes() == \
        (tmp_path / "inproc" / "metrics.csv").read_bytes()


def test_killed_agent_hovers_round_closes_at_deadline_and_restarted_agent_rejoins(tmp_path):
    # Enough rounds that the restarted agent (seconds to start) still finds some left.
    # The test ends once UAV 2 is back, so the rounds only need to outlast a fast machine
    # (0.02 s a round) until the kill.
    cfg = small_config(**{"fl.rounds": 300, "fl.min_clients": 2, "fl.round_deadline_s": 4.0,
                          "fl.eval_interval": 10})
    graph = HandStartedGraph(cfg, tmp_path / "graph", step_deadline_s=1.0)
    statuses = []
    try:
        with ros_node("agent_fault_observer") as node:   # first, as in the test above
            watch_rounds(node, statuses)
            for name in graph.nodes:
                graph.start(name)
            wait_until(lambda: any(s.round >= 1 for s in statuses), GRAPH_S, node.spin_once,
                       "round 1 to be aggregated")
            # Kill it mid-episode (at a step of the first quarter): between episodes nobody
            # waits on a step deadline, and a restart could come before the sim sees it gone.
            steps = watch_steps(node)
            wait_until(lambda: steps and 0 < steps[-1] <= cfg.env.episode_steps // 4, GRAPH_S,
                       node.spin_once, "a step early in an episode")
            # Only rounds after the kill count: under load a round before it can close at its
            # deadline too (seen once: a service reply Fast DDS could not send in time left
            # UAV 3 out of round 0).
            killed_after = max(s.round for s in statuses)
            graph.kill("uav_2/agent")

            def after_kill():
                return [s for s in statuses if s.round > killed_after]

            wait_until(lambda: any(s.partial and 2 not in s.participants for s in after_kill()),
                       GRAPH_S, node.spin_once, "a round closed at its deadline without UAV 2")
            graph.restart("uav_2/agent")
            partial_round = next(s.round for s in after_kill()
                                 if s.partial and 2 not in s.participants)
            wait_until(lambda: any(s.round > partial_round and list(s.participants) == [1, 2, 3]
                                   for s in statuses), GRAPH_S, node.spin_once,
                       "UAV 2 back among the participants")
            # Stop the graph before this node is destroyed (a participant destroyed while
            # several remote ones leave hung once in rclpy's destroy_node here).
            graph.stop_all()
    finally:
        graph.stop_all()
    # every round closed between the kill and that one went without UAV 2
    assert all(2 not in s.participants for s in after_kill() if s.round <= partial_round)
    sim_log = graph.nodes["uav_mec_sim"].log_path.read_text()
    assert "hover" in sim_log or "inactive" in sim_log
    server_log = graph.nodes["fl_server"].log_path.read_text()
    assert "without UAVs [2]" in server_log


def test_bad_uploads_are_refused_with_a_reason_and_change_nothing(tmp_path):
    from feddpr_msgs.srv import GetGlobalModel, UploadUpdate
    from feddpr_core.model_transfer import chunk_message
    from feddpr_core.hashing import param_checksum

    cfg = small_config(**{"env.num_uavs": 2, "fl.min_clients": 2})
    graph = HandStartedGraph(cfg, tmp_path / "graph")
    graph.start("fl_server")
    try:
        with ros_node("upload_test_client") as node:
            get = node.create_client(GetGlobalModel, "/feddpr/get_global_model")
            upload = node.create_client(UploadUpdate, "/feddpr/upload_update")
            wait_until(lambda: get.service_is_ready() and upload.service_is_ready(), GRAPH_S,
                       node.spin_once, "the server's services")

            def call(client, request, resend_s=None):
                return call_service(node, client, request, GRAPH_S, resend_s)

            def global_model():
                chunks, k = [], 0
                while True:
                    reply = call(get, GetGlobalModel.Request(uav_id=1, chunk_index=k),
                                 resend_s=5.0)
                    chunks.append(np.asarray(reply.model.data, np.float32))
                    k += 1
                    if k == reply.model.num_chunks:
                        return reply, np.concatenate(chunks)

            before, theta = global_model()
            good = theta + np.float32(0.01)

            def send(uav_id, params, round_index=0, checksum=None, num_samples=20,
                     refused=False, config="") -> UploadUpdate.Response:
                request = UploadUpdate.Request(uav_id=uav_id, round=round_index,
                                               num_samples=num_samples, config_hash=config)
                request.model = chunk_message(params, 0, params.size,
                                              checksum or param_checksum(params))
                return call(upload, request, resend_s=5.0 if refused else None)

            bad_nan = good.copy()
            bad_nan[3] = np.nan
            refusals = {
                "wrong_length": send(1, good[:-5], refused=True),
                "non_finite": send(1, bad_nan, refused=True),
                "bad_checksum": send(1, good, checksum="0" * 64, refused=True),
                "unknown_uav": send(9, good, refused=True),
                "future_round": send(1, good, round_index=4, refused=True),
                "config_mismatch": send(1, good, refused=True, config="0" * 64),
            }
            for code, reply in refusals.items():
                assert not reply.accepted and reply.reason.startswith(code), (code, reply.reason)
            after, theta_after = global_model()
            assert after.round == before.round == 0
            assert after.model.checksum == before.model.checksum
            np.testing.assert_array_equal(theta_after, theta)

            first = send(1, good)
            assert first.accepted and first.complete
            # the same upload again (its reply was lost): held, said so again, nothing changes
            resent = send(1, good)
            assert resent.accepted and resent.complete and resent.reason == "ok: held"
            duplicate = send(1, good + np.float32(0.01))
            assert not duplicate.accepted and duplicate.reason.startswith("duplicate_upload")
            assert send(2, good).complete  # the round can now close ...
            # ... once the sim has reported the round's episodes, or at its deadline: no sim
            # runs here, so the round stays open and a late upload is still a duplicate.
            assert send(2, good * 2).reason.startswith("duplicate_upload")
        assert graph.nodes["fl_server"].alive()
    finally:
        graph.stop_all()
