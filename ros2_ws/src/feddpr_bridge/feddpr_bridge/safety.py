"""The safety layer between a policy and a vehicle: geofence, no-fly discs, speed cap.

Every velocity setpoint the bridge sends passes ``SafetyLimits.filter``. The geofence is
predictive: a velocity towards a boundary is capped at the speed from which the vehicle can
still stop before it, given its braking deceleration and a reaction time (the autopilot's
tracking lag plus the setpoint period),

    v_max(d) = a (sqrt(t_r^2 + 2 d / a) - t_r),   so that  v t_r + v^2 / (2 a) = d,

where d is the distance left to the boundary (the task area shrunk by a margin, or a no-fly
disc grown by one). At the boundary, and beyond it, only motion away is let through.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

# Passes over the constraints: capping one disc's approach can reopen another's.
_PASSES = 4
_TOLERANCE_MPS = 1e-6


class Filtered(NamedTuple):
    """A filtered horizontal velocity [m/s, task-area ENU] and the rules that changed it."""

    vx_mps: float
    vy_mps: float
    reasons: tuple[str, ...]      # subset of ("geofence", "no_fly", "speed_cap")


@dataclass(frozen=True)
class SafetyLimits:
    """Limits of one vehicle, in its task-area frame (ENU, metres, seconds)."""

    area_size_m: float
    braking_mps2: float                  # deceleration assumed for stopping (≤ the vehicle's)
    max_speed_mps: float = 20.0          # cap on the horizontal speed
    fence_margin_m: float = 10.0         # kept inside the task area's edges
    reaction_s: float = 0.5              # tracking lag + setpoint period
    no_fly: tuple[tuple[float, float, float], ...] = field(default=())   # (x, y, radius) [m]
    no_fly_margin_m: float = 2.0

    def __post_init__(self):
        for name in ("area_size_m", "braking_mps2", "max_speed_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        for name in ("fence_margin_m", "reaction_s", "no_fly_margin_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if 2 * self.fence_margin_m >= self.area_size_m:
            raise ValueError(f"fence_margin_m {self.fence_margin_m} leaves no area inside a "
                             f"{self.area_size_m} m task area")
        for zone in self.no_fly:
            if len(zone) != 3 or not all(math.isfinite(v) for v in zone) or zone[2] <= 0:
                raise ValueError(f"a no-fly zone is (x, y, radius > 0) in metres, got {zone!r}")

    def stopping_speed(self, distance_m: float) -> float:
        """Largest speed [m/s] towards a boundary ``distance_m`` away that can still stop."""
        if distance_m <= 0:
            return 0.0
        a, t = self.braking_mps2, self.reaction_s
        return a * (math.sqrt(t * t + 2 * distance_m / a) - t)

    def _constraints(self, x: float, y: float):
        """Yield (unit vector towards a boundary, speed allowed along it, rule) at (x, y)."""
        low, high = self.fence_margin_m, self.area_size_m - self.fence_margin_m
        yield (1.0, 0.0), self.stopping_speed(high - x), "geofence"
        yield (-1.0, 0.0), self.stopping_speed(x - low), "geofence"
        yield (0.0, 1.0), self.stopping_speed(high - y), "geofence"
        yield (0.0, -1.0), self.stopping_speed(y - low), "geofence"
        for cx, cy, radius in self.no_fly:
            dx, dy = cx - x, cy - y
            dist = math.hypot(dx, dy)
            if dist < 1e-9:
                continue              # at the centre every direction leads out
            yield ((dx / dist, dy / dist),
                   self.stopping_speed(dist - radius - self.no_fly_margin_m), "no_fly")

    def filter(self, x_m: float, y_m: float, vx_mps: float, vy_mps: float) -> Filtered:
        """Cap a wanted velocity at (x_m, y_m) by every rule; hover if they cannot all hold."""
        reasons: list[str] = []
        speed = math.hypot(vx_mps, vy_mps)
        if speed > self.max_speed_mps:
            vx_mps, vy_mps = (vx_mps * self.max_speed_mps / speed,
                              vy_mps * self.max_speed_mps / speed)
            reasons.append("speed_cap")
        constraints = list(self._constraints(x_m, y_m))
        for _ in range(_PASSES):
            changed = False
            for (nx, ny), allowed, rule in constraints:
                towards = vx_mps * nx + vy_mps * ny
                if towards > allowed + _TOLERANCE_MPS:
                    excess = towards - allowed
                    vx_mps, vy_mps = vx_mps - excess * nx, vy_mps - excess * ny
                    changed = True
                    if rule not in reasons:
                        reasons.append(rule)
            if not changed:
                return Filtered(vx_mps, vy_mps, tuple(reasons))
        # constraints that fight each other (a corridor narrower than the margins): hover
        return Filtered(0.0, 0.0, tuple(reasons) or ("geofence",))
