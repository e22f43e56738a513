"""Equations (7), (8) and (10): service, AoI, data, energy efficiency and reward."""
import numpy as np
import pytest

from feddpr_sim.physics import rotary_wing_power

from sim_scenarios import blank_world

HOVER_W = 168.0
CENTRE = (150.0, 150.0)


def ring(count, radius_m, centre=CENTRE):
    """``count`` UE positions on a circle of ``radius_m`` around ``centre``."""
    angles = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    return np.stack([centre[0] + radius_m * np.cos(angles),
                     centre[1] + radius_m * np.sin(angles)], axis=1)


def test_at_most_k_max_served_and_the_oldest_first():
    n = 15
    world = blank_world(num_ues=n)
    aoi = np.array([3, 14, 1, 9, 12, 0, 7, 13, 2, 11, 5, 10, 8, 6, 4], dtype=float)
    world.set_state(position_m=[CENTRE], ue_positions_m=[ring(n, 20.0)], ue_aoi_s=[aoi])
    info = world.step(np.zeros((1, 2))).info
    assert info.num_served[0] == 10
    oldest = set(np.argsort(-aoi)[:10].tolist())
    assert set(np.flatnonzero(info.served_ue_mask[0]).tolist()) == oldest
    assert info.data_kb[0] == pytest.approx(10 * 50.0)
    new_aoi = world.ue_aoi_s[0]
    np.testing.assert_allclose(new_aoi[list(oldest)], 0.0)
    unserved = sorted(set(range(n)) - oldest)
    np.testing.assert_allclose(new_aoi[unserved], aoi[unserved] + 1.0)


def test_aoi_ties_go_to_the_lower_ue_index():
    n = 12
    world = blank_world(num_ues=n)
    world.set_state(position_m=[CENTRE], ue_positions_m=[ring(n, 10.0)])
    info = world.step(np.zeros((1, 2))).info
    np.testing.assert_array_equal(np.flatnonzero(info.served_ue_mask[0]), np.arange(10))


def test_k_max_is_configurable():
    n = 8
    world = blank_world(num_ues=n, k_max=3)
    world.set_state(position_m=[CENTRE], ue_positions_m=[ring(n, 10.0)],
                    ue_aoi_s=[np.arange(n, dtype=float)])
    info = world.step(np.zeros((1, 2))).info
    np.testing.assert_array_equal(np.flatnonzero(info.served_ue_mask[0]), [5, 6, 7])


def test_only_ues_inside_the_coverage_radius_are_served():
    world = blank_world(num_ues=2, uav_ids=(1,))  # R_1 = 50.5 m
    world.set_state(position_m=[CENTRE],
                    ue_positions_m=[[[150.0 + 50.4, 150.0], [150.0, 150.0 + 50.6]]])
    info = world.step(np.zeros((1, 2))).info
    np.testing.assert_array_equal(info.served_ue_mask[0], [True, False])


def test_constructed_step_energy_efficiency_and_reward_by_hand():
    world = blank_world(num_ues=5, uav_ids=(1,))
    positions = np.array([[150.0, 160.0], [140.0, 150.0], [155.0, 145.0],  # in range
                          [10.0, 10.0], [290.0, 290.0]])                     # out of range
    world.set_state(position_m=[CENTRE], ue_positions_m=[positions],
                    ue_aoi_s=[[4.0, 2.0, 7.0, 5.0, 3.0]],
                    ue_served_ever=[[False, False, False, True, False]])
    result = world.step(np.zeros((1, 2)))
    info = result.info
    assert info.num_served[0] == 3
    assert info.energy_j[0] == pytest.approx(HOVER_W)
    assert info.data_kb[0] == pytest.approx(150.0)
    np.testing.assert_allclose(world.ue_aoi_s[0], [0.0, 0.0, 0.0, 6.0, 4.0])
    # Served set S = {0, 1, 2, 3}: mean (0 + 0 + 0 + 6) / 4; all UEs: (6 + 4) / 5.
    assert info.aoi_served_mean_s[0] == pytest.approx(1.5)
    assert info.aoi_all_mean_s[0] == pytest.approx(2.0)
    assert result.reward[0] == pytest.approx(10.0 * 3 - 0.01 * HOVER_W - 1.0 * 1.5)
    metrics = world.episode_metrics()
    assert metrics.fleet.energy_efficiency_kbits_per_j == pytest.approx(150.0 * 8 / HOVER_W)

    # A second step at 10 m/s far from every UE: nobody served, AoI grows.
    world.set_state(position_m=[[150.0, 250.0]], velocity_mps=[[0.0, 10.0]])
    result2 = world.step(np.zeros((1, 2)))
    e2 = rotary_wing_power(10.0, 0.53)
    assert result2.info.energy_j[0] == pytest.approx(e2)
    np.testing.assert_allclose(world.ue_aoi_s[0], [1.0, 1.0, 1.0, 7.0, 5.0])
    assert result2.info.aoi_served_mean_s[0] == pytest.approx(10.0 / 4)
    assert result2.reward[0] == pytest.approx(-0.01 * e2 - 2.5)
    metrics = world.episode_metrics()
    assert metrics.steps == 2
    assert metrics.fleet.energy_efficiency_kbits_per_j == pytest.approx(
        150.0 * 8 / (HOVER_W + e2))
    assert metrics.fleet.avg_aoi_s == pytest.approx((1.5 + 2.5) / 2)
    assert metrics.fleet.avg_aoi_all_s == pytest.approx((2.0 + 3.0) / 2)
    assert metrics.per_uav.cumulative_reward[0] == pytest.approx(
        result.reward[0] + result2.reward[0])
    assert metrics.fleet.total_data_kb == pytest.approx(150.0)


