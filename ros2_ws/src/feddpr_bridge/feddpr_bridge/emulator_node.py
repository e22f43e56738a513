r"""Emulated vehicles: an autopilot in offboard velocity mode per namespace, for tests and demos.

Each vehicle publishes its odometry at ``odom_rate_hz`` on its stack's state topics, in the
stack's frame and with sensor-data QoS, and follows the TwistStamped setpoints on its stack's
command topic (``VehicleEmulator``: lag, acceleration limit, noise, dropouts, a failsafe
hover when setpoints stop). Standard-message stacks only: px4_msgs is not on PyPI.

    ros2 run feddpr_bridge emulator_node --ros-args -p stack:=mavros \\
        -p vehicle_namespaces:="['/uav1/mavros', '/uav2/mavros']"
"""

from __future__ import annotations

import time

from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data

from feddpr_core.config import ConfigError
from feddpr_sim.physics import hardware_profile
from feddpr_core.ros_params import NodeParameters, at_least, one_of, run_node, within

from .emulator import VehicleEmulator
from .stacks import stack_profile, topic_name


class EmulatedVehicle:
    """One vehicle's topics around its ``VehicleEmulator``."""

    def __init__(self, node: Node, profile, namespace: str, emulator: VehicleEmulator):
        self.node, self.profile, self.emulator = node, profile, emulator
        topics = [topic_name(namespace, t) for t in profile.state_topics]
        qos = qos_profile_sensor_data
        if profile.state == "odometry":
            self.odom_pub = node.create_publisher(Odometry, topics[0], qos)
        else:
            self.pose_pub = node.create_publisher(PoseStamped, topics[0], qos)
            self.twist_pub = node.create_publisher(TwistStamped, topics[1], qos)
        node.create_subscription(TwistStamped, topic_name(namespace, profile.command_topic),
                                 self.on_setpoint, 10)
        self.namespace = namespace

    def on_setpoint(self, msg: TwistStamped) -> None:
        v = msg.twist.linear
        self.emulator.command(time.monotonic(), (v.x, v.y, v.z))

    def publish(self, stamp) -> None:
        sample = self.emulator.measure()
        if sample is None:                 # a dropout: this sample never reaches the bridge
            return
        frame = f"{self.namespace.strip('/') or 'vehicle'}/map"
        if self.profile.state == "odometry":
            msg = Odometry()
            msg.header.stamp, msg.header.frame_id = stamp, frame
            msg.child_frame_id = f"{self.namespace.strip('/') or 'vehicle'}/base_link"
            p, v = msg.pose.pose.position, msg.twist.twist.linear
            p.x, p.y, p.z = sample.position
            msg.pose.pose.orientation.w = 1.0     # yaw 0: body axes = local axes
            v.x, v.y, v.z = sample.velocity
            self.odom_pub.publish(msg)
            return
        pose, twist = PoseStamped(), TwistStamped()
        pose.header.stamp = twist.header.stamp = stamp
        pose.header.frame_id = twist.header.frame_id = frame
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = sample.position
        pose.pose.orientation.w = 1.0
        twist.twist.linear.x, twist.twist.linear.y, twist.twist.linear.z = sample.velocity
        self.twist_pub.publish(twist)
        self.pose_pub.publish(pose)


class EmulatorNode(Node):
    def __init__(self):
        super().__init__("vehicle_emulator")
        params = NodeParameters(self)
        stack = params.declare("stack", "mavros", "the stack whose topics are emulated",
                               one_of(["mavros", "ardupilot", "as2"]),
                               constraint="mavros | ardupilot | as2 (px4_msgs is not on PyPI)")
        namespaces = params.declare("vehicle_namespaces", ["/uav1"], "one vehicle per "
                                    "namespace; its stack topics go under it")
        rate_hz = params.declare("odom_rate_hz", 40.0, "Hz, odometry rate",
                                 within(1.0, 200.0, " Hz"))
        lag = params.declare("lag_s", 0.4, "s, velocity tracking time constant",
                             at_least(0.0, strict=True))
        altitude = params.declare("altitude_m", 100.0, "m, altitude at start (the vehicles "
                                  "are airborne, as after a take-off)", at_least(0.0))
        alpha = params.declare("heterogeneity_alpha", 0.03, "the fleet's alpha: vehicle k "
                               "gets UAV k's maximum acceleration (eq. 3)", at_least(0.0))
        dropout = params.declare("dropout", 0.0, "probability that an odometry sample is lost",
                                 within(0.0, 0.99))
        noise = params.declare("position_noise_m", 0.05, "m, odometry position noise (1 sigma)",
                               at_least(0.0))
        seed = params.declare("seed", 0, "seed of noise and dropouts", at_least(0))
        if not namespaces or len(set(namespaces)) != len(namespaces):
            raise ConfigError("invalid parameter 'vehicle_namespaces': give distinct "
                              f"namespaces, got {list(namespaces)}")
        profile = stack_profile(stack)
        self.vehicles = [
            EmulatedVehicle(self, profile, ns, VehicleEmulator(
                frame=profile.frame, start_enu=(0.0, 0.0, altitude), lag_s=lag,
                max_acceleration_mps2=hardware_profile(k + 1, alpha).max_accel_mps2,
                position_noise_m=noise, velocity_noise_mps=noise, dropout=dropout,
                seed=seed * 1000 + k))
            for k, ns in enumerate(namespaces)]
        self.dt = 1.0 / rate_hz
        self.create_timer(self.dt, self.on_tick)
        self.get_logger().info(f"emulating {len(self.vehicles)} {stack} vehicles at "
                               f"{rate_hz:g} Hz: {', '.join(namespaces)}")

    def on_tick(self) -> None:
        now, stamp = time.monotonic(), self.get_clock().now().to_msg()
        for vehicle in self.vehicles:
            vehicle.emulator.advance(now, self.dt)
            vehicle.publish(stamp)


def main(args=None) -> int:
    return run_node(EmulatorNode, "emulator_node", args)


if __name__ == "__main__":
    raise SystemExit(main())
