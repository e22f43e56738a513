"""The digital twin's bookkeeping: the latest measured state of each vehicle (ROS-free).

In the sim node's ``twin`` mode, real (or emulated) vehicles fly and their bridges report
where they are (``uav_<j>/measured_odom``, task-area frame). ``MeasuredFleet`` keeps the
latest report per UAV and says, at each step, what the world should take: the measured
position and velocity of each vehicle heard from within ``deadline_s``, and, for one that
went silent, its last position in the world with zero velocity (it counts as inactive).
"""

from __future__ import annotations

import math

import numpy as np


class MeasuredFleet:
    """Latest measured state per UAV row, with the time it arrived (a monotonic clock)."""

    def __init__(self, num_uavs: int, deadline_s: float):
        if not (math.isfinite(deadline_s) and deadline_s > 0):
            raise ValueError(f"deadline_s must be > 0, got {deadline_s!r}")
        self.deadline_s = float(deadline_s)
        self.position = np.zeros((num_uavs, 2))
        self.velocity = np.zeros((num_uavs, 2))
        self.arrived = np.full(num_uavs, -math.inf)
        self.refused = 0

    def update(self, row: int, now_s: float, x_m: float, y_m: float, vx_mps: float,
               vy_mps: float) -> bool:
        """Take one report; a non-finite one is refused (False)."""
        values = (x_m, y_m, vx_mps, vy_mps)
        if not all(math.isfinite(v) for v in values):
            self.refused += 1
            return False
        self.position[row] = (x_m, y_m)
        self.velocity[row] = (vx_mps, vy_mps)
        self.arrived[row] = now_s
        return True

    def fresh(self, now_s: float) -> np.ndarray:
        """Return (J,) bool: the vehicles heard from within the deadline."""
        return now_s - self.arrived <= self.deadline_s

    def for_step(self, world_position: np.ndarray, now_s: float):
        """Return (position, velocity, fresh) for ``FleetWorld.step_measured``."""
        fresh = self.fresh(now_s)
        position = np.where(fresh[:, None], self.position, world_position)
        velocity = np.where(fresh[:, None], self.velocity, 0.0)
        return position, velocity, fresh
