"""FleetWorld.step_measured: the digital twin's step, from measured positions and velocities."""
import numpy as np
import pytest

from feddpr_core.config import load_config
from feddpr_sim.world import FleetWorld

J = 3


@pytest.fixture
def worlds():
    cfg = load_config(overrides={"env.num_uavs": J, "fl.min_clients": J})
    model, twin = FleetWorld(cfg.env), FleetWorld(cfg.env)
    model.reset(5)
    twin.reset(5)
    return model, twin


def test_twin_fed_the_models_flight_reproduces_its_episode(worlds):
    """The same flight measured gives the same observations, service, AoI and energy.

    The one difference is the model's own: a move into a no-fly zone is undone there and
    costs the collision weight, while the measured vehicle simply did not move.
    """
    model, twin = worlds
    rng = np.random.default_rng(0)
    collisions = 0
    for _ in range(model.cfg.episode_steps):
        ran = model.step(rng.uniform(-1, 1, (J, 2)))
        measured = twin.step_measured(model.position_m, model.velocity_mps)
        np.testing.assert_array_equal(measured.obs, ran.obs)
        hit = ran.info.collision
        collisions += int(hit.sum())
        np.testing.assert_array_equal(measured.reward - 100.0 * hit, ran.reward)
        np.testing.assert_array_equal(measured.info.energy_j, ran.info.energy_j)
    assert collisions > 0                      # the difference above was exercised
    assert model.done and twin.done
    assert twin.episode_metrics().fleet.collisions == 0


def test_a_measured_move_through_a_no_fly_zone_counts_but_stays(worlds):
    _, twin = worlds
    centres, radii = twin.obstacles(0)
    here = twin.position_m.copy()
    target = here.copy()
    target[0] = 2 * centres[0] - here[0]       # the far side of zone 0, through its centre
    target = np.clip(target, 0.0, twin.cfg.map_size_m)
    result = twin.step_measured(target, np.zeros((J, 2)))
    assert result.info.collision[0]
    np.testing.assert_allclose(twin.position_m[0], target[0])   # not undone
    assert result.reward[0] < 0


def test_measured_state_is_checked_and_clipped(worlds):
    _, twin = worlds
    with pytest.raises(ValueError, match="finite"):
        twin.step_measured(np.full((J, 2), np.nan), np.zeros((J, 2)))
    with pytest.raises(ValueError, match="shape"):
        twin.step_measured(np.zeros((J + 1, 2)), np.zeros((J + 1, 2)))
    outside = twin.position_m.copy()
    outside[1] = (-50.0, 1e4)
    twin.step_measured(outside, np.zeros((J, 2)))
    assert tuple(twin.position_m[1]) == (0.0, twin.cfg.map_size_m)


def test_measured_fleet_takes_fresh_reports_and_holds_silent_vehicles():
    from feddpr_sim.twin import MeasuredFleet

    fleet = MeasuredFleet(2, deadline_s=1.0)
    world_position = np.array([[10.0, 20.0], [30.0, 40.0]])
    assert fleet.update(0, 5.0, 1.0, 2.0, 3.0, 4.0)
    assert not fleet.update(1, 5.0, np.nan, 0.0, 0.0, 0.0)       # refused, counted
    assert fleet.refused == 1
    position, velocity, fresh = fleet.for_step(world_position, 5.5)
    assert fresh.tolist() == [True, False]
    np.testing.assert_array_equal(position, [[1.0, 2.0], [30.0, 40.0]])   # silent: stays
    np.testing.assert_array_equal(velocity, [[3.0, 4.0], [0.0, 0.0]])
    _, _, fresh = fleet.for_step(world_position, 6.01)               # past the deadline
    assert not fresh.any()
    with pytest.raises(ValueError):
        MeasuredFleet(2, deadline_s=0.0)


def test_reset_at_given_starts_keeps_the_draw_and_clears_the_zones():
    cfg = load_config(overrides={"env.num_uavs": J, "fl.min_clients": J})
    world, drawn = FleetWorld(cfg.env), FleetWorld(cfg.env)
    drawn.reset(9)
    starts = np.full((J, 2), cfg.env.map_size_m / 2)
    world.reset(9, start_m=starts)
    np.testing.assert_array_equal(world.position_m, starts)
    np.testing.assert_array_equal(world.ue_positions_m, drawn.ue_positions_m)
    for row in range(J):
        centres, radii = world.obstacles(row)
        assert (np.hypot(*(centres - starts[row]).T) > radii).all()    # clear of the vehicle
    again = FleetWorld(cfg.env)                                          # without starts:
    np.testing.assert_array_equal(again.reset(9), drawn.observe())      # the same draw as ever
