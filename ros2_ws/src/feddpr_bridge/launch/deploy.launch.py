"""Fly a trained model: the twin sim, the pilot, a bridge per vehicle, optionally emulated ones.

    ros2 launch feddpr_bridge deploy.launch.py model:=RUN_DIR/models/global.npz emulate:=true
    ros2 launch feddpr_bridge deploy.launch.py model:=RUN_DIR/models/global.npz \
        stack:=mavros vehicle_namespace:=/uav{j}/mavros
    ros2 launch feddpr_bridge deploy.launch.py model:=RUN_DIR/models/global.npz \
        emulate:=true train_rounds:=5 run_dir:=runs/online

The same graph as ``scripts/feddpr deploy`` (which also reports progress and the sim-only
comparison), for system-ROS users. Arguments (``--show-args``):
  model              trained model (.npz); its run's config.yaml configures every node
  stack              mavros | ardupilot | as2 | px4
  vehicle_namespace  prefix of vehicle j's stack topics, {j} = 1..J (default /uav{j})
  emulate            true: emulated vehicles, bridges enabled at once; false (default): real
                     vehicles, each bridge enabled by its service only
  action             mean (default) | sample
  episodes           episodes before the launch ends (0 = until stopped; default 1)
  steps              steps per episode ('' = the model's env.episode_steps)
  domain_id          ROS_DOMAIN_ID ('' = inherit the caller's)
  train_rounds       0 (default): fly the model (the pilot); N: train online for N rounds
                     with the vehicles in the loop: a server going on from the model, the
                     agents of every UAV, the twin paced by them (twin_pacing:=agents)
  run_dir            train_rounds: the run's directory ('' = the server's default)
The launch ends when the sim has flown its episodes, or when training is complete.
"""

from pathlib import Path

from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, IncludeLaunchDescription,
                            OpaqueFunction, RegisterEventHandler, SetEnvironmentVariable)
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from feddpr_core.launch_signals import shutdown_on_sigterm

ARGS = ("model", "stack", "vehicle_namespace", "emulate", "action", "episodes", "steps",
        "domain_id", "train_rounds", "run_dir")


def _deploy(context):
    from feddpr_server.checkpoint import RunPaths
    from feddpr_core.config import load_config

    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGS}
    model = Path(arg["model"]).expanduser().resolve()
    if not model.is_file():
        raise RuntimeError(f"model:={arg['model']} is not a file")
    config = RunPaths.of_model(model).config
    cfg = load_config(config if config.is_file() else None)
    j, emulate = cfg.env.num_uavs, arg["emulate"].lower() == "true"
    rounds = int(arg["train_rounds"] or 0)
    common = {"config_file": str(config) if config.is_file() else ""}
    if rounds:   # training: every node's configuration must be the server's
        common["fl.rounds"] = rounds
        if arg["steps"]:
            common["env.episode_steps"] = int(arg["steps"])
    actions = []
    if arg["domain_id"]:
        actions.append(SetEnvironmentVariable("ROS_DOMAIN_ID", arg["domain_id"]))
    # the vehicles' bridges (and emulated vehicles) as bridge.launch.py starts them
    actions.append(IncludeLaunchDescription(
        PythonLaunchDescriptionSource(str(Path(__file__).with_name("bridge.launch.py"))),
        launch_arguments={"stack": arg["stack"], "num_vehicles": str(j),
                          "vehicle_namespace": arg["vehicle_namespace"], "namespace": "feddpr",
                          "layout": "one_process", "config_file": common["config_file"],
                          "emulate": str(emulate).lower()}.items()))
    sim_params = {**common, "mode": "twin", "rate_hz": 1.0 / cfg.env.step_s}
    if rounds:
        server = {**common, "initial_model": str(model), "resume": False}
        if arg["run_dir"]:
            server["out_dir"] = str(Path(arg["run_dir"]).expanduser().resolve())
        actions.append(Node(package="feddpr_server", executable="server_node",
                            namespace="feddpr", parameters=[server], output="screen"))
        actions.append(Node(package="feddpr_agents", executable="agents",
                            parameters=[common], output="screen"))
        sim_params["twin_pacing"] = "agents"
    else:
        actions.append(Node(package="feddpr_bridge", executable="pilot_node",
                            namespace="feddpr", output="screen",
                            parameters=[{**common, "model": str(model),
                                         "action": arg["action"]}]))
        sim_params["max_episodes"] = int(arg["episodes"])
        if arg["steps"]:
            sim_params["env.episode_steps"] = int(arg["steps"])
    sim = Node(package="feddpr_sim", executable="sim_node", namespace="feddpr",
               parameters=[sim_params], output="screen")
    actions += [sim, RegisterEventHandler(OnProcessExit(
        target_action=sim, on_exit=[EmitEvent(event=Shutdown(reason="the twin is done"))]))]
    return actions


def generate_launch_description():
    return LaunchDescription([
        shutdown_on_sigterm(),
        DeclareLaunchArgument("model", description="trained model (.npz)"),
        DeclareLaunchArgument("stack", default_value="mavros",
                              description="mavros | ardupilot | as2 | px4"),
        DeclareLaunchArgument("vehicle_namespace", default_value="/uav{j}",
                              description="prefix of vehicle j's stack topics"),
        DeclareLaunchArgument("emulate", default_value="false",
                              description="emulated vehicles, bridges enabled at once"),
        DeclareLaunchArgument("action", default_value="mean", description="mean | sample"),
        DeclareLaunchArgument("episodes", default_value="1",
                              description="episodes before the launch ends (0 = unlimited)"),
        DeclareLaunchArgument("steps", default_value="",
                              description="steps per episode ('' = the model's)"),
        DeclareLaunchArgument("domain_id", default_value="",
                              description="ROS_DOMAIN_ID ('' = inherit)"),
        DeclareLaunchArgument("train_rounds", default_value="0",
                              description="0: fly the model; N: train online N rounds"),
        DeclareLaunchArgument("run_dir", default_value="",
                              description="train_rounds: the run directory ('' = default)"),
        OpaqueFunction(function=_deploy),
    ])
