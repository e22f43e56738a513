r"""The bridge node: one vehicle's autopilot on one side, a feddpr policy on the other.

A thin adapter over ``BridgeCore``. It reads the vehicle's state from its stack's topics,
takes the policy's ``/feddpr/uav_<j>/action`` (a pilot) or its row of ``/feddpr/fleet_action``
(agents training online), and sends safe velocity setpoints at
``rate_hz``; it publishes the vehicle's state in its task area on
``/feddpr/uav_<j>/measured_odom`` (for the digital twin) and its own status on
``/feddpr/uav_<j>/bridge_status``. Setpoints go out only after ``~/enable`` (std_srvs/SetBool)
said true; the bridge never arms a vehicle nor switches its mode.

    ros2 run feddpr_bridge bridge_node --ros-args -r __ns:=/feddpr/uav_1 -p uav_id:=1 \\
        -p stack:=mavros -p vehicle_namespace:=/uav1/mavros
    ros2 service call /feddpr/uav_1/bridge/enable std_srvs/srv/SetBool "{data: true}"
"""

from __future__ import annotations

import time

from feddpr_msgs.msg import BridgeStatus, FleetAction, UavAction
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from std_srvs.srv import SetBool

from feddpr_core.config import ConfigError
from feddpr_sim.physics import hardware_profile
from feddpr_core.qos import COMMAND
from feddpr_core.ros_params import (NodeParameters, at_least, declare_experiment_parameters,
                                    one_of, run_node)

from .bridge import BridgeCore
from .frames import AreaFrame
from .safety import SafetyLimits
from .stacks import STACKS, rotate_by_quaternion, stack_profile, topic_name
from . import px4

# Autopilots take setpoints over a reliable link; a best-effort reader of their state
# matches both reliable and best-effort publishers. PX4's uXRCE-DDS wants its own profile.
SETPOINT_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                          reliability=ReliabilityPolicy.RELIABLE)
PX4_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.BEST_EFFORT,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _vec(v) -> tuple[float, float, float]:
    return float(v.x), float(v.y), float(v.z)


