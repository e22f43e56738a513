"""PX4 offboard control over uXRCE-DDS, without px4_msgs: names, fields and the heartbeat.

PX4 takes ``TrajectorySetpoint`` (NED, NaN = not controlled) only while it receives
``OffboardControlMode`` at 2 Hz or more, and flies offboard only after the pilot or a
ground station switched it into that mode and armed it; the bridge does neither. PX4's
timestamps are microseconds. Instance 0 lives under ``/fmu/``, instance i > 0 under
``/px4_<i>/fmu/``; PX4 v1.16 and newer may suffix message topics with ``_v<N>``.
The node fills the real px4_msgs messages from these plain dicts, field by field.
"""

from __future__ import annotations

import math

NAN = float("nan")
HEARTBEAT_MIN_HZ = 2.0
# VehicleOdometry frame enums (px4_msgs/msg/VehicleOdometry.msg)
POSE_FRAME_NED, POSE_FRAME_FRD = 1, 2
VELOCITY_FRAME_NED, VELOCITY_FRAME_FRD, VELOCITY_FRAME_BODY_FRD = 1, 2, 3


def namespace(instance: int) -> str:
    """Return the namespace PX4's uXRCE-DDS client uses for vehicle ``instance``."""
    if instance < 0:
        raise ValueError(f"a PX4 instance is >= 0, got {instance}")
    return "" if instance == 0 else f"px4_{instance}"


def topic(instance: int, name: str, version_suffix: str = "") -> str:
    """Return the full topic name: instance 1's fmu/in/x is /px4_1/fmu/in/x."""
    ns = namespace(instance)
    return f"/{ns}/{name}{version_suffix}" if ns else f"/{name}{version_suffix}"


def timestamp_us(now_ns: int) -> int:
    """PX4 timestamps are microseconds."""
    return int(now_ns) // 1000


def odometry_to_ned(position, velocity, velocity_frame: int, q_wxyz) -> tuple:
    """Position and velocity in NED from a VehicleOdometry's fields.

    ``q_wxyz`` rotates FRD body into NED (PX4's order: w, x, y, z); body velocities are
    rotated with it. An FRD pose frame (no heading reference) cannot be placed in a task
    area and is refused.
    """
    if velocity_frame == VELOCITY_FRAME_BODY_FRD:
        from .stacks import rotate_by_quaternion
        w, x, y, z = q_wxyz
        velocity = rotate_by_quaternion(tuple(velocity), (x, y, z, w))
    elif velocity_frame not in (VELOCITY_FRAME_NED, VELOCITY_FRAME_FRD):
        raise ValueError(f"unknown VehicleOdometry velocity_frame {velocity_frame}")
    return tuple(float(v) for v in position), tuple(float(v) for v in velocity)


def trajectory_setpoint(velocity_ned, now_ns: int) -> dict:
    """Return a velocity-only TrajectorySetpoint: position, acceleration, jerk, yaw unset."""
    if not all(math.isfinite(v) for v in velocity_ned):
        raise ValueError(f"a velocity setpoint must be finite, got {velocity_ned!r}")
    return {"timestamp": timestamp_us(now_ns), "position": [NAN, NAN, NAN],
            "velocity": [float(v) for v in velocity_ned], "acceleration": [NAN, NAN, NAN],
            "jerk": [NAN, NAN, NAN], "yaw": NAN, "yawspeed": NAN}


def offboard_control_mode(now_ns: int) -> dict:
    """Return the heartbeat that keeps PX4 in offboard mode, for velocity control."""
    return {"timestamp": timestamp_us(now_ns), "position": False, "velocity": True,
            "acceleration": False, "attitude": False, "body_rate": False,
            "thrust_and_torque": False, "direct_actuator": False}


class Heartbeat:
    """When to send OffboardControlMode: at ``rate_hz`` while enabled, never otherwise."""

    def __init__(self, rate_hz: float = 10.0):
        if not rate_hz >= HEARTBEAT_MIN_HZ:
            raise ValueError(f"PX4 drops offboard below {HEARTBEAT_MIN_HZ} Hz; got {rate_hz}")
        self.period_s = 1.0 / rate_hz
        self.last_s: float | None = None

    def due(self, now_s: float, enabled: bool) -> bool:
        """Return True when a heartbeat should go out at ``now_s``."""
        if not enabled:
            self.last_s = None
            return False
        if self.last_s is None or now_s - self.last_s >= self.period_s - 1e-9:
            self.last_s = now_s
            return True
        return False
