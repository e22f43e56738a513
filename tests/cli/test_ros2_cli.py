"""The graph as a ROS user meets it: ros2 run, param, topic, service and launch, for real.

Each test starts what it needs in process groups of its own on the run's ROS_DOMAIN_ID
(loopback discovery), waits on the graph (``ros2 node list``) or on a node's log line, and
ends only the groups it started.
"""

from __future__ import annotations

import json
import signal
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml

from ros2_cli import INSTALL, REPO, ros2, started, wait_for_node

# A tiny world and run: two UAVs, short episodes, two rounds.
TINY = {"env": {"num_uavs": 2, "episode_steps": 10, "num_ues": 10, "obstacles_min": 2,
                "obstacles_max": 3},
        "fl": {"rounds": 2, "min_clients": 2, "eval_interval": 1000, "eval_episodes": 1},
        "ppo": {"batch_size": 10}}
SIM = "/feddpr/uav_mec_sim"


def params_file(tmp_path: Path, values: dict = TINY, node: str = "/**") -> Path:
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({node: {"ros__parameters": values}}))
    return path


def realtime_params(tmp_path: Path, rate_hz: float = 10.0) -> Path:
    values = {**TINY, "mode": "realtime", "rate_hz": rate_hz}
    values["env"] = {**TINY["env"], "episode_steps": 100000}
    return params_file(tmp_path, values)


def assert_clean_exit(process, code: int, timeout_s: float = 20.0) -> None:
    rc = process.wait(timeout_s)
    out = process.output()
    assert rc == code, f"exit code {rc}, wanted {code}:\n{out[-3000:]}"
    assert "Traceback" not in out and "RCLError" not in out, out[-3000:]
    assert not process.group_alive(), "a process of the group outlived its leader"


# ---------------------------------------------------------------- ros2 run, no arguments
def test_ros2_run_every_executable_without_arguments(cli_env, tmp_path):
    """Each executable does something sensible with no arguments.

    The sim waits in lockstep, the server writes under $ROS_HOME (not the caller's cwd) and
    says where, agents and sim_with_agents start every UAV of the configuration, agent_node
    says how to name its UAV; SIGINT and SIGTERM end each with exit code 0.
    """
    listed = ros2("pkg", "executables", env=cli_env).stdout.split("\n")
    executables = sorted(line.strip() for line in listed if line.startswith("feddpr_"))
    assert executables == ["feddpr_agents agent_node", "feddpr_agents agents",
                           "feddpr_agents sim_with_agents", "feddpr_bridge bridge_node",
                           "feddpr_bridge bridges", "feddpr_bridge emulator_node",
                           "feddpr_bridge pilot_node",
                           "feddpr_server server_node", "feddpr_sim sim_node"]
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    env = {**cli_env, "ROS_HOME": str(tmp_path / "ros_home")}

    # the three that need an argument say which, and exit 2 (run side by side: no graph)
    usage = {("feddpr_agents", "agent_node"): "-p uav_id:=N",
             ("feddpr_bridge", "bridges"): "--count N",
             ("feddpr_bridge", "pilot_node"): "-p model:=PATH"}
    with ThreadPoolExecutor(len(usage)) as pool:
        runs = {key: pool.submit(ros2, "run", *key, env=env, timeout_s=120) for key in usage}
    for key, line in usage.items():
        done = runs[key].result()
        assert done.returncode == 2 and line in done.stdout, (key, done.stdout)

    expect = {"sim_node": [SIM], "server_node": ["/feddpr/fl_server"],
              "agents": [f"/feddpr/uav_{j}/agent" for j in (1, 10)],
              "sim_with_agents": [SIM, "/feddpr/uav_10/agent"],
              "bridge_node": ["/bridge"], "emulator_node": ["/vehicle_emulator"]}
    for k, (executable, nodes) in enumerate(expect.items()):
        package = {"sim_node": "feddpr_sim", "server_node": "feddpr_server",
                   "bridge_node": "feddpr_bridge", "emulator_node": "feddpr_bridge"}.get(
            executable, "feddpr_agents")
        # Ctrl-C reaches `ros2 run` and the node (one process group); SIGTERM is what a
        # supervisor sends the node itself (`ros2 run` would die of it with -15, its own
        # behaviour), so that case starts the very file `ros2 run` resolves.
        terminate = k % 2 == 1
        cmd = ([str(INSTALL / package / "lib" / package / executable)] if terminate
               else ["ros2", "run", package, executable])
        with started(cmd, tmp_path / f"{executable}.log", cwd=cwd, env=env) as process:
            for name in nodes:
                wait_for_node(name, env=env)
            process.signal_group(signal.SIGTERM if terminate else signal.SIGINT)
            assert_clean_exit(process, 0)
        if executable == "server_node":
            run_dir = tmp_path / "ros_home" / "feddpr" / "runs" / "graph"
            assert f"run directory: {run_dir}" in process.output()
    assert list(cwd.iterdir()) == [], "a node wrote into the caller's working directory"


