"""The robust aggregation rules against their formulas, and against poisoned uploads."""
import numpy as np
import pytest

from feddpr_server.aggregation import (AGGREGATION_RULES, AggregationError, AggregationOptions,
                                       aggregation_rule, krum_scores, weighted_fedavg)
from feddpr_server.attacks import INFLATED_SAMPLES, Poisoning
from feddpr_server.rounds import RoundState
from feddpr_server.schedules import LinearSchedule
from feddpr_core.config import ConfigError, load_config
from feddpr_core.hashing import param_checksum

OPTIONS = AggregationOptions(trim_fraction=0.2, byzantine_clients=1, norm_bound_factor=2.0)


def honest(clients=10, size=50, seed=0):
    """Return theta_global and uploads of clients that trained from it: small, similar updates."""
    rng = np.random.default_rng(seed)
    reference = rng.normal(size=size).astype(np.float32)
    return reference, reference + 0.01 * rng.normal(size=(clients, size)).astype(np.float32)


def test_median_and_trimmed_mean_follow_their_formulas_per_coordinate():
    params = np.array([[1.0, 10.0], [2.0, -5.0], [3.0, 0.0], [4.0, 7.0], [100.0, 1.0]])
    counts = [1, 1, 1, 1, 1]
    np.testing.assert_array_equal(aggregation_rule("median")(params, counts, None, OPTIONS),
                                  np.float32([3.0, 1.0]))
    # C = 5, trim 0.2: one dropped at each end -> mean of (2, 3, 4) and of (0, 1, 7)
    np.testing.assert_allclose(aggregation_rule("trimmed_mean")(params, counts, None, OPTIONS),
                               [3.0, 8.0 / 3.0], rtol=1e-6)
    np.testing.assert_allclose(aggregation_rule("trimmed_mean")(
        params, counts, None, AggregationOptions(trim_fraction=0.0)), params.mean(0), rtol=1e-6)


def test_krum_scores_sum_the_nearest_squared_distances():
    # on a line: 0, 1, 3, 10; C = 4, f = 1 -> each scores its C - f - 2 = 1 nearest neighbour
    points = np.array([[0.0], [1.0], [3.0], [10.0]])
    np.testing.assert_allclose(krum_scores(points, 1), [1.0, 1.0, 4.0, 49.0])
    chosen = aggregation_rule("krum")(points, [1] * 4, None, OPTIONS)
    assert chosen[0] == 0.0                           # ties go to the lower client index
    # multi-Krum averages the C - f = 3 best-scored: 0, 1, 3
    np.testing.assert_allclose(aggregation_rule("multi_krum")(points, [1] * 4, None, OPTIONS),
                               [4.0 / 3.0])
    with pytest.raises(AggregationError, match="more than 2f"):
        krum_scores(points[:3], 1)


def test_norm_bound_shrinks_only_the_updates_above_factor_times_the_median():
    reference = np.zeros(2)
    params = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, 30.0]])   # norms 1, 1, 1, 30
    out = aggregation_rule("norm_bound")(params, [1, 1, 1, 1], reference, OPTIONS)
    # the median norm is 1, so the fourth update is shrunk to norm 2: (0, 2)
    np.testing.assert_allclose(out, [0.0, (1.0 + 2.0) / 4.0], rtol=1e-6)
    small = params[:3]
    np.testing.assert_allclose(aggregation_rule("norm_bound")(small, [1, 2, 1], reference,
                                                              OPTIONS),
                               weighted_fedavg(small, [1, 2, 1]), rtol=1e-6)


@pytest.mark.parametrize("attack", ["sign_flip", "scale"])
def test_two_poisoned_uploads_steer_fedavg_but_not_the_robust_rules(attack):
    reference, params = honest()
    counts = np.full(10, 450)
    poisoning = Poisoning(attack, (9, 10))         # UAVs 9 and 10: rows 8 and 9
    poisoned = np.stack([poisoning.apply(u + 1, params[u], 450)[0] for u in range(10)])
    clean = weighted_fedavg(params, counts)
    honest_spread = np.abs(params - clean).max()
    options = AggregationOptions(trim_fraction=0.2, byzantine_clients=2)
    drift = {name: np.abs(rule(poisoned, counts, reference, options) - clean).max()
             for name, rule in AGGREGATION_RULES.items()}
    assert drift["fedavg"] > 10 * honest_spread
    for name in ("median", "trimmed_mean", "krum", "multi_krum", "norm_bound"):
        assert drift[name] <= 2 * honest_spread, (name, drift[name], honest_spread)


def rounds_for(cfg, params):
    return RoundState.from_config(cfg, params, LinearSchedule(5e-3, 1e-4, 150))


def test_the_server_refuses_more_samples_than_a_client_can_collect_and_uses_its_rule():
    cfg = load_config(overrides={"env.num_uavs": 3, "fl.min_clients": 3, "env.episode_steps": 20,
                                 "fl.local_iterations": 2, "fl.aggregation": "median"})
    reference, params = honest(clients=3)
    state = rounds_for(cfg, reference)
    assert state.max_num_samples == 2 * 1 * 20
    flipped, inflated = Poisoning("inflate_samples", (3,)).apply(3, params[2], 40)
    assert inflated == INFLATED_SAMPLES
    accepted, reason = state.submit(3, 0, inflated, flipped, param_checksum(flipped))
    assert not accepted and reason.startswith("bad_num_samples") and "more than the 40" in reason
    for uav in (1, 2, 3):
        row = params[uav - 1]
        assert state.submit(uav, 0, 40, row, param_checksum(row))[0]
    result = state.close_round()
    np.testing.assert_array_equal(result.global_params, np.median(params, axis=0))


def test_aggregation_settings_are_checked_at_load():
    with pytest.raises(ConfigError, match="fl.aggregation"):
        load_config(overrides={"fl.aggregation": "mean_of_friends"})
    with pytest.raises(ConfigError, match="Krum needs"):
        load_config(overrides={"env.num_uavs": 4, "fl.min_clients": 4,
                               "fl.aggregation": "krum", "fl.byzantine_clients": 1})
    with pytest.raises(ConfigError, match="fl.trim_fraction"):
        load_config(overrides={"fl.trim_fraction": 0.5})


def test_in_process_a_scaled_uav_breaks_fedavg_training_and_the_median_holds(tmp_path):
    from feddpr_server.checkpoint import RunPaths, load_model
    from feddpr_server.trainer import TrainingError, run_training

    small = {"env.num_uavs": 5, "fl.min_clients": 5, "env.episode_steps": 20, "fl.rounds": 2,
             "fl.eval_interval": 2, "env.num_ues": 30}
    attack = Poisoning("scale", (5,))              # the last of the five UAVs
    with pytest.raises(TrainingError, match="non_finite"):
        run_training(load_config(overrides=small), tmp_path / "fedavg", resume=False,
                     poisoning=attack)
    median = {**small, "fl.aggregation": "median"}
    run_training(load_config(overrides=median), tmp_path / "clean", resume=False)
    attacked = run_training(load_config(overrides=median), tmp_path / "attacked", resume=False,
                            poisoning=attack)
    assert attacked["complete"] and attacked["refused_uploads"] == []
    # the attacker moved the median model by far less than a x1000 upload moves the mean
    theta = {name: load_model(RunPaths(tmp_path / name).global_model())[0]
             for name in ("clean", "attacked")}
    shift = np.linalg.norm(theta["attacked"] - theta["clean"]) / np.linalg.norm(theta["clean"])
    assert shift < 0.05, shift
