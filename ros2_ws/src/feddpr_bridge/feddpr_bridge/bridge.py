"""BridgeCore: the ROS-free state machine of one vehicle's bridge.

It takes the vehicle's measured state and the policy's actions, each with the time it was
received (seconds of one monotonic clock the caller injects), and answers ``tick(now)`` with
the setpoint to send, or with nothing while the bridge is disabled. The rules, in order:

1. **Disabled** (the default): nothing is sent; the pilot or the autopilot's own mode flies.
   ``set_enabled(True)`` is explicit; the bridge never arms a vehicle or changes its mode.
2. **Hold** (zero horizontal velocity, altitude held): no state yet, a state older than
   ``deadline_s``, no action yet, or an action older than ``step_s + deadline_s`` (an action
   is the policy's command for one sim step of ``step_s``).
3. **The policy's velocity**: an action a in [-1, 1]^2 (the sim's normalised acceleration)
   sets the velocity target v* = clip(v + a a_j step_s, V_max) from the velocity measured
   when it arrived (eq. (4) of the paper, as an autopilot's velocity mode flies it).
4. **Safety** (``SafetyLimits.filter``) caps every setpoint, hold included.

Non-finite states and actions are refused and counted; they never reach the vehicle.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import NamedTuple, Sequence

from .frames import AreaFrame, AreaState, altitude_hold_velocity
from .safety import SafetyLimits


class Setpoint(NamedTuple):
    """What to send: velocity in the vehicle's local frame [m/s] and why it is what it is."""

    velocity_local: tuple[float, float, float]
    velocity_area: tuple[float, float, float]     # ENU, task area
    mode: str                                     # "policy" | "hold"
    reasons: tuple[str, ...]                      # why held or capped; empty when neither


class BridgeCore:
    """One vehicle: measured state in, policy action in, safe velocity setpoint out."""

    def __init__(self, frame: AreaFrame, limits: SafetyLimits, max_acceleration_mps2: float,
                 step_s: float, altitude_m: float, deadline_s: float = 0.5,
                 altitude_gain_per_s: float = 0.5, max_climb_mps: float = 2.0):
        for name, value in (("max_acceleration_mps2", max_acceleration_mps2),
                            ("step_s", step_s), ("deadline_s", deadline_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        self.frame, self.limits = frame, limits
        self.max_acceleration = float(max_acceleration_mps2)
        self.step_s, self.deadline_s = float(step_s), float(deadline_s)
        self.altitude_m = float(altitude_m)
        self.altitude_gain, self.max_climb = float(altitude_gain_per_s), float(max_climb_mps)
        self.enabled = False
        self.state: AreaState | None = None
        self.state_time: float | None = None
        self.target: tuple[float, float] | None = None     # policy velocity, area ENU
        self.action_time: float | None = None
        self.counts: Counter[str] = Counter()              # refusals and interventions

    def set_enabled(self, enabled: bool) -> str:
        """Enable or disable sending setpoints; returns a message for the caller's log."""
        self.enabled = bool(enabled)
        if not self.enabled:
            self.target, self.action_time = None, None   # a re-enable waits for a fresh action
        return "setpoints enabled" if self.enabled else "setpoints disabled: nothing is sent"

    def on_state(self, now_s: float, position_local: Sequence[float],
                 velocity_local: Sequence[float]) -> AreaState | None:
        """Take a measured state; returns it in the task area, None when refused."""
        values = [*position_local, *velocity_local]
        if len(values) != 6 or not all(math.isfinite(float(v)) for v in values):
            self.counts["non_finite_state"] += 1
            return None
        self.state = self.frame.to_area(tuple(position_local), tuple(velocity_local))
        self.state_time = float(now_s)
        return self.state

    def on_action(self, now_s: float, acceleration: Sequence[float]) -> str | None:
        """Take a policy action (normalised acceleration); returns a refusal reason or None."""
        if len(acceleration) != 2 or not all(math.isfinite(float(a)) for a in acceleration):
            self.counts["non_finite_action"] += 1
            return "non_finite_action"
        if not self.enabled:
            return "disabled"             # an enable must not fly an action sent before it
        if self.state is None:
            self.counts["action_before_state"] += 1
            return "action_before_state"
        ax, ay = (max(-1.0, min(1.0, float(a))) for a in acceleration)
        gain = self.max_acceleration * self.step_s
        vx, vy = self.state.vx_mps + ax * gain, self.state.vy_mps + ay * gain
        self.target, self.action_time = (vx, vy), float(now_s)
        return None

    def hold_reason(self, now_s: float) -> str | None:
        """Return why the vehicle must hover now, or None when the policy may fly it."""
        if self.state_time is None:
            return "no_state"
        if now_s - self.state_time > self.deadline_s:
            return "stale_state"
        if self.action_time is None:
            return "no_action"
        if now_s - self.action_time > self.step_s + self.deadline_s:
            return "stale_action"
        return None

    def tick(self, now_s: float) -> Setpoint | None:
        """Return the setpoint to send at ``now_s``; None while disabled (send nothing)."""
        if not self.enabled:
            return None
        held = self.hold_reason(now_s)
        vx, vy = (0.0, 0.0) if held else self.target
        reasons: tuple[str, ...] = (held,) if held else ()
        vz = 0.0
        if self.state is not None and held != "stale_state":
            filtered = self.limits.filter(self.state.x_m, self.state.y_m, vx, vy)
            vx, vy = filtered.vx_mps, filtered.vy_mps
            reasons += filtered.reasons
            vz = altitude_hold_velocity(self.state.altitude_m, self.altitude_m,
                                        self.altitude_gain, self.max_climb)
        for reason in reasons:
            self.counts[reason] += 1
        return Setpoint(self.frame.to_local_velocity(vx, vy, vz), (vx, vy, vz),
                        "hold" if held else "policy", reasons)