# ---------------------------------------------------------------- parameters
def test_param_describe_set_and_refusals(cli_env, tmp_path):
    params = params_file(tmp_path)
    with started(["ros2", "run", "feddpr_sim", "sim_node", "--ros-args", "--params-file",
                  str(params)], tmp_path / "sim.log") as sim, \
         started(["ros2", "run", "feddpr_agents", "agents", "--ros-args", "--params-file",
                  str(params)], tmp_path / "agents.log"):
        wait_for_node(SIM)
        wait_for_node("/feddpr/uav_2/agent")
        described = ros2("param", "describe", SIM, "env.k_max", "stall_warning_s").stdout
        assert "Description: K_max" in described and "Read only: true" in described
        # the rule config validation states, and its range, for every configuration key
        assert "Additional constraints: must be >= 1; validated at start-up" in described
        assert "Min value: 1" in described, described
        assert "Additional constraints: > 0 s" in described
        ranged = ros2("param", "describe", SIM, "lockstep_spin_s").stdout
        assert "Min value: 0.0" in ranged and "Max value: 0.01" in ranged, ranged
        refused = ros2("param", "set", SIM, "monitoring_every_steps", "-2").stdout
        assert "Setting parameter failed" in refused and "out of range" in refused, refused

        refused = ros2("param", "set", SIM, "env.k_max", "5").stdout
        assert "Setting parameter failed" in refused and "read-only" in refused
        assert "Integer value is: 10" in ros2("param", "get", SIM, "env.k_max").stdout
        refused = ros2("param", "set", SIM, "stall_warning_s", "-1.0").stdout
        assert "Setting parameter failed: stall_warning_s: must be > 0.0 s" in refused
        assert "Set parameter successful" in ros2("param", "set", SIM, "stall_warning_s",
                                                  "12.5").stdout
        assert "Double value is: 12.5" in ros2("param", "get", SIM, "stall_warning_s").stdout
        sim.wait_for_output("stall_warning_s set to 12.5", 10)

        # the agents answer ros2 param too
        got = ros2("param", "get", "/feddpr/uav_2/agent", "uav_id").stdout
        assert "Integer value is: 2" in got, got
        listed = ros2("param", "list", "/feddpr/uav_1/agent").stdout
        assert "method.name" in listed and "server_timeout_s" in listed


# ---------------------------------------------------------------- topics and services
def echo_once(topic: str, field: str | None = None):
    """Return one message of ``topic`` (or one field of it) as ``ros2 topic echo`` gives it."""
    args = ["topic", "echo", "--once", *(["--field", field] if field else []), topic]
    out = ros2(*args, timeout_s=60).stdout
    # echo's own notices come first: a discovery WARNING, "A message was lost!!!" and its
    # tab-indented counts
    lines = [line for line in out.splitlines()
             if not line.startswith(("WARNING", "A message was lost", "\t"))]
    return yaml.safe_load("\n".join(lines).split("---")[0])


def current_step() -> int:
    return int(echo_once("/feddpr/fleet_state", "step"))


