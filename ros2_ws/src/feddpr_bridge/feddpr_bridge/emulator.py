"""A vehicle in offboard velocity mode, for tests and demos: what an autopilot does with setpoints.

First-order velocity tracking (time constant ``lag_s``) with the acceleration's norm capped,
a failsafe that brakes to a hover when setpoints stop for ``setpoint_timeout_s`` (PX4's
offboard loss, MAVROS' setpoint timeout), and measurements with Gaussian noise that are
sometimes dropped. Everything is in the vehicle's local frame, ENU internally; ``measure``
returns the stack's frame. Deterministic given ``seed``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .frames import enu_to_ned


class Measurement(NamedTuple):
    """One odometry sample in the stack's local frame (m, m/s)."""

    position: tuple[float, float, float]
    velocity: tuple[float, float, float]


class VehicleEmulator:
    """One emulated multirotor tracking velocity setpoints."""

    def __init__(self, frame: str = "enu", start_enu=(0.0, 0.0, 100.0), lag_s: float = 0.4,
                 max_acceleration_mps2: float = 5.0, max_speed_mps: float = 25.0,
                 position_noise_m: float = 0.05, velocity_noise_mps: float = 0.05,
                 dropout: float = 0.0, setpoint_timeout_s: float = 0.5, seed: int = 0):
        if frame not in ("enu", "ned"):
            raise ValueError(f"frame {frame!r} is not enu or ned")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout is a probability in [0, 1), got {dropout}")
        if lag_s <= 0 or max_acceleration_mps2 <= 0:
            raise ValueError("lag_s and max_acceleration_mps2 must be > 0")
        self.frame = frame
        self.position = np.array(start_enu, dtype=float)
        self.velocity = np.zeros(3)
        self.setpoint = np.zeros(3)
        self.setpoint_time: float | None = None
        self.lag_s, self.max_accel = float(lag_s), float(max_acceleration_mps2)
        self.max_speed = float(max_speed_mps)
        self.position_noise, self.velocity_noise = position_noise_m, velocity_noise_mps
        self.dropout, self.setpoint_timeout_s = dropout, setpoint_timeout_s
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0xD201]))

    def command(self, now_s: float, velocity_local) -> None:
        """Take a velocity setpoint in the stack's frame; non-finite ones are ignored."""
        v = [float(c) for c in velocity_local]
        if len(v) != 3 or not all(math.isfinite(c) for c in v):
            return
        self.setpoint = np.array(enu_to_ned(*v) if self.frame == "ned" else v)
        self.setpoint_time = float(now_s)

    def advance(self, now_s: float, dt_s: float) -> None:
        """Integrate ``dt_s`` seconds: track the setpoint, or brake when it went silent."""
        fresh = (self.setpoint_time is not None
                 and now_s - self.setpoint_time <= self.setpoint_timeout_s)
        wanted = self.setpoint if fresh else np.zeros(3)
        accel = (wanted - self.velocity) / self.lag_s
        norm = float(np.linalg.norm(accel))
        if norm > self.max_accel:
            accel *= self.max_accel / norm
        self.velocity = self.velocity + accel * dt_s
        speed = float(np.linalg.norm(self.velocity))
        if speed > self.max_speed:
            self.velocity *= self.max_speed / speed
        self.position = self.position + self.velocity * dt_s

    def measure(self) -> Measurement | None:
        """Return a noisy odometry sample in the stack's frame, or None when it is dropped."""
        if self.dropout and self.rng.random() < self.dropout:
            return None
        p = self.position + self.rng.normal(0.0, self.position_noise, 3)
        v = self.velocity + self.rng.normal(0.0, self.velocity_noise, 3)
        if self.frame == "ned":
            return Measurement(enu_to_ned(*p), enu_to_ned(*v))
        return Measurement(tuple(float(c) for c in p), tuple(float(c) for c in v))
