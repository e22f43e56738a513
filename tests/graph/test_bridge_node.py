"""The bridge and the vehicle emulator as a ROS user runs them, for each standard-message stack.

An emulated vehicle (MAVROS, ArduPilot DDS or Aerostack2 topics, frames and QoS) and one bridge
node in their own processes; the test plays the policy and the operator: it publishes actions,
calls the enable service and watches the bridge's status and the measured state.
"""
import math
import sys

import pytest

from ros_testing import REPO, ros_node, started_process, wait_until

LIB = REPO / "ros2_ws" / "install" / "feddpr_bridge" / "lib" / "feddpr_bridge"
DISCOVERY_S = 30.0
ORIGIN_X, ORIGIN_Y, AREA_M, MARGIN_M = 250.0, 150.0, 300.0, 10.0


@pytest.mark.parametrize("stack", ["mavros", "ardupilot", "as2"])
def test_bridge_flies_an_emulated_vehicle_and_stops_it_at_the_fence(stack, tmp_path):
    from feddpr_msgs.msg import BridgeStatus, UavAction
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from std_srvs.srv import SetBool

    vehicle_ns = "/uav1"
    emulator = [sys.executable, str(LIB / "emulator_node"), "--ros-args", "-p",
                f"stack:={stack}", "-p", f"vehicle_namespaces:=['{vehicle_ns}']"]
    bridge = [sys.executable, str(LIB / "bridge_node"), "--ros-args",
              "-r", "__ns:=/feddpr/uav_1", "-p", "uav_id:=1", "-p", f"stack:={stack}",
              "-p", f"vehicle_namespace:={vehicle_ns}",
              "-p", f"origin_in_area_m:=[{ORIGIN_X}, {ORIGIN_Y}]"]
    with started_process(emulator, tmp_path / "emulator.log"), \
            started_process(bridge, tmp_path / "bridge.log"), \
            ros_node("bridge_test_operator") as node:
        status, measured = [], []
        node.create_subscription(BridgeStatus, "/feddpr/uav_1/bridge_status", status.append,
                                 10)
        node.create_subscription(Odometry, "/feddpr/uav_1/measured_odom", measured.append,
                                 qos_profile_sensor_data)
        actions = node.create_publisher(UavAction, "/feddpr/uav_1/action", 10)
        enable = node.create_client(SetBool, "/feddpr/uav_1/bridge/enable")

        def send(acceleration):
            msg = UavAction()
            msg.uav_id, msg.acceleration = 1, [float(a) for a in acceleration]
            actions.publish(msg)

        wait_until(lambda: measured and status, DISCOVERY_S, node.spin_once,
                   "the vehicle's state through the bridge")
        # Disabled by default: an action moves nothing, and the status says why.
        send((1.0, 0.0))
        count = len(status)
        wait_until(lambda: len(status) > count + 1, 5.0, node.spin_once, "two statuses")
        assert status[-1].mode == "disabled" and not status[-1].enabled
        start_x = measured[-1].pose.pose.position.x
        assert start_x == pytest.approx(ORIGIN_X, abs=1.0)     # the local origin, in the area

        wait_until(enable.service_is_ready, DISCOVERY_S, node.spin_once, "the enable service")
        future = enable.call_async(SetBool.Request(data=True))
        wait_until(future.done, 10.0, node.spin_once, "the enable reply")
        assert future.result().success

        # Full acceleration east, one action per second as the sim's steps give them: the
        # vehicle flies, then the geofence stops it before the area's edge less the margin.
        # The flight ends once the fence has stopped it for a whole second (at most 14 s).
        xs = []
        for _ in range(14):
            send((1.0, 0.0))
            count = len(measured)
            wait_until(lambda: len(measured) > count + 20, 5.0, node.spin_once,
                       "a second of odometry")
            second = [m.pose.pose.position.x for m in measured[count:]]
            xs += second
            if "geofence" in status[-1].reasons and max(second) - min(second) < 0.5:
                break
        assert max(xs) > start_x + 20.0                        # it flew
        assert max(xs) <= AREA_M - MARGIN_M + 1.0               # and stopped at the fence
        assert "geofence" in status[-1].reasons and status[-1].interventions > 0

        # A non-finite action is refused; the bridge says so.
        send((math.nan, 0.0))
        refused = status[-1].refused
        wait_until(lambda: status[-1].refused > refused, 5.0, node.spin_once,
                   "the refusal in the status")

        # No more actions: after one step plus the deadline the bridge holds a hover.
        wait_until(lambda: status[-1].mode == "hold", 5.0, node.spin_once, "a hold")
        assert "stale_action" in status[-1].reasons
        assert abs(status[-1].velocity_setpoint.x) < 1e-9


def test_px4_bridge_sends_velocity_setpoints_and_the_offboard_heartbeat(tmp_path):
    """stack:=px4 against a PX4 stand-in: VehicleOdometry in, setpoints and heartbeat out.

    Needs px4_msgs (github.com/PX4/px4_msgs built in the workspace); it is not on PyPI, so
    here the conversions and the heartbeat are tested without it (tests/bridge).
    """
    messages = pytest.importorskip(
        "px4_msgs.msg", reason="px4_msgs is not installed (not on PyPI): the PX4 adapter's "
        "conversions and heartbeat are unit-tested in tests/bridge without it")
    from feddpr_bridge.bridge_node import PX4_QOS
    from feddpr_msgs.msg import UavAction

    bridge = [sys.executable, str(LIB / "bridge_node"), "--ros-args", "-r",
              "__ns:=/feddpr/uav_1", "-p", "uav_id:=1", "-p", "stack:=px4",
              "-p", "vehicle_namespace:=/px4_1", "-p", "enable_on_start:=true"]
    with started_process(bridge, tmp_path / "bridge.log"), ros_node("px4_stand_in") as node:
        setpoints, heartbeats = [], []
        node.create_subscription(messages.TrajectorySetpoint, "/px4_1/fmu/in/trajectory_setpoint",
                                 setpoints.append, PX4_QOS)
        node.create_subscription(messages.OffboardControlMode,
                                 "/px4_1/fmu/in/offboard_control_mode", heartbeats.append,
                                 PX4_QOS)
        odometry = node.create_publisher(messages.VehicleOdometry,
                                         "/px4_1/fmu/out/vehicle_odometry", PX4_QOS)
        actions = node.create_publisher(UavAction, "/feddpr/uav_1/action", 10)

        def publish_state():
            msg = messages.VehicleOdometry()
            msg.pose_frame, msg.velocity_frame = 1, 1            # NED
            msg.position, msg.velocity = [0.0, 0.0, -100.0], [0.0, 0.0, 0.0]
            msg.q = [1.0, 0.0, 0.0, 0.0]
            odometry.publish(msg)
            action = UavAction()
            action.uav_id, action.acceleration = 1, [1.0, 0.0]  # east
            actions.publish(action)

        wait_until(lambda: setpoints and heartbeats, DISCOVERY_S,
                   lambda: (publish_state(), node.spin_once()), "PX4 setpoints and heartbeat")
        velocity = list(setpoints[-1].velocity)
        assert velocity[1] > 0 and abs(velocity[0]) < 1e-6      # east in NED is +y
        assert all(math.isnan(v) for v in setpoints[-1].position)
        assert heartbeats[-1].velocity and not heartbeats[-1].position
