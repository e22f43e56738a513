"""The simulation alone, in real time: a world to fly from the command line or your own nodes.

    ros2 launch feddpr_sim sim.launch.py
    ros2 launch feddpr_sim sim.launch.py rate_hz:=5.0 num_uavs:=2 namespace:=sim
    ros2 topic pub -r 2 /feddpr/uav_1/action feddpr_msgs/msg/UavAction \
        "{uav_id: 1, acceleration: [0.5, 0.0]}"
    ros2 topic echo --once /feddpr/uav_1/state

Arguments (``--show-args`` lists them):
  params_file  ROS parameters (default: this package's config/realtime.yaml)
  rate_hz      world steps per second (default 1.0: real time, step_s = 1 s); also live:
               ros2 param set /feddpr/uav_mec_sim rate_hz 10.0
  num_uavs     UAVs J ('' = what params_file says)
  namespace    of the node (default feddpr)
  domain_id    ROS_DOMAIN_ID ('' = inherit the caller's)
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from feddpr_core.launch_signals import shutdown_on_sigterm


def _sim(context):
    arg = {name: LaunchConfiguration(name).perform(context)
           for name in ("params_file", "rate_hz", "num_uavs", "namespace", "domain_id")}
    overrides = {"mode": "realtime", "rate_hz": float(arg["rate_hz"])}
    if arg["num_uavs"]:
        overrides.update({"env.num_uavs": int(arg["num_uavs"]),
                          "fl.min_clients": int(arg["num_uavs"])})
    actions = []
    if arg["domain_id"]:
        actions.append(SetEnvironmentVariable("ROS_DOMAIN_ID", arg["domain_id"]))
    actions.append(Node(package="feddpr_sim", executable="sim_node",
                        namespace=arg["namespace"].strip("/") or "feddpr",
                        parameters=[arg["params_file"], overrides], output="screen"))
    return actions


def generate_launch_description():
    return LaunchDescription([
        shutdown_on_sigterm(),
        DeclareLaunchArgument("params_file",
                              default_value=[FindPackageShare("feddpr_sim"),
                                             "/config/realtime.yaml"],
                              description="ROS parameters file of the sim node"),
        DeclareLaunchArgument("rate_hz", default_value="1.0",
                              description="world steps per second"),
        DeclareLaunchArgument("num_uavs", default_value="",
                              description="UAVs J ('' = the params file's)"),
        DeclareLaunchArgument("namespace", default_value="feddpr",
                              description="namespace of the sim node"),
        DeclareLaunchArgument("domain_id", default_value="",
                              description="ROS_DOMAIN_ID ('' = inherit)"),
        OpaqueFunction(function=_sim),
    ])
