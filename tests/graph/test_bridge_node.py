"""The bridge and the vehicle emulator as a ROS user runs them, for each standard-message stack.

For each stack an emulated vehicle (MAVROS, ArduPilot DDS or Aerostack2 topics, frames and
QoS) and one bridge node in their own processes, the three stacks side by side; the test plays
the policy and the operator: it publishes actions, calls the enable services and watches the
bridges' statuses and the measured states.
"""
import math
import sys
from contextlib import ExitStack
from types import SimpleNamespace

import pytest

from ros_testing import REPO, ros_node, started_process, wait_until

LIB = REPO / "ros2_ws" / "install" / "feddpr_bridge" / "lib" / "feddpr_bridge"
DISCOVERY_S = 30.0
ORIGIN_X, ORIGIN_Y, AREA_M, MARGIN_M = 250.0, 150.0, 300.0, 10.0


STACKS = ("mavros", "ardupilot", "as2")


def test_bridges_fly_an_emulated_vehicle_of_each_stack_and_stop_it_at_the_fence(tmp_path):
    """UAV j flies a vehicle of STACKS[j - 1]: three emulators and three bridges at once."""
    from feddpr_msgs.msg import BridgeStatus, UavAction
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from std_srvs.srv import SetBool

    with ExitStack() as running:
        for j, stack in enumerate(STACKS, start=1):
            vehicle_ns = f"/uav{j}"
            running.enter_context(started_process(
                [sys.executable, str(LIB / "emulator_node"), "--ros-args",
                 "-r", f"__node:=vehicle_emulator_{stack}", "-p", f"stack:={stack}",
                 "-p", f"vehicle_namespaces:=['{vehicle_ns}']"], tmp_path / f"emulator_{j}.log"))
            running.enter_context(started_process(
                [sys.executable, str(LIB / "bridge_node"), "--ros-args",
                 "-r", f"__ns:=/feddpr/uav_{j}", "-p", f"uav_id:={j}", "-p", f"stack:={stack}",
                 "-p", f"vehicle_namespace:={vehicle_ns}",
                 "-p", f"origin_in_area_m:=[{ORIGIN_X}, {ORIGIN_Y}]"],
                tmp_path / f"bridge_{j}.log"))
        node = running.enter_context(ros_node("bridge_test_operator"))
        uavs = {}
        for j in range(1, len(STACKS) + 1):
            uav = uavs[j] = SimpleNamespace(status=[], measured=[], xs=[], stopped=False)
            node.create_subscription(BridgeStatus, f"/feddpr/uav_{j}/bridge_status",
                                     uav.status.append, 10)
            node.create_subscription(Odometry, f"/feddpr/uav_{j}/measured_odom",
                                     uav.measured.append, qos_profile_sensor_data)
            uav.actions = node.create_publisher(UavAction, f"/feddpr/uav_{j}/action", 10)
            uav.enable = node.create_client(SetBool, f"/feddpr/uav_{j}/bridge/enable")

        def send(acceleration):
            for j, uav in uavs.items():
                msg = UavAction()
                msg.uav_id, msg.acceleration = j, [float(a) for a in acceleration]
                uav.actions.publish(msg)

        def every(predicate):
            return lambda: all(predicate(uav) for uav in uavs.values())

        wait_until(every(lambda u: u.measured and u.status), DISCOVERY_S, node.spin_once,
                   "each vehicle's state through its bridge")
        # Disabled by default: an action moves nothing, and the status says why.
        send((1.0, 0.0))
        counts = {j: len(uav.status) for j, uav in uavs.items()}
        wait_until(lambda: all(len(u.status) > counts[j] + 1 for j, u in uavs.items()), 5.0,
                   node.spin_once, "two statuses from each bridge")
        for j, uav in uavs.items():
            assert uav.status[-1].mode == "disabled" and not uav.status[-1].enabled, STACKS[j - 1]
            uav.start_x = uav.measured[-1].pose.pose.position.x
            assert uav.start_x == pytest.approx(ORIGIN_X, abs=1.0), STACKS[j - 1]  # in the area

        wait_until(every(lambda u: u.enable.service_is_ready()), DISCOVERY_S, node.spin_once,
                   "the enable services")
        futures = [uav.enable.call_async(SetBool.Request(data=True)) for uav in uavs.values()]
        wait_until(lambda: all(f.done() for f in futures), 10.0, node.spin_once,
                   "the enable replies")
        assert all(f.result().success for f in futures)

        # Full acceleration east, one action per second as the sim's steps give them: each
        # vehicle flies, then the geofence stops it before the area's edge less the margin.
        # The flight ends once the fence has held every vehicle for a whole second (<= 14 s).
        for _ in range(14):
            send((1.0, 0.0))
            counts = {j: len(uav.measured) for j, uav in uavs.items()}
            wait_until(lambda: all(len(u.measured) > counts[j] + 20 for j, u in uavs.items()),
                       5.0, node.spin_once, "a second of odometry from each vehicle")
            for j, uav in uavs.items():
                second = [m.pose.pose.position.x for m in uav.measured[counts[j]:]]
                uav.xs += second
                uav.stopped = ("geofence" in uav.status[-1].reasons
                               and max(second) - min(second) < 0.5)
            if all(uav.stopped for uav in uavs.values()):
                break
        for j, uav in uavs.items():
            stack = STACKS[j - 1]
            assert max(uav.xs) > uav.start_x + 20.0, stack                # it flew
            assert max(uav.xs) <= AREA_M - MARGIN_M + 1.0, stack           # and stopped
            assert "geofence" in uav.status[-1].reasons and uav.status[-1].interventions > 0

        # A non-finite action is refused; each bridge says so.
        refused = {j: uav.status[-1].refused for j, uav in uavs.items()}
        send((math.nan, 0.0))
        wait_until(lambda: all(u.status[-1].refused > refused[j] for j, u in uavs.items()),
                   5.0, node.spin_once, "the refusals in the statuses")

        # No more actions: after one step plus the deadline each bridge holds a hover.
        wait_until(every(lambda u: u.status[-1].mode == "hold"), 5.0, node.spin_once,
                   "a hold")
        for uav in uavs.values():
            assert "stale_action" in uav.status[-1].reasons
            assert abs(uav.status[-1].velocity_setpoint.x) < 1e-9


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
