"""UAV hardware and flight power: the paper's equations (1)-(3) and (6).

Everything here is a pure function of its arguments (no state, no ROS), vectorized with numpy.

Power model (6), the rotary-wing model of Zeng, Xu and Zhang (2019). The paper prints the
induced term as ``P_i * sqrt(1 + V^4/(4 v0^4) - V^2/(2 v0^2))``, a misprint of the intended
``P_i * (sqrt(1 + V^4/(4 v0^4)) - V^2/(2 v0^2))^(1/2)``; the intended form is used, so that
P(0) = 168 W and the minimum is 125.96 W at about 10.1 m/s for A = 0.53 m^2.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# Constants of equation (6), Table 2 / Zeng et al. 2019.
BLADE_PROFILE_POWER_W = 79.0     # P_b
INDUCED_POWER_W = 89.0           # P_i
ROTOR_TIP_SPEED_MPS = 120.0      # U_tip
MEAN_ROTOR_INDUCED_VELOCITY_MPS = 4.05  # v_0
FUSELAGE_DRAG_RATIO = 0.6        # d_0
AIR_DENSITY_KG_PER_M3 = 1.225    # rho
ROTOR_SOLIDITY = 0.05            # s

# Base values of equations (1)-(3) (UAV "0" of a homogeneous fleet).
BASE_ROTOR_AREA_M2 = 0.5
BASE_COVERAGE_RADIUS_M = 50.0
BASE_MAX_ACCEL_MPS2 = 5.0


class HardwareProfile(NamedTuple):
    """Hardware of one UAV (floats) or of a fleet (arrays of shape (J,))."""

    rotor_area_m2: float | np.ndarray
    coverage_radius_m: float | np.ndarray
    max_accel_mps2: float | np.ndarray


def _power_unchecked(speed_mps: np.ndarray, rotor_area_m2: np.ndarray) -> np.ndarray:
    """Equation (6) without input checks (the simulator's hot path)."""
    speed_sq = speed_mps * speed_mps
    blade_profile_w = BLADE_PROFILE_POWER_W * (1.0 + 3.0 * speed_sq / ROTOR_TIP_SPEED_MPS ** 2)
    # sqrt(1 + x^2) - x with x = V^2 / (2 v0^2), written as 1 / (sqrt(1 + x^2) + x): the same
    # value without the cancellation of two nearly equal numbers at high speed.
    x = speed_sq / (2.0 * MEAN_ROTOR_INDUCED_VELOCITY_MPS ** 2)
    induced_w = INDUCED_POWER_W * np.sqrt(1.0 / (np.sqrt(1.0 + x * x) + x))
    parasite_w = (0.5 * FUSELAGE_DRAG_RATIO * AIR_DENSITY_KG_PER_M3 * ROTOR_SOLIDITY
                  * rotor_area_m2 * speed_sq * speed_mps)
    return blade_profile_w + induced_w + parasite_w


def rotary_wing_power(speed_mps, rotor_area_m2):
    """Flight power P(V) in W of equation (6); broadcasts speed against rotor area.

    ``speed_mps`` is the norm of the horizontal velocity (>= 0); ``rotor_area_m2`` the rotor
    disc area A_j (> 0). Returns a numpy float for scalar inputs, else an array.
    """
    speed = np.asarray(speed_mps, dtype=np.float64)
    area = np.asarray(rotor_area_m2, dtype=np.float64)
    if not (np.all(np.isfinite(speed)) and np.all(speed >= 0.0)):
        raise ValueError("speed_mps must be finite and >= 0 (it is the norm of a velocity)")
    if not (np.all(np.isfinite(area)) and np.all(area > 0.0)):
        raise ValueError("rotor_area_m2 must be finite and > 0")
    return _power_unchecked(speed, area)[()]


def _hardware_arrays(uav_ids: np.ndarray, alpha: float) -> HardwareProfile:
    ids = np.asarray(uav_ids, dtype=np.float64)
    return HardwareProfile(
        rotor_area_m2=BASE_ROTOR_AREA_M2 + alpha * ids,                        # (1)
        coverage_radius_m=BASE_COVERAGE_RADIUS_M + (50.0 * alpha / 3.0) * ids,  # (2)
        max_accel_mps2=BASE_MAX_ACCEL_MPS2 + (25.0 * alpha / 3.0) * ids,        # (3)
    )


def _check_alpha(alpha: float) -> float:
    alpha = float(alpha)
    if not (np.isfinite(alpha) and alpha >= 0.0):
        raise ValueError(f"heterogeneity alpha must be finite and >= 0, got {alpha}")
    return alpha


def hardware_profile(j: int, alpha: float) -> HardwareProfile:
    """Hardware of UAV ``j`` (1-based, as in equations (1)-(3)) for heterogeneity ``alpha``."""
    if isinstance(j, bool) or int(j) != j or j < 1:
        raise ValueError(f"UAV index j is 1-based and must be an integer >= 1, got {j!r}")
    profile = _hardware_arrays(np.asarray(int(j)), _check_alpha(alpha))
    return HardwareProfile(*(float(v) for v in profile))


def hardware_for_ids(uav_ids, alpha: float) -> HardwareProfile:
    """Hardware arrays (len(uav_ids),) for the given 1-based UAV ids."""
    ids = np.asarray(uav_ids)
    if ids.ndim != 1 or ids.size == 0 or not np.issubdtype(ids.dtype, np.integer) \
            or np.any(ids < 1):
        raise ValueError(f"uav_ids must be a non-empty 1-D list of integers >= 1, got {uav_ids!r}")
    return _hardware_arrays(ids, _check_alpha(alpha))


def fleet_hardware(num_uavs: int, alpha: float) -> HardwareProfile:
    """Hardware arrays (J,) of UAVs 1..J."""
    if isinstance(num_uavs, bool) or int(num_uavs) != num_uavs or num_uavs < 1:
        raise ValueError(f"num_uavs must be an integer >= 1, got {num_uavs!r}")
    return hardware_for_ids(np.arange(1, int(num_uavs) + 1), alpha)
