"""One bridge per vehicle of a UAV stack, and optionally emulated vehicles to fly.

    ros2 launch feddpr_bridge bridge.launch.py stack:=mavros num_vehicles:=3 \
        vehicle_namespace:=/uav{j}/mavros
    ros2 launch feddpr_bridge bridge.launch.py emulate:=true num_vehicles:=10
    ros2 service call /feddpr/uav_1/bridge/enable std_srvs/srv/SetBool "{data: true}"

Arguments (``--show-args`` lists them):
  stack              mavros | ardupilot | as2 | px4 (px4 needs px4_msgs in your workspace)
  num_vehicles       vehicles 1..N, flown by feddpr UAVs 1..N (default 10)
  vehicle_namespace  prefix of vehicle j's stack topics, {j} = its number (default /uav{j})
  namespace          of the feddpr graph (default feddpr); bridge j is <namespace>/uav_j/bridge
  params_file        bridge parameters (default: this package's config/bridge.yaml)
  emulate            true: start emulated vehicles (standard stacks) and enable the bridges
                     at once; false (default): real vehicles, enabled by service only
  domain_id          ROS_DOMAIN_ID ('' = inherit the caller's)
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

ARGS = ("stack", "num_vehicles", "vehicle_namespace", "namespace", "params_file", "emulate",
        "domain_id")


def _bridges(context):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGS}
    count, emulate = int(arg["num_vehicles"]), arg["emulate"].lower() == "true"
    namespace = arg["namespace"].strip("/") or "feddpr"
    vehicles = [arg["vehicle_namespace"].replace("{j}", str(j)) for j in range(1, count + 1)]
    actions = []
    if arg["domain_id"]:
        actions.append(SetEnvironmentVariable("ROS_DOMAIN_ID", arg["domain_id"]))
    if emulate:
        actions.append(Node(package="feddpr_bridge", executable="emulator_node",
                            namespace=namespace,
                            parameters=[{"stack": arg["stack"],
                                         "vehicle_namespaces": vehicles}],
                            output="screen"))
    for j, vehicle in enumerate(vehicles, start=1):
        actions.append(Node(
            package="feddpr_bridge", executable="bridge_node", name="bridge",
            namespace=f"{namespace}/uav_{j}",
            parameters=[arg["params_file"],
                        {"uav_id": j, "stack": arg["stack"], "vehicle_namespace": vehicle,
                         "feddpr_namespace": f"/{namespace}", "enable_on_start": emulate}],
            output="screen"))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("stack", default_value="mavros",
                              description="mavros | ardupilot | as2 | px4"),
        DeclareLaunchArgument("num_vehicles", default_value="10",
                              description="vehicles 1..N"),
        DeclareLaunchArgument("vehicle_namespace", default_value="/uav{j}",
                              description="prefix of vehicle j's stack topics"),
        DeclareLaunchArgument("namespace", default_value="feddpr",
                              description="namespace of the feddpr graph"),
        DeclareLaunchArgument("params_file",
                              default_value=[FindPackageShare("feddpr_bridge"),
                                             "/config/bridge.yaml"],
                              description="bridge parameters"),
        DeclareLaunchArgument("emulate", default_value="false",
                              description="start emulated vehicles and enable the bridges"),
        DeclareLaunchArgument("domain_id", default_value="",
                              description="ROS_DOMAIN_ID ('' = inherit)"),
        OpaqueFunction(function=_bridges),
    ])
