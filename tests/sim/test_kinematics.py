"""Equations (4)-(5), the no-fly-zone rule and inactive UAVs."""
import numpy as np
import pytest

from feddpr_sim.physics import rotary_wing_power

from sim_scenarios import blank_world


@pytest.mark.parametrize("velocity, action", [
    ((19.0, 0.0), (1.0, 1.0)),
    ((0.0, 19.0), (1.0, 1.0)),
    ((13.435, 13.435), (1.0, 1.0)),
    ((-19.0, 0.0), (-1.0, -1.0)),
    ((19.0, 0.0), (1.0, -1.0)),
])
def test_speed_norm_is_capped_at_v_max(velocity, action):
    world = blank_world(uav_ids=(10,))  # the largest rotor: the most expensive at 20 m/s
    world.set_state(position_m=[[150.0, 150.0]], velocity_mps=[velocity])
    result = world.step(np.array([action]))
    speed = np.linalg.norm(result.info.velocity_mps[0])
    assert speed <= 20.0 + 1e-9
    assert speed == pytest.approx(20.0)
    assert result.info.energy_j[0] <= 221.2 + 0.05


def test_speed_cap_keeps_direction():
    world = blank_world()
    world.set_state(position_m=[[150.0, 150.0]], velocity_mps=[[19.0, 0.0]])
    velocity = world.step(np.array([[1.0, 1.0]])).info.velocity_mps[0]
    direction = np.array([19.0 + 5.25, 5.25])
    np.testing.assert_allclose(velocity, 20.0 * direction / np.linalg.norm(direction))


def test_action_is_scaled_by_max_acceleration_and_clipped():
    world = blank_world(uav_ids=(1,))
    world.set_state(position_m=[[150.0, 150.0]])
    result = world.step(np.array([[3.0, -0.5]]))  # 3.0 is clipped to 1.0
    np.testing.assert_allclose(result.info.velocity_mps[0], [5.25, -2.625])
    np.testing.assert_allclose(result.info.position_m[0], [155.25, 147.375])


def test_energy_uses_speed_after_update():
    world = blank_world(uav_ids=(1,))
    world.set_state(position_m=[[150.0, 150.0]], velocity_mps=[[6.0, 0.0]])
    result = world.step(np.array([[1.0, 0.0]]))
    assert result.info.energy_j[0] == pytest.approx(rotary_wing_power(11.25, 0.53))


def test_non_finite_actions_do_not_propagate():
    world = blank_world()
    world.set_state(position_m=[[150.0, 150.0]])
    result = world.step(np.array([[np.nan, np.inf]]))
    np.testing.assert_allclose(result.info.velocity_mps[0], [0.0, 5.25])
    assert np.isfinite(result.obs).all() and np.isfinite(result.reward).all()


def test_caller_action_array_is_not_modified():
    world = blank_world()
    action = np.array([[np.nan, 4.0]])
    world.step(action)
    assert np.isnan(action[0, 0]) and action[0, 1] == 4.0


@pytest.mark.parametrize("position, velocity, action, expected_pos, expected_vel", [
    ((299.0, 150.0), (10.0, 5.0), (1.0, 0.0), (300.0, 155.0), (0.0, 5.0)),   # east edge
    ((1.0, 150.0), (-10.0, 0.0), (-1.0, 1.0), (0.0, 155.25), (0.0, 5.25)),   # west edge
    ((150.0, 299.5), (0.0, 8.0), (0.0, 1.0), (150.0, 300.0), (0.0, 0.0)),    # north edge
    ((0.5, 0.5), (-5.0, -5.0), (-1.0, -1.0), (0.0, 0.0), (0.0, 0.0)),        # corner
])
def test_boundary_clips_position_and_zeroes_outward_velocity(position, velocity, action,
                                                             expected_pos, expected_vel):
    world = blank_world()
    world.set_state(position_m=[position], velocity_mps=[velocity])
    info = world.step(np.array([action])).info
    np.testing.assert_allclose(info.position_m[0], expected_pos)
    np.testing.assert_allclose(info.velocity_mps[0], expected_vel)
    assert not info.collision[0]


def test_uav_pressed_against_edge_pays_hover_power_only():
    world = blank_world()
    world.set_state(position_m=[[300.0, 150.0]])
    for _ in range(5):
        info = world.step(np.array([[1.0, 0.0]])).info
    np.testing.assert_allclose(info.velocity_mps[0], [0.0, 0.0])
    assert info.energy_j[0] == pytest.approx(168.0)


