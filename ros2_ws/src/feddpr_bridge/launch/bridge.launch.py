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
  layout             one_process (default: every bridge on one executor, a ground station
                     flying the fleet; the lower latency tail here) or per_vehicle (a
                     process each, as on each vehicle's companion computer)
  config_file        the policy's training configuration (a run's config.yaml; '' = none):
                     its env keys (area, V_max, step, alpha) override params_file's
  emulate            true: start emulated vehicles (standard stacks) and enable the bridges
                     at once; false (default): real vehicles, enabled by service only
  domain_id          ROS_DOMAIN_ID ('' = inherit the caller's)
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from feddpr_core.launch_signals import shutdown_on_sigterm

ARGS = ("stack", "num_vehicles", "vehicle_namespace", "namespace", "params_file", "layout",
        "config_file", "emulate", "domain_id")
LAYOUTS = ("one_process", "per_vehicle")


def _bridges(context):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGS}
    count, emulate = int(arg["num_vehicles"]), arg["emulate"].lower() == "true"
    if arg["layout"] not in LAYOUTS:
        raise RuntimeError(f"layout:={arg['layout']} is not one of {list(LAYOUTS)}")
    namespace = arg["namespace"].strip("/") or "feddpr"
    vehicles = [arg["vehicle_namespace"].replace("{j}", str(j)) for j in range(1, count + 1)]
    actions = []
    if arg["domain_id"]:
        actions.append(SetEnvironmentVariable("ROS_DOMAIN_ID", arg["domain_id"]))
    common = {"stack": arg["stack"], "feddpr_namespace": f"/{namespace}",
              "enable_on_start": emulate}
    emulated = {"stack": arg["stack"], "vehicle_namespaces": vehicles}
    if arg["config_file"]:
        from feddpr_core.config import load_config, to_flat_dict

        trained = to_flat_dict(load_config(arg["config_file"]))
        common.update({k: list(v) if isinstance(v, tuple) else v for k, v in trained.items()
                       if k.startswith("env.")})
        emulated["heterogeneity_alpha"] = trained["env.heterogeneity_alpha"]
    if emulate:
        actions.append(Node(package="feddpr_bridge", executable="emulator_node",
                            namespace=namespace, parameters=[emulated], output="screen"))
    if arg["layout"] == "one_process":
        actions.append(Node(
            package="feddpr_bridge", executable="bridges",
            arguments=["--count", str(count), "--vehicle-namespace", arg["vehicle_namespace"],
                       "--namespace", namespace],
            parameters=[arg["params_file"], common], output="screen"))
        return actions
    for j, vehicle in enumerate(vehicles, start=1):
        actions.append(Node(
            package="feddpr_bridge", executable="bridge_node", name="bridge",
            namespace=f"{namespace}/uav_{j}",
            parameters=[arg["params_file"],
                        {**common, "uav_id": j, "vehicle_namespace": vehicle}],
            output="screen"))
    return actions


def generate_launch_description():
    return LaunchDescription([
        shutdown_on_sigterm(),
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
        DeclareLaunchArgument("layout", default_value="one_process",
                              description="one_process | per_vehicle"),
        DeclareLaunchArgument("config_file", default_value="",
                              description="the policy's config.yaml: its env keys win"),
        DeclareLaunchArgument("emulate", default_value="false",
                              description="start emulated vehicles and enable the bridges"),
        DeclareLaunchArgument("domain_id", default_value="",
                              description="ROS_DOMAIN_ID ('' = inherit)"),
        OpaqueFunction(function=_bridges),
    ])
