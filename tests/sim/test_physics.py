"""Equations (1)-(3) and (6) pinned to hand-checked numbers."""
import numpy as np
import pytest

from feddpr_sim.physics import (HardwareProfile, fleet_hardware, hardware_profile,
                                rotary_wing_power)

TOL_W = 0.05


@pytest.mark.parametrize("area", [0.53, 0.65, 0.80, 2.0])
def test_hover_power_is_168_w_for_every_rotor_area(area):
    assert rotary_wing_power(0.0, area) == pytest.approx(168.0, abs=1e-9)


def test_power_minimum_for_uav_1():
    speeds = np.linspace(0.0, 20.0, 20001)
    power = rotary_wing_power(speeds, 0.53)
    assert power.min() == pytest.approx(125.96, abs=TOL_W)
    assert speeds[power.argmin()] == pytest.approx(10.1, abs=0.1)


@pytest.mark.parametrize("area, expected_w", [(0.53, 181.5), (0.80, 221.2)])
def test_power_at_max_speed(area, expected_w):
    assert rotary_wing_power(20.0, area) == pytest.approx(expected_w, abs=TOL_W)


def test_power_broadcasts_speed_against_area():
    power = rotary_wing_power(np.array([[0.0], [20.0]]), np.array([0.53, 0.80]))
    assert power.shape == (2, 2)
    np.testing.assert_allclose(power, [[168.0, 168.0], [181.5, 221.2]], atol=TOL_W)


def test_larger_rotor_costs_more_only_in_flight():
    assert rotary_wing_power(15.0, 0.80) > rotary_wing_power(15.0, 0.53)


def test_power_rejects_negative_speed():
    with pytest.raises(ValueError):
        rotary_wing_power(-1.0, 0.53)


def test_hardware_of_first_and_last_uav():
    first, last = hardware_profile(1, 0.03), hardware_profile(10, 0.03)
    assert isinstance(first, HardwareProfile)
    assert first == pytest.approx((0.53, 50.5, 5.25))
    assert last == pytest.approx((0.80, 55.0, 7.5))
    assert first.rotor_area_m2 == pytest.approx(0.53)
    assert last.coverage_radius_m == pytest.approx(55.0)
    assert last.max_accel_mps2 == pytest.approx(7.5)


@pytest.mark.parametrize("bad_j", [0, -3, 1.5])
def test_hardware_index_is_one_based(bad_j):
    with pytest.raises(ValueError):
        hardware_profile(bad_j, 0.03)


def test_fleet_hardware_arrays():
    fleet = fleet_hardware(10, 0.03)
    assert all(np.shape(a) == (10,) for a in fleet)
    np.testing.assert_allclose(fleet.rotor_area_m2, 0.5 + 0.03 * np.arange(1, 11))
    assert fleet.coverage_radius_m[0] == pytest.approx(50.5)
    assert fleet.max_accel_mps2[-1] == pytest.approx(7.5)


def test_homogeneous_fleet_when_alpha_is_zero():
    fleet = fleet_hardware(4, 0.0)
    np.testing.assert_allclose(fleet.rotor_area_m2, 0.5)
    np.testing.assert_allclose(fleet.coverage_radius_m, 50.0)