def test_move_into_no_fly_zone_is_refused():
    world = blank_world()
    world.set_state(position_m=[[100.0, 150.0]], velocity_mps=[[10.0, 0.0]],
                    obstacles=[(np.array([[115.0, 150.0]]), np.array([8.0]))])
    result = world.step(np.array([[1.0, 0.0]]))
    info = result.info
    np.testing.assert_allclose(info.position_m[0], [100.0, 150.0])
    np.testing.assert_allclose(info.velocity_mps[0], [0.0, 0.0])
    assert info.collision[0]
    assert info.energy_j[0] == pytest.approx(168.0)
    # No UE in range, none ever served: reward = -0.01 * 168 - 100.
    assert result.reward[0] == pytest.approx(-0.01 * 168.0 - 100.0)
    assert world.episode_metrics().per_uav.collisions[0] == 1


def test_no_fly_zone_cannot_be_tunnelled():
    world = blank_world()
    # A 2 m zone between the old and new position: both end points are outside it.
    world.set_state(position_m=[[100.0, 150.0]], velocity_mps=[[20.0, 0.0]],
                    obstacles=[(np.array([[110.0, 150.0]]), np.array([2.0]))])
    info = world.step(np.array([[0.0, 0.0]])).info
    assert info.collision[0]
    np.testing.assert_allclose(info.position_m[0], [100.0, 150.0])


def test_passing_beside_a_no_fly_zone_is_allowed():
    world = blank_world()
    world.set_state(position_m=[[100.0, 150.0]], velocity_mps=[[20.0, 0.0]],
                    obstacles=[(np.array([[110.0, 153.0]]), np.array([2.9]))])
    info = world.step(np.array([[0.0, 0.0]])).info
    assert not info.collision[0]
    np.testing.assert_allclose(info.position_m[0], [120.0, 150.0])


def test_set_state_refuses_a_uav_inside_a_no_fly_zone():
    world = blank_world()
    with pytest.raises(ValueError, match="inside"):
        world.set_state(position_m=[[100.0, 100.0]],
                        obstacles=[(np.array([[101.0, 100.0]]), np.array([5.0]))])


def test_inactive_uav_brakes_to_hover_and_ignores_its_action():
    world = blank_world(uav_ids=(1, 2))
    world.set_state(position_m=[[100.0, 100.0], [200.0, 200.0]],
                    velocity_mps=[[10.0, 0.0], [10.0, 0.0]])
    actions = np.array([[1.0, 1.0], [1.0, 1.0]])
    info = world.step(actions, active=[False, True]).info
    np.testing.assert_allclose(info.velocity_mps[0], [10.0 - 5.25, 0.0])  # braked by a_1
    np.testing.assert_array_equal(info.active, [False, True])
    assert info.velocity_mps[1, 1] > 0.0
    info = world.step(actions, active=[False, True]).info
    np.testing.assert_allclose(info.velocity_mps[0], [0.0, 0.0])  # 4.75 m/s < a_1: stops
    assert info.energy_j[0] == pytest.approx(168.0)


def test_bad_action_shape_is_rejected():
    world = blank_world()
    with pytest.raises(ValueError, match="shape"):
        world.step(np.zeros((2, 2)))


def test_step_duration_scales_motion_energy_and_aoi():
    world = blank_world(num_ues=1, step_s=0.5)
    world.set_state(position_m=[[150.0, 150.0]], velocity_mps=[[10.0, 0.0]])
    info = world.step(np.array([[1.0, 0.0]])).info
    np.testing.assert_allclose(info.velocity_mps[0], [10.0 + 0.5 * 5.25, 0.0])
    np.testing.assert_allclose(info.position_m[0], [150.0 + 0.5 * 12.625, 150.0])
    assert info.energy_j[0] == pytest.approx(0.5 * rotary_wing_power(12.625, 0.53))
    np.testing.assert_allclose(world.ue_aoi_s[0], [0.5])


def test_world_rows_must_be_fleet_members():
    from feddpr_core.config import load_config
    from feddpr_sim.world import FleetWorld
    for bad in ([11], [2, 2], [0]):
        with pytest.raises(ValueError):
            FleetWorld(load_config().env, uav_ids=bad)