class BridgeNode(Node):
    def __init__(self, **kwargs):
        super().__init__("bridge", **kwargs)
        cfg = declare_experiment_parameters(self, ["env"]).env
        params = NodeParameters(self)
        self.uav_id = params.declare("uav_id", 1, "1-based feddpr UAV whose policy flies "
                                     "this vehicle", at_least(1))
        if self.uav_id > cfg.num_uavs:
            raise ConfigError(f"invalid parameter 'uav_id': {self.uav_id} > env.num_uavs "
                              f"{cfg.num_uavs}")
        self.stack = stack_profile(params.declare(
            "stack", "mavros", "the vehicle's UAV stack", one_of(sorted(STACKS)),
            constraint=" | ".join(sorted(STACKS))))
        vehicle_ns = params.declare("vehicle_namespace", "", "prefix of the stack's topics "
                                    "('' = relative to this node's namespace), e.g. /mavros")
        feddpr_ns = params.declare("feddpr_namespace", "/feddpr", "namespace of the feddpr "
                                   "graph (the sim's and agents')")
        origin = params.declare("origin_in_area_m", [cfg.map_size_m / 2] * 2,
                                "m, where the vehicle's local origin (its home) sits in its "
                                "task area: [east, north] from the area's SW corner")
        no_fly = params.declare("no_fly_zones", [0.0], "m, no-fly discs in the task area as "
                                "flat [x, y, radius, ...] ([0.0] = none)")
        altitude = params.declare("altitude_m", 100.0, "m, altitude above the vehicle's "
                                  "home held while the policy flies it", at_least(0.0))
        rate_hz = params.declare("rate_hz", 20.0, "Hz, least setpoint rate (each vehicle state "
                                 "is also answered at once)", at_least(2.0))
        deadline = params.declare("deadline_s", 0.5, "s, a state older than this (an action "
                                  "older than env.step_s plus this) brings a hover hold",
                                  at_least(0.0, strict=True))
        margin = params.declare("fence_margin_m", 10.0, "m, kept inside the task area's "
                                "edges", at_least(0.0))
        braking = params.declare("braking_mps2", 0.0, "m/s^2, deceleration the geofence "
                                 "assumes (0 = the UAV's a_j)", at_least(0.0))
        self.frame_id = params.declare("command_frame_id", self.stack.command_frame_id,
                                       "frame_id stamped on TwistStamped setpoints")
        self.answer_each_state = params.declare(
            "answer_each_state", True, "send a setpoint on each vehicle state (false: on the "
            "rate_hz timer only, the usual offboard loop)")
        enable = params.declare("enable_on_start", False, "send setpoints from the start "
                                "(emulated vehicles only; real ones are enabled by service)")
        zones = [float(v) for v in no_fly] if list(no_fly) != [0.0] else []
        if len(zones) % 3:
            raise ConfigError("invalid parameter 'no_fly_zones': a flat list of [x, y, "
                              f"radius] triples, got {len(zones)} values")
        a_j = hardware_profile(self.uav_id, cfg.heterogeneity_alpha).max_accel_mps2
        try:
            limits = SafetyLimits(
                area_size_m=cfg.map_size_m, braking_mps2=braking or a_j,
                max_speed_mps=cfg.max_speed_mps, fence_margin_m=margin,
                reaction_s=deadline,
                no_fly=tuple(tuple(zones[k:k + 3]) for k in range(0, len(zones), 3)))
            self.core = BridgeCore(AreaFrame(self.stack.frame, tuple(origin)), limits, a_j,
                                   cfg.step_s, altitude, deadline_s=deadline)
        except ValueError as exc:
            raise ConfigError(f"bridge: {exc}") from exc
        if enable:
            self.core.set_enabled(True)

        uav = f"{feddpr_ns.rstrip('/')}/uav_{self.uav_id}"
        self.create_subscription(UavAction, f"{uav}/action", self.on_action, COMMAND)
        # agents training online answer the whole fleet in one message (the lockstep channel)
        self.fleet_row: dict[tuple, int | None] = {}    # uav_ids of a message -> our row
        self.create_subscription(FleetAction, f"{feddpr_ns.rstrip('/')}/fleet_action",
                                 self.on_fleet_action, COMMAND)
        self.measured_pub = self.create_publisher(Odometry, f"{uav}/measured_odom",
                                                  qos_profile_sensor_data)
        self.status_pub = self.create_publisher(BridgeStatus, f"{uav}/bridge_status", 10)
        self.create_service(SetBool, "~/enable", self.on_enable)
        self._subscribe_state(vehicle_ns)
        self._setpoint_out = self._make_setpoint_out(vehicle_ns)
        self.last_setpoint, self.last_reasons = (0.0, 0.0, 0.0), ()
        # A setpoint answers each state at once (the latency that counts); the timer sends the
        # holds when states stop, and keeps the rate up for a slow odometry stream.
        self.period_s, self.last_sent = 1.0 / rate_hz, -1.0
        self.create_timer(self.period_s / 2 if self.answer_each_state else self.period_s,
                          self.on_timer if self.answer_each_state else self.send_setpoint)
        self.create_timer(1.0, self.publish_status)
        self.get_logger().info(
            f"UAV {self.uav_id} on {self.stack.name} ({self.stack.summary}); setpoints "
            f"{'enabled' if enable else 'disabled until ~/enable is called'}")

    # --- vehicle state in ---------------------------------------------------------------
    def _subscribe_state(self, ns: str) -> None:
        topics = [topic_name(ns, t) for t in self.stack.state_topics]
        qos = qos_profile_sensor_data
        if self.stack.state == "odometry":
            self.create_subscription(Odometry, topics[0], self.on_odometry, qos)
        elif self.stack.state == "pose_twist":
            self.latest_velocity = None
            self.create_subscription(PoseStamped, topics[0], self.on_pose, qos)
            self.create_subscription(TwistStamped, topics[1], self.on_twist, qos)
        else:
            messages = _px4_messages()
            self.create_subscription(messages.VehicleOdometry, topics[0], self.on_px4_odometry,
                                     PX4_QOS)

    def on_odometry(self, msg: Odometry) -> None:
        velocity = _vec(msg.twist.twist.linear)
        if self.stack.odom_twist_in_child:      # nav_msgs/Odometry: twist in child_frame_id
            q = msg.pose.pose.orientation
            velocity = rotate_by_quaternion(velocity, (q.x, q.y, q.z, q.w))
        self.take_state(_vec(msg.pose.pose.position), velocity)

    def on_twist(self, msg: TwistStamped) -> None:
        self.latest_velocity = _vec(msg.twist.linear)

    def on_pose(self, msg: PoseStamped) -> None:
        if self.latest_velocity is not None:
            self.take_state(_vec(msg.pose.position), self.latest_velocity)

    def on_px4_odometry(self, msg) -> None:
        try:
            position, velocity = px4.odometry_to_ned(msg.position, msg.velocity,
                                                     msg.velocity_frame, msg.q)
        except ValueError:
            self.core.counts["unknown_frame"] += 1
            return
        self.take_state(position, velocity)

    def take_state(self, position, velocity) -> None:
        state = self.core.on_state(time.monotonic(), position, velocity)
        if state is None:
            return
        if self.answer_each_state:
            self.send_setpoint()
        odom = Odometry()
        odom.header.stamp = self.get_clock().now().to_msg()
        odom.header.frame_id = f"uav_{self.uav_id}/area"
        odom.pose.pose.position.x, odom.pose.pose.position.y = state.x_m, state.y_m
        odom.pose.pose.position.z = state.altitude_m
        odom.pose.pose.orientation.w = 1.0
        odom.twist.twist.linear.x, odom.twist.twist.linear.y = state.vx_mps, state.vy_mps
        odom.twist.twist.linear.z = state.vz_mps
        self.measured_pub.publish(odom)

    # --- policy and operator in ---------------------------------------------------------
    def on_action(self, msg: UavAction) -> None:
        if msg.uav_id != self.uav_id:
            return
        self.core.on_action(time.monotonic(), tuple(msg.acceleration))

    def on_fleet_action(self, msg: FleetAction) -> None:
        ids = tuple(msg.uav_ids)
        if ids not in self.fleet_row:
            self.fleet_row[ids] = ids.index(self.uav_id) if self.uav_id in ids else None
        row = self.fleet_row[ids]
        if row is not None and len(msg.acceleration) >= 2 * len(ids):
            self.core.on_action(time.monotonic(), tuple(msg.acceleration[2 * row:2 * row + 2]))

    def on_enable(self, request, response):
        response.message = self.core.set_enabled(request.data)
        response.success = True
        self.get_logger().info(response.message)
        return response

    # --- setpoints out ------------------------------------------------------------------
    def _make_setpoint_out(self, ns: str):
        if self.stack.name != "px4":
            pub = self.create_publisher(TwistStamped, topic_name(ns, self.stack.command_topic),
                                        SETPOINT_QOS)

            def send(velocity_local, now_s):
                msg = TwistStamped()
                msg.header.stamp = self.get_clock().now().to_msg()
                msg.header.frame_id = self.frame_id
                msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = velocity_local
                pub.publish(msg)
            return send

        messages = _px4_messages()
        setpoint_pub = self.create_publisher(messages.TrajectorySetpoint,
                                             topic_name(ns, self.stack.command_topic), PX4_QOS)
        mode_pub = self.create_publisher(messages.OffboardControlMode,
                                         topic_name(ns, "fmu/in/offboard_control_mode"), PX4_QOS)
        heartbeat = px4.Heartbeat(rate_hz=10.0)

        def send_px4(velocity_local, now_s):
            now_ns = self.get_clock().now().nanoseconds
            if heartbeat.due(now_s, enabled=True):
                mode_pub.publish(_fill(messages.OffboardControlMode(),
                                       px4.offboard_control_mode(now_ns)))
            setpoint_pub.publish(_fill(messages.TrajectorySetpoint(),
                                       px4.trajectory_setpoint(velocity_local, now_ns)))
        return send_px4

    def on_timer(self) -> None:
        if time.monotonic() - self.last_sent >= self.period_s:
            self.send_setpoint()

    def send_setpoint(self) -> None:
        now = time.monotonic()
        setpoint = self.core.tick(now)
        if setpoint is None:
            return
        self.last_sent = now
        self.last_setpoint, self.last_reasons = setpoint.velocity_area, setpoint.reasons
        self._setpoint_out(setpoint.velocity_local, now)

    def publish_status(self) -> None:
        core, now = self.core, time.monotonic()
        msg = BridgeStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = f"uav_{self.uav_id}/area"
        msg.uav_id, msg.stack, msg.enabled = self.uav_id, self.stack.name, core.enabled
        held = core.hold_reason(now)
        msg.mode = "disabled" if not core.enabled else ("hold" if held else "policy")
        msg.reasons = list(self.last_reasons) if core.enabled else []
        msg.state_age = now - core.state_time if core.state_time is not None else -1.0
        msg.action_age = now - core.action_time if core.action_time is not None else -1.0
        if core.state is not None:
            msg.position.x, msg.position.y = core.state.x_m, core.state.y_m
            msg.position.z = core.state.altitude_m
        msg.velocity_setpoint.x, msg.velocity_setpoint.y, msg.velocity_setpoint.z = \
            self.last_setpoint
        msg.interventions = sum(core.counts[r] for r in ("geofence", "no_fly", "speed_cap",
                                                         "stale_state", "stale_action"))
        msg.refused = sum(core.counts[r] for r in ("non_finite_state", "non_finite_action",
                                                   "unknown_frame"))
        self.status_pub.publish(msg)


