"""The sim node's lockstep barrier, alone: every rule of when the world steps, with plain time."""

import numpy as np

from feddpr_sim.lockstep import LockstepBarrier

ROWS = np.arange(3)


def answer(barrier, rows, episode=0, step=0, value=0.5):
    rows = np.asarray(rows)
    return barrier.accept(rows, episode, step, np.full((len(rows), 2), value, np.float32))


def test_the_first_episode_waits_for_every_agent_then_for_every_answer():
    barrier = LockstepBarrier(3, lockstep=True, now=0.0)
    barrier.set_alive(np.array([True, True, False]))
    answer(barrier, [0, 1])
    assert barrier.decide() is None                    # UAV 3's agent is not on the graph yet
    back, gone = barrier.set_alive(np.ones(3, bool))
    assert back.size == 0 and gone.size == 0           # arrivals before the start are no news
    assert barrier.decide() is None                    # UAV 3 has not answered
    answer(barrier, [2])
    step = barrier.decide()
    assert step is not None and step.active.tolist() == [True, True, True] and not step.late.size
    np.testing.assert_array_equal(barrier.taken(), np.full((3, 2), 0.5, np.float32))
    assert not barrier.has_action.any() and not barrier.pending.any()   # the next starts empty


def test_past_the_deadline_the_silent_uav_hovers_and_is_named():
    barrier = LockstepBarrier(3, lockstep=True, now=0.0)
    barrier.set_alive(np.ones(3, bool))
    barrier.open(episode=0, step=4, now=10.0)
    answer(barrier, [0, 2], step=4)
    assert not barrier.deadline_passed(step_index=4, now=14.0, deadline_s=5.0)
    assert barrier.decide(deadline_passed=False) is None
    assert barrier.deadline_passed(step_index=4, now=15.5, deadline_s=5.0)
    assert not barrier.deadline_passed(step_index=0, now=1e9, deadline_s=5.0)  # no deadline
    step = barrier.decide(deadline_passed=True)
    assert step.active.tolist() == [True, False, True] and step.late.tolist() == [1]


def test_an_empty_fleet_does_not_race_but_a_controller_of_ones_own_drives_it():
    barrier = LockstepBarrier(3, lockstep=True, now=0.0)
    barrier.set_alive(np.ones(3, bool))
    barrier.decide()                                   # started (every agent was there)
    back, gone = barrier.set_alive(np.zeros(3, bool))
    assert gone.tolist() == [0, 1, 2] and back.size == 0
    assert barrier.decide() is None
    answer(barrier, [1])                               # e.g. `ros2 topic pub` on uav_2/action
    assert barrier.decide().active.tolist() == [False, True, False]


def test_lockstep_takes_only_the_open_step_and_refuses_non_finite_actions():
    barrier = LockstepBarrier(3, lockstep=True, now=0.0)
    barrier.open(episode=2, step=7, now=0.0)
    refused, stale = answer(barrier, ROWS, episode=2, step=6)
    assert stale == "stale step" and not barrier.has_action.any()
    actions = np.array([[np.nan, 0.0], [3.0, -3.0], [0.1, 0.2]], np.float32)
    refused, stale = barrier.accept(ROWS, 2, 7, actions)
    assert stale is None and refused.tolist() == [0]
    assert barrier.has_action.tolist() == [False, True, True]
    np.testing.assert_array_equal(barrier.pending[1], [1.0, -1.0])   # clipped


def test_real_time_holds_each_uavs_last_action_whatever_step_it_names():
    barrier = LockstepBarrier(2, lockstep=False, now=0.0)
    barrier.open(episode=5, step=40, now=0.0)
    refused, stale = answer(barrier, [0], episode=0, step=0, value=0.3)
    assert stale is None and not refused.size
    for _ in range(3):
        np.testing.assert_array_equal(barrier.taken()[0], np.float32([0.3, 0.3]))
    barrier.reset()                                    # a new episode starts hovering
    assert not barrier.taken().any()


def test_a_stall_is_reported_once_per_warning_period_and_names_whom_it_waits_for():
    barrier = LockstepBarrier(3, lockstep=True, now=0.0)
    barrier.set_alive(np.array([True, False, True]))
    assert barrier.stall(now=29.0, warning_s=30.0) is None
    before_start = barrier.stall(now=31.0, warning_s=30.0)
    assert before_start.appearing and before_start.rows.tolist() == [1]
    assert barrier.stall(now=50.0, warning_s=30.0) is None            # not again so soon
    barrier.set_alive(np.ones(3, bool))
    barrier.decide()
    barrier.open(episode=0, step=0, now=100.0)
    answer(barrier, [0])
    silent = barrier.stall(now=131.0, warning_s=30.0)
    assert not silent.appearing and silent.rows.tolist() == [1, 2]
    assert silent.waited_s == 31.0