def test_realtime_state_echo_pub_and_reset(cli_env, tmp_path):
    """Echo, publish and reset the real-time sim with the ros2 CLI.

    A late ``topic echo --once`` gets the current state, ``topic pub`` flies a UAV as
    documented, and ``service call reset_episode`` starts the episode it names.
    """
    with started(["ros2", "run", "feddpr_sim", "sim_node", "--ros-args", "--params-file",
                  str(realtime_params(tmp_path, rate_hz=2.0))], tmp_path / "sim.log") as sim:
        wait_for_node(SIM)
        before = current_step()
        echoed = echo_once("/feddpr/uav_1/state", "step")
        assert echoed >= before, (before, echoed)

        # fly towards the middle of the area (an outward speed dies at its edge)
        state = echo_once("/feddpr/uav_1/state")
        x = state["position"]["x"] - state["area_origin"]["x"]
        east = 1.0 if x < state["area_size"] / 2 else -1.0
        with started(["ros2", "topic", "pub", "-r", "5", "/feddpr/uav_1/action",
                      "feddpr_msgs/msg/UavAction",
                      f"{{uav_id: 1, acceleration: [{0.3 * east}, 0.0]}}"],
                     tmp_path / "pub.log") as pub:
            pub.wait_for_output("publishing #15", 30)   # (discovery takes ~3 s)
            moved = echo_once("/feddpr/uav_1/state")
        dx = moved["position"]["x"] - state["position"]["x"]
        assert east * dx > 1.0 and east * moved["velocity"]["x"] >= 0.0, (state, moved)

        reply = ros2("service", "call", "/feddpr/reset_episode",
                     "feddpr_msgs/srv/ResetEpisode", "{episode: 7}", timeout_s=60).stdout
        assert "success=True" in reply, reply
        assert echo_once("/feddpr/uav_2/state", "episode") == 7
        sim.signal_group(signal.SIGINT)
        assert_clean_exit(sim, 0)


# ---------------------------------------------------------------- launch
# (the agents-only layout runs the same multi-node executable code as sim_with_agents,
# and scripts/feddpr_graph's tests run every layout; two launches keep the suite short)
@pytest.mark.parametrize("layout, namespace", [("sim_with_agents", "swarm"),
                                               ("per_uav", "feddpr")])
def test_launch_train_ends_by_itself(cli_env, tmp_path, layout, namespace):
    """``ros2 launch feddpr_server train.launch.py`` trains in each process layout.

    It ends with exit 0 when training is complete, the run written; with another
    namespace the whole graph (server, sim, every agent) moves there.
    """
    out_dir = tmp_path / "run"
    with started(["ros2", "launch", "feddpr_server", "train.launch.py",
                  f"params_file:={params_file(tmp_path)}", f"layout:={layout}",
                  "num_uavs:=2", f"out_dir:={out_dir}", f"namespace:={namespace}"],
                 tmp_path / "launch.log") as launch:
        assert_clean_exit(launch, 0, timeout_s=240)
    if namespace != "feddpr":
        assert f"[{namespace}.uav_1.agent]" in launch.output()
        assert f"[{namespace}.uav_mec_sim]" in launch.output()
    summary = yaml.safe_load((out_dir / "summary.json").read_text())
    assert summary["complete"] and summary["rounds_completed"] == 2
    assert "training complete" in launch.output()


@pytest.mark.parametrize("sig, to", [(signal.SIGINT, "group"), (signal.SIGTERM, "launch")])
def test_launch_train_stops_cleanly_mid_training(cli_env, tmp_path, sig, to):
    """A signal while the graph trains ends the launch and every node with exit code 0.

    Ctrl-C reaches the whole group (a terminal's signal); SIGTERM, as ``kill`` sends it,
    reaches the launch alone, which must stop its nodes itself.
    """
    values = {**TINY, "fl": {**TINY["fl"], "rounds": 100000}}
    with started(["ros2", "launch", "feddpr_server", "train.launch.py",
                  f"params_file:={params_file(tmp_path, values)}", "num_uavs:=2",
                  f"out_dir:={tmp_path / 'run'}"], tmp_path / "launch.log") as launch:
        launch.wait_for_output("round 2/100000 aggregated", timeout_s=180)
        if to == "group":
            launch.signal_group(sig)
        else:
            launch.signal_leader(sig)
        assert_clean_exit(launch, 0, timeout_s=60)


@pytest.mark.parametrize("sig, to", [(signal.SIGINT, "group"), (signal.SIGTERM, "group"),
                                     (signal.SIGINT, "launch"), (signal.SIGTERM, "launch")])
def test_launch_sim_stops_cleanly_on_signal(cli_env, tmp_path, sig, to):
    """Stop the real-time sim under ros2 launch with a signal to its group or to it alone.

    The installed params file loads. Ctrl-C (SIGINT) and SIGTERM, as a terminal, ``kill``
    or a service manager send them, end everything with exit code 0 and leave no orphan:
    Jazzy's launch alone dies by SIGTERM and leaves its nodes running
    (``feddpr_core.launch_signals``).
    """
    with started(["ros2", "launch", "feddpr_sim", "sim.launch.py", "num_uavs:=2",
                  "rate_hz:=20.0"], tmp_path / "launch.log") as launch:
        wait_for_node(SIM)
        assert "Double value is: 20.0" in ros2("param", "get", SIM, "rate_hz").stdout
        if to == "group":
            launch.signal_group(sig)
        else:
            launch.signal_leader(sig)
        assert_clean_exit(launch, 0)
        assert "process has finished cleanly" in launch.output()


