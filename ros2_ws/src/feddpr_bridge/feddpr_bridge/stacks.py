"""What each UAV stack publishes and takes: topics, message kinds, frames and QoS.

Topic names are relative, so a vehicle's namespace (``ros2 run ... --ros-args -r __ns:=/uav1``
or the bridge's ``vehicle_namespace`` parameter) places them; remapping changes any of them.
Sources: the stacks' documentation and sources (MAVROS ``local_position`` and
``setpoint_velocity`` plugins, ArduPilot's ``dds_xrce_profile``, Aerostack2's platform
interface, PX4's uXRCE-DDS topic list).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StackProfile:
    """One stack's interface as the bridge uses it."""

    name: str
    frame: str                 # "enu" or "ned": the stack's local frame
    state: str                 # "odometry" | "pose_twist" | "px4"
    state_topics: tuple[str, ...]
    command_topic: str
    command_frame_id: str      # frame_id stamped on TwistStamped setpoints
    odom_twist_in_child: bool  # nav_msgs/Odometry's twist in child_frame_id (the message's rule)
    summary: str


STACKS = {
    "mavros": StackProfile(
        "mavros", "enu", "pose_twist",
        ("local_position/pose", "local_position/velocity_local"),
        "setpoint_velocity/cmd_vel", "map", True,
        "MAVROS (PX4 or ArduPilot over MAVLink): ENU pose and velocity in, ENU cmd_vel out"),
    "ardupilot": StackProfile(
        "ardupilot", "enu", "pose_twist",
        ("ap/pose/filtered", "ap/twist/filtered"),
        "ap/cmd_vel", "map", True,
        "ArduPilot's native DDS: ENU from home, /ap/cmd_vel with frame_id map"),
    "as2": StackProfile(
        "as2", "enu", "odometry",
        ("self_localization/odom",),
        "motion_reference/twist", "earth", True,
        "Aerostack2: odometry in, motion_reference/twist (frame_id required) out"),
    "px4": StackProfile(
        "px4", "ned", "px4",
        ("fmu/out/vehicle_odometry",),
        "fmu/in/trajectory_setpoint", "", False,
        "PX4 over uXRCE-DDS: NED VehicleOdometry in, TrajectorySetpoint + offboard heartbeat out"),
}


def topic_name(namespace: str, name: str) -> str:
    """Return a stack topic under a vehicle's namespace ('' keeps it relative)."""
    return f"{namespace.rstrip('/')}/{name}" if namespace else name


def stack_profile(name: str) -> StackProfile:
    """Return the profile of a stack by name; a clear error for an unknown one."""
    try:
        return STACKS[name]
    except KeyError:
        raise ValueError(f"stack {name!r} is not one of {sorted(STACKS)}") from None


def rotate_by_quaternion(vector: tuple[float, float, float],
                         quaternion_xyzw: tuple[float, float, float, float]) -> tuple:
    """Rotate ``vector`` from a body frame into its parent frame (q = x, y, z, w)."""
    x, y, z, w = quaternion_xyzw
    norm = (x * x + y * y + z * z + w * w) ** 0.5
    if norm == 0:
        raise ValueError("a zero quaternion has no rotation")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    vx, vy, vz = vector
    # v' = v + 2 w (q x v) + 2 q x (q x v)
    cx, cy, cz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
    ccx, ccy, ccz = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return (vx + 2 * (w * cx + ccx), vy + 2 * (w * cy + ccy), vz + 2 * (w * cz + ccz))
