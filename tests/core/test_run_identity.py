"""One run, one server: which run's messages a node takes (issue 21, point 3)."""
import yaml

from feddpr_core.run_identity import (RunFollower, is_run_id, new_run_id, ros_argument,
                                      run_id_problem)

OURS, THEIRS = "0123456789abcdef", "fedcba9876543210"


def test_a_named_run_is_followed_and_no_other():
    follower = RunFollower(OURS)
    assert follower.follows(OURS)
    assert not follower.follows(THEIRS)
    assert not follower.follows("")          # a status that does not say whose it is
    assert follower.run_id == OURS


def test_without_a_name_the_first_run_heard_is_followed_for_good():
    follower = RunFollower()
    assert follower.follows("")              # nothing followed yet: a server that does not say
    assert follower.follows(THEIRS)
    assert follower.run_id == THEIRS
    assert not follower.follows(OURS)
    assert not follower.follows("")


def test_observations_without_a_run_id_do_not_contradict_nor_pin():
    follower = RunFollower()
    assert not follower.contradicts(OURS)    # not following anything yet
    assert follower.run_id == ""
    follower.follows(OURS)
    assert not follower.contradicts("")      # a sim that has not heard its server yet
    assert not follower.contradicts(OURS)
    assert follower.contradicts(THEIRS)


def test_a_foreign_run_is_said_once():
    follower = RunFollower(OURS)
    first = follower.refusal(THEIRS, "round_status")
    assert THEIRS in first and OURS in first
    assert follower.refusal(THEIRS, "model replies") == ""
    assert follower.refusal("", "round_status") != ""


def test_run_ids_are_16_hex_digits_and_survive_ros_argument_parsing():
    for _ in range(20):
        assert is_run_id(new_run_id())
    assert run_id_problem("") is None and run_id_problem(OURS) is None
    for bad in ("0123", OURS.upper(), OURS + "0", 12345):
        assert "not a run id" in run_id_problem(bad)
    # -p values are YAML: an all-digit id must stay a string
    all_digits = "0123456789012345"
    name, value = ros_argument(all_digits).split(":=", 1)
    assert name == "run_id" and yaml.safe_load(value) == all_digits