def test_launch_files_are_installed_with_their_params(cli_env):
    for package, launch_file, config in (("feddpr_server", "train.launch.py", "train.yaml"),
                                         ("feddpr_sim", "sim.launch.py", "realtime.yaml"),
                                         ("feddpr_bridge", "bridge.launch.py", "bridge.yaml"),
                                         ("feddpr_bridge", "deploy.launch.py", "bridge.yaml")):
        share = REPO / "ros2_ws" / "install" / package / "share" / package
        assert (share / "launch" / launch_file).is_file()
        assert (share / "config" / config).is_file()
        shown = ros2("launch", package, launch_file, "--show-args").stdout
        assert "domain_id" in shown
        assert ("model" in shown) if launch_file == "deploy.launch.py" else \
            ("params_file" in shown and "namespace" in shown)


def test_launch_bridges_with_emulated_vehicles(cli_env, tmp_path):
    """``ros2 launch feddpr_bridge bridge.launch.py emulate:=true`` flies what it is told.

    A bridge per vehicle comes up enabled (emulated vehicles only), takes an action sent
    with ``ros2 topic pub`` and says so on its status; the enable service answers
    ``ros2 service call``; Ctrl-C ends the launch with exit code 0.
    """
    bridge = "/feddpr/uav_2/bridge"
    with started(["ros2", "launch", "feddpr_bridge", "bridge.launch.py", "emulate:=true",
                  "num_vehicles:=2"], tmp_path / "launch.log") as launch:   # one process
        wait_for_node(bridge)
        wait_for_node("/feddpr/vehicle_emulator")
        described = ros2("param", "describe", bridge, "deadline_s").stdout
        assert "Read only: true" in described and "hover hold" in described, described
        with started(["ros2", "topic", "pub", "-r", "2", "/feddpr/uav_2/action",
                      "feddpr_msgs/msg/UavAction", "{uav_id: 2, acceleration: [0.5, 0.0]}"],
                     tmp_path / "pub.log"):
            deadline = time.monotonic() + 60
            status = ""
            while "mode: policy" not in status and time.monotonic() < deadline:
                status = ros2("topic", "echo", "--once", "/feddpr/uav_2/bridge_status",
                              timeout_s=60).stdout
            assert "mode: policy" in status and "enabled: true" in status, status
        reply = ros2("service", "call", f"{bridge}/enable", "std_srvs/srv/SetBool",
                     "{data: false}", timeout_s=60).stdout
        assert "success=True" in reply and "disabled" in reply, reply
        launch.signal_group(signal.SIGINT)
        assert_clean_exit(launch, 0)


def test_launch_deploy_flies_a_model_and_ends(cli_env, tmp_path):
    """``ros2 launch feddpr_bridge deploy.launch.py`` flies a committed model, then ends.

    The twin sim, the pilot, the bridges and emulated vehicles; the launch ends with exit 0
    when the sim has flown its episode.
    """
    model = (REPO / "results" / "runs" / "feddpr-learner-k10-L300-a0.03-s0-6b40a754"
             / "models" / "global.npz")
    with started(["ros2", "launch", "feddpr_bridge", "deploy.launch.py", f"model:={model}",
                  "emulate:=true", "steps:=2"], tmp_path / "launch.log") as launch:
        assert_clean_exit(launch, 0, timeout_s=180)
    assert "1 episodes done" in launch.output()
    assert "flying 10 UAVs" in launch.output()


def test_launch_deploy_trains_online_and_ends(cli_env, tmp_path):
    """``deploy.launch.py train_rounds:=1``: the agents train on the twin, then it ends.

    A server going on from the committed model, the agents of the 10 UAVs, the twin paced by
    them; the launch ends with exit 0 once training is complete, the run in ``run_dir``.
    """
    model = (REPO / "results" / "runs" / "feddpr-learner-k10-L300-a0.03-s0-6b40a754"
             / "models" / "global.npz")
    run_dir = tmp_path / "run"
    with started(["ros2", "launch", "feddpr_bridge", "deploy.launch.py", f"model:={model}",
                  "emulate:=true", "steps:=1", "train_rounds:=1", f"run_dir:={run_dir}"],
                 tmp_path / "launch.log") as launch:
        assert_clean_exit(launch, 0, timeout_s=240)
    assert "training complete" in launch.output()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["complete"] and summary["rounds_completed"] == 1
