"""Train over the node graph: the federated server, the lockstep sim and one agent per UAV.

    ros2 launch feddpr_server train.launch.py
    ros2 launch feddpr_server train.launch.py layout:=per_uav num_uavs:=4 \
        params_file:=/path/to/my_params.yaml out_dir:=/tmp/feddpr_run domain_id:=7

Arguments (``ros2 launch feddpr_server train.launch.py --show-args`` lists them):
  params_file  ROS parameters for every node (default: this package's config/train.yaml,
               the paper's Table 2 with the keys a user changes first)
  layout       sim_with_agents (default: the sim and every agent in one process, the
               fastest), agents (the sim alone, every agent in a second process) or
               per_uav (the sim alone and a process per agent)
  num_uavs     UAVs J ('' = what params_file says); sets env.num_uavs and fl.min_clients
  namespace    of the whole graph (default feddpr)
  out_dir      the server's run directory ('' = $ROS_HOME/feddpr/runs/graph)
  domain_id    ROS_DOMAIN_ID of the graph ('' = inherit the caller's)

The launch ends by itself when training is complete: the sim exits 0 once the server's
round_status says finished, and its exit shuts the launch down (the server then exits 0 on
the SIGINT). scripts/feddpr train starts the same graph without ros2 launch (the PyPI
wheels have no launch), and waits on it the same way.
"""

from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, OpaqueFunction,
                            RegisterEventHandler, SetEnvironmentVariable)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from feddpr_core.launch_signals import shutdown_on_sigterm

LAYOUTS = ("sim_with_agents", "agents", "per_uav")


def _graph(context):
    arg = {name: LaunchConfiguration(name).perform(context)
           for name in ("params_file", "layout", "num_uavs", "namespace", "out_dir",
                        "domain_id")}
    if arg["layout"] not in LAYOUTS:
        raise RuntimeError(f"layout:={arg['layout']} is not one of {list(LAYOUTS)}")
    namespace = arg["namespace"].strip("/") or "feddpr"
    parameters = [arg["params_file"]]
    if arg["num_uavs"]:
        num_uavs = int(arg["num_uavs"])
        parameters.append({"env.num_uavs": num_uavs, "fl.min_clients": num_uavs})
    actions = []
    if arg["domain_id"]:
        actions.append(SetEnvironmentVariable("ROS_DOMAIN_ID", arg["domain_id"]))

    actions.append(Node(package="feddpr_server", executable="server_node", namespace=namespace,
                        parameters=[*parameters, {"out_dir": arg["out_dir"]}],
                        output="screen"))
    # Multi-node processes take --namespace (a __ns remap would put all their nodes in one).
    group_ns = ["--namespace", namespace]
    # the agents answer on fleet_action only: no other publisher answers for a UAV
    sim_parameters = [*parameters, {"lockstep_channel": "fleet"}]
    if arg["layout"] == "sim_with_agents":
        sim = Node(package="feddpr_agents", executable="sim_with_agents", arguments=group_ns,
                   parameters=sim_parameters, output="screen")
        actions.append(sim)
    else:
        sim = Node(package="feddpr_sim", executable="sim_node", namespace=namespace,
                   parameters=sim_parameters, output="screen")
        actions.append(sim)
        if arg["layout"] == "agents":
            actions.append(Node(package="feddpr_agents", executable="agents",
                                arguments=group_ns, parameters=parameters, output="screen"))
        else:
            count = int(arg["num_uavs"]) if arg["num_uavs"] else _num_uavs(arg["params_file"])
            for j in range(1, count + 1):
                actions.append(Node(package="feddpr_agents", executable="agent_node",
                                    namespace=f"{namespace}/uav_{j}",
                                    parameters=[*parameters, {"uav_id": j}],
                                    output="screen"))
    actions.append(RegisterEventHandler(OnProcessExit(
        target_action=sim,
        on_exit=[EmitEvent(event=Shutdown(reason="the simulation ended (training complete, "
                                                 "or see its log above)"))])))
    return actions


def _num_uavs(params_file: str) -> int:
    """env.num_uavs as the nodes will read it: the params file's, else paper.yaml's."""
    from feddpr_core.config import load_config

    import yaml

    with open(params_file, encoding="utf-8") as fh:
        data = yaml.safe_load(fh) or {}
    for node_params in data.values():
        env = (node_params or {}).get("ros__parameters", {}).get("env", {})
        if "num_uavs" in env:
            return int(env["num_uavs"])
    return load_config().env.num_uavs


def generate_launch_description():
    default_params = [FindPackageShare("feddpr_server"), "/config/train.yaml"]
    return LaunchDescription([
        shutdown_on_sigterm(),
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="ROS parameters file for every node"),
        DeclareLaunchArgument("layout", default_value="sim_with_agents", choices=LAYOUTS,
                              description="process layout of the sim and the agents"),
        DeclareLaunchArgument("num_uavs", default_value="",
                              description="UAVs J ('' = the params file's)"),
        DeclareLaunchArgument("namespace", default_value="feddpr",
                              description="namespace of the graph"),
        DeclareLaunchArgument("out_dir", default_value="",
                              description="run directory ('' = $ROS_HOME/feddpr/runs/graph)"),
        DeclareLaunchArgument("domain_id", default_value="",
                              description="ROS_DOMAIN_ID ('' = inherit)"),
        OpaqueFunction(function=_graph),
    ])