def test_served_aoi_mean_is_zero_before_anyone_is_served():
    world = blank_world(num_ues=3)
    info = world.step(np.zeros((1, 2))).info
    assert info.num_served[0] == 0
    assert info.aoi_served_mean_s[0] == 0.0
    assert info.aoi_all_mean_s[0] == pytest.approx(1.0)


def test_backlog_rule_yields_only_accumulated_data():
    world = blank_world(num_ues=2, service_rule="backlog")
    near, far = [150.0, 150.0], [10.0, 10.0]
    world.set_state(position_m=[CENTRE], ue_positions_m=[[near, far]])
    for _ in range(7):  # UE 0 is served every step: it yields its 10 KB per step
        info = world.step(np.zeros((1, 2))).info
        assert info.data_kb[0] == pytest.approx(10.0)
    np.testing.assert_allclose(world.ue_backlog_kb[0], [0.0, 70.0])
    world.set_state(ue_positions_m=[[near, near]])
    info = world.step(np.zeros((1, 2))).info   # UE 1: 80 KB queued, 50 KB processed
    assert info.data_kb[0] == pytest.approx(10.0 + 50.0)
    np.testing.assert_allclose(world.ue_backlog_kb[0], [0.0, 30.0])
    info = world.step(np.zeros((1, 2))).info   # UE 1: 30 + 10 KB, all processed
    assert info.data_kb[0] == pytest.approx(10.0 + 40.0)
    np.testing.assert_allclose(world.ue_backlog_kb[0], [0.0, 0.0])


def test_paper_rule_credits_fifty_kb_per_service_regardless_of_backlog():
    world = blank_world(num_ues=1, service_rule="paper")
    world.set_state(position_m=[CENTRE], ue_positions_m=[[[150.0, 150.0]]])
    for _ in range(3):
        assert world.step(np.zeros((1, 2))).info.data_kb[0] == pytest.approx(50.0)
    assert (world.ue_backlog_kb == 0.0).all()  # the queue belongs to the backlog model


def test_fleet_metrics_aggregate_per_uav_metrics():
    world = blank_world(num_ues=2, uav_ids=(1, 10))
    world.set_state(position_m=[CENTRE, CENTRE],
                    ue_positions_m=[[[150.0, 150.0], [5.0, 5.0]]] * 2,
                    velocity_mps=[[0.0, 0.0], [0.0, 15.0]])
    rewards = []
    for _ in range(3):
        rewards.append(world.step(np.zeros((2, 2))).reward)
    m = world.episode_metrics()
    np.testing.assert_allclose(m.per_uav.cumulative_reward, np.sum(rewards, axis=0))
    assert m.fleet.cumulative_reward == pytest.approx(np.sum(rewards) / 2)
    assert m.fleet.total_energy_j == pytest.approx(m.per_uav.total_energy_j.sum())
    assert m.fleet.energy_efficiency_kbits_per_j == pytest.approx(
        8 * m.per_uav.total_data_kb.sum() / m.per_uav.total_energy_j.sum())
    np.testing.assert_allclose(m.per_uav.energy_efficiency_kbits_per_j,
                               8 * m.per_uav.total_data_kb / m.per_uav.total_energy_j)
