"""The graph as a ROS user meets it: ros2 run, param, topic, service and launch, for real.

Each test starts what it needs in process groups of its own on the run's ROS_DOMAIN_ID
(loopback discovery), waits on the graph (``ros2 node list``) or on a node's log line, and
ends only the groups it started.
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
import yaml

from ros2_cli import NO_DAEMON, REPO, ros2, started, wait_for_node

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
    """Each executable does something sensible with no arguments: the sim waits in
    lockstep, the server writes under $ROS_HOME (not the caller's cwd) and says where,
    agents and sim_with_agents start every UAV of the configuration, agent_node says how to
    name its UAV; SIGINT and SIGTERM end each with exit code 0."""
    listed = ros2("pkg", "executables", env=cli_env).stdout.split("\n")
    executables = sorted(line.strip() for line in listed if line.startswith("feddpr_"))
    assert executables == ["feddpr_agents agent_node", "feddpr_agents agents",
                           "feddpr_agents sim_with_agents", "feddpr_server server_node",
                           "feddpr_sim sim_node"]
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    env = {**cli_env, "ROS_HOME": str(tmp_path / "ros_home")}

    agent = ros2("run", "feddpr_agents", "agent_node", env=env, timeout_s=120)
    assert agent.returncode == 2 and "-p uav_id:=N" in agent.stdout, agent.stdout

    expect = {"sim_node": [SIM], "server_node": ["/feddpr/fl_server"],
              "agents": [f"/feddpr/uav_{j}/agent" for j in (1, 10)],
              "sim_with_agents": [SIM, "/feddpr/uav_10/agent"]}
    for k, (executable, nodes) in enumerate(expect.items()):
        package = {"sim_node": "feddpr_sim", "server_node": "feddpr_server"}.get(
            executable, "feddpr_agents")
        with started(["ros2", "run", package, executable], tmp_path / f"{executable}.log",
                     cwd=cwd, env=env) as process:
            for name in nodes:
                wait_for_node(name, env=env)
            process.signal_group(signal.SIGTERM if k % 2 else signal.SIGINT)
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
        described = ros2("param", "describe", SIM, "env.k_max", "stall_warning_s",
                         *NO_DAEMON).stdout
        assert "Description: K_max" in described and "Read only: true" in described
        assert "Additional constraints: > 0 s" in described

        refused = ros2("param", "set", SIM, "env.k_max", "5", *NO_DAEMON).stdout
        assert "Setting parameter failed" in refused and "read-only" in refused
        assert "Integer value is: 10" in ros2("param", "get", SIM, "env.k_max",
                                              *NO_DAEMON).stdout
        refused = ros2("param", "set", SIM, "stall_warning_s", "-1.0", *NO_DAEMON).stdout
        assert "Setting parameter failed: stall_warning_s: must be > 0.0 s" in refused
        assert "Set parameter successful" in ros2("param", "set", SIM, "stall_warning_s",
                                                  "12.5", *NO_DAEMON).stdout
        assert "Double value is: 12.5" in ros2("param", "get", SIM, "stall_warning_s",
                                               *NO_DAEMON).stdout
        sim.wait_for_output("stall_warning_s set to 12.5", 10)

        # the agents answer ros2 param too
        assert "Integer value is: 2" in ros2("param", "get", "/feddpr/uav_2/agent", "uav_id",
                                             *NO_DAEMON).stdout
        listed = ros2("param", "list", "/feddpr/uav_1/agent", *NO_DAEMON).stdout
        assert "method.name" in listed and "server_timeout_s" in listed


# ---------------------------------------------------------------- topics and services
def current_step() -> int:
    out = ros2("topic", "echo", "--once", "--field", "step", "/feddpr/fleet_state",
               "--no-daemon", timeout_s=60).stdout
    return int(out.split()[0])


def test_realtime_state_echo_pub_and_reset(cli_env, tmp_path):
    """A late ``topic echo --once`` gets the current state, ``topic pub`` flies a UAV as
    documented, and ``service call reset_episode`` starts the episode it names."""
    with started(["ros2", "run", "feddpr_sim", "sim_node", "--ros-args", "--params-file",
                  str(realtime_params(tmp_path, rate_hz=2.0))], tmp_path / "sim.log") as sim:
        wait_for_node(SIM)
        before = current_step()
        echoed = ros2("topic", "echo", "--once", "--field", "step", "/feddpr/uav_1/state",
                      "--no-daemon", timeout_s=60).stdout
        assert int(echoed.split()[0]) >= before, (before, echoed)

        # fly towards the middle of the area (an outward speed dies at its edge)
        state = yaml.safe_load(ros2("topic", "echo", "--once", "/feddpr/uav_1/state",
                                    "--no-daemon", timeout_s=60).stdout.split("---")[0])
        x = state["position"]["x"] - state["area_origin"]["x"]
        east = 1.0 if x < state["area_size"] / 2 else -1.0
        with started(["ros2", "topic", "pub", "-r", "5", "/feddpr/uav_1/action",
                      "feddpr_msgs/msg/UavAction",
                      f"{{uav_id: 1, acceleration: [{east}, 0.0]}}"],
                     tmp_path / "pub.log") as pub:
            pub.wait_for_output("publishing #3", 30)
            speed = ros2("topic", "echo", "--once", "--field", "velocity.x",
                         "/feddpr/uav_1/state", "--no-daemon", timeout_s=60).stdout
        assert east * float(speed.split()[0]) > 0.5, (x, speed)

        reply = ros2("service", "call", "/feddpr/reset_episode",
                     "feddpr_msgs/srv/ResetEpisode", "{episode: 7}", timeout_s=60).stdout
        assert "success=True" in reply, reply
        episode = ros2("topic", "echo", "--once", "--field", "episode", "/feddpr/uav_2/state",
                       "--no-daemon", timeout_s=60).stdout
        assert int(episode.split()[0]) == 7
        sim.signal_group(signal.SIGINT)
        assert_clean_exit(sim, 0)


# ---------------------------------------------------------------- launch
@pytest.mark.parametrize("layout", ["sim_with_agents", "agents", "per_uav"])
def test_launch_train_ends_by_itself(cli_env, tmp_path, layout):
    """``ros2 launch feddpr_server train.launch.py`` trains in each process layout and
    ends with exit 0 when training is complete, the run written."""
    out_dir = tmp_path / "run"
    with started(["ros2", "launch", "feddpr_server", "train.launch.py",
                  f"params_file:={params_file(tmp_path)}", f"layout:={layout}",
                  "num_uavs:=2", f"out_dir:={out_dir}"], tmp_path / "launch.log") as launch:
        assert_clean_exit(launch, 0, timeout_s=240)
    summary = yaml.safe_load((out_dir / "summary.json").read_text())
    assert summary["complete"] and summary["rounds_completed"] == 2
    assert "training complete" in launch.output()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_launch_sim_stops_cleanly_on_signal(cli_env, tmp_path, sig):
    """The real-time sim under ros2 launch: the installed params file loads, and a signal
    to the launch's process group ends everything with exit code 0."""
    with started(["ros2", "launch", "feddpr_sim", "sim.launch.py", "num_uavs:=2",
                  "rate_hz:=20.0"], tmp_path / "launch.log") as launch:
        wait_for_node(SIM)
        assert "Double value is: 20.0" in ros2("param", "get", SIM, "rate_hz",
                                               *NO_DAEMON).stdout
        launch.signal_group(sig)
        assert_clean_exit(launch, 0)


def test_launch_files_are_installed_with_their_params(cli_env):
    for package, launch_file, config in (("feddpr_server", "train.launch.py", "train.yaml"),
                                         ("feddpr_sim", "sim.launch.py", "realtime.yaml")):
        share = REPO / "ros2_ws" / "install" / package / "share" / package
        assert (share / "launch" / launch_file).is_file()
        assert (share / "config" / config).is_file()
        shown = ros2("launch", package, launch_file, "--show-args").stdout
        assert "params_file" in shown and "namespace" in shown and "domain_id" in shown