def _px4_messages():
    """px4_msgs.msg, or a clear error where it is not installed."""
    try:
        import px4_msgs.msg as messages
    except ImportError:
        raise ConfigError("stack px4 needs px4_msgs: build github.com/PX4/px4_msgs (the "
                          "branch of your PX4 release) in your workspace and source it"
                          ) from None
    return messages


def _fill(msg, fields: dict):
    for name, value in fields.items():
        if hasattr(msg, name):        # fields of newer or older px4_msgs are skipped
            setattr(msg, name, value)
    return msg


def main(args=None) -> int:
    return run_node(BridgeNode, "bridge_node", args)


def main_fleet(args=None) -> int:
    """``bridges --count N [--vehicle-namespace /uav{j}] [--namespace feddpr] [--ros-args ...]``.

    The bridges of N vehicles in one process on one executor (a ground station flying a
    fleet): bridge j flies vehicle j's topics under the pattern with {j} replaced and lives at
    <namespace>/uav_j/bridge; --ros-args parameters apply to every bridge.
    """
    import sys

    from rclpy.parameter import Parameter

    argv = list(sys.argv[1:] if args is None else args)
    options = {"--count": "", "--vehicle-namespace": "/uav{j}", "--namespace": "feddpr"}
    for name in options:
        if name in argv:
            i = argv.index(name)
            options[name] = argv[i + 1] if i + 1 < len(argv) else ""
            del argv[i:i + 2]
    if not options["--count"].isdigit() or int(options["--count"]) < 1:
        print("[bridges] usage: bridges --count N [--vehicle-namespace /uav{j}] "
              "[--namespace feddpr] [--ros-args ...]", file=sys.stderr)
        return 2
    namespace = options["--namespace"].strip("/") or "feddpr"

    def bridge(j: int) -> BridgeNode:
        vehicle = options["--vehicle-namespace"].replace("{j}", str(j))
        return BridgeNode(namespace=f"{namespace}/uav_{j}", parameter_overrides=[
            Parameter("uav_id", value=j), Parameter("feddpr_namespace", value=f"/{namespace}"),
            Parameter("vehicle_namespace", value=vehicle)])

    def bridges():
        return [bridge(j) for j in range(1, int(options["--count"]) + 1)]
    return run_node(bridges, "bridges", ["bridges", *argv])


if __name__ == "__main__":
    raise SystemExit(main())
