"""Frames: a vehicle's local frame (ENU or NED) against the sim's task-area frame.

The sim flies UAV j in its own L x L task area, x east and y north (REP 103), origin at the
area's south-west corner. A vehicle reports its position in its autopilot's local frame:
ENU from its home (MAVROS, ArduPilot, Aerostack2) or NED from its home (PX4). The bridge
places the vehicle's local origin at ``origin_in_area_m`` of the task area and holds the
configured altitude; it does not fly the vertical axis of the policy, which has none.
"""

from __future__ import annotations

import math
from typing import NamedTuple

FRAMES = ("enu", "ned")


def enu_to_ned(x: float, y: float, z: float) -> tuple[float, float, float]:
    """ENU (east, north, up) to NED (north, east, down): swap x and y, negate z."""
    return y, x, -z


ned_to_enu = enu_to_ned      # the same swap and negation is its own inverse


class AreaState(NamedTuple):
    """A vehicle's state in its task area: ENU, SI units, origin at the area's SW corner."""

    x_m: float
    y_m: float
    altitude_m: float           # up, relative to the vehicle's local origin
    vx_mps: float
    vy_mps: float
    vz_mps: float


class AreaFrame:
    """Converts between one vehicle's local frame and its task-area frame."""

    def __init__(self, frame: str, origin_in_area_m: tuple[float, float]):
        if frame not in FRAMES:
            raise ValueError(f"frame {frame!r} is not one of {list(FRAMES)}")
        ox, oy = (float(v) for v in origin_in_area_m)
        if not (math.isfinite(ox) and math.isfinite(oy)):
            raise ValueError(f"origin_in_area_m must be finite, got {origin_in_area_m!r}")
        self.frame = frame
        self.origin = (ox, oy)

    def _to_enu(self, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return ned_to_enu(*v) if self.frame == "ned" else tuple(float(c) for c in v)

    def _from_enu(self, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return enu_to_ned(*v) if self.frame == "ned" else tuple(float(c) for c in v)

    def to_area(self, position_local: tuple[float, float, float],
                velocity_local: tuple[float, float, float]) -> AreaState:
        """Return the local frame's position [m] and velocity [m/s] as the task area's state."""
        px, py, pz = self._to_enu(position_local)
        vx, vy, vz = self._to_enu(velocity_local)
        return AreaState(px + self.origin[0], py + self.origin[1], pz, vx, vy, vz)

    def to_local_position(self, x_m: float, y_m: float, altitude_m: float) -> tuple:
        """Return a task-area point [m] (altitude up) in the vehicle's local frame."""
        return self._from_enu((x_m - self.origin[0], y_m - self.origin[1], altitude_m))

    def to_local_velocity(self, vx_mps: float, vy_mps: float, vz_mps: float) -> tuple:
        """Return a task-area velocity [m/s] (ENU) in the vehicle's local frame."""
        return self._from_enu((vx_mps, vy_mps, vz_mps))


def altitude_hold_velocity(altitude_m: float, target_altitude_m: float, gain_per_s: float,
                           max_climb_mps: float) -> float:
    """Vertical velocity [m/s, up] that brings the vehicle to the target altitude."""
    climb = gain_per_s * (target_altitude_m - altitude_m)
    return max(-max_climb_mps, min(max_climb_mps, climb))
