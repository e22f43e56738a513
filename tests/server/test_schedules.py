"""mu_global schedules: eq. (16), constant, and the variance-adaptive rule."""
import numpy as np
import pytest

from feddpr_server.schedules import (ConstantSchedule, LinearSchedule, ScheduleError,
                                     VarianceAdaptiveSchedule, available_schedules,
                                     make_schedule, register_schedule)
from feddpr_core.config import ConfigError, MethodConfig, load_config


def test_linear_is_eq_16_with_paper_values():
    s = make_schedule(load_config().method)
    assert isinstance(s, LinearSchedule)
    assert s.mu_global(0) == pytest.approx(5e-3)
    assert s.mu_global(75) == pytest.approx(5e-3 + 0.5 * (1e-4 - 5e-3))
    assert s.mu_global(150) == s.mu_global(299) == 1e-4   # exactly mu_final
    assert s.mu_global(0) == 5e-3
    values = [s.mu_global(r) for r in range(200)]
    assert all(a >= b for a, b in zip(values, values[1:]))


def test_constant_and_registry_match_config_names():
    cfg = load_config(overrides=["method.mu_global_schedule=constant"])
    s = make_schedule(cfg.method)
    assert isinstance(s, ConstantSchedule) and s.mu_global(0) == s.mu_global(299) == 5e-3
    assert set(available_schedules()) >= set(MethodConfig.MU_GLOBAL_SCHEDULES)


def test_unknown_schedule_rejected_by_config_and_registry():
    with pytest.raises(ConfigError, match="mu_global_schedule"):
        load_config(overrides=["method.mu_global_schedule=cosine"])

    class Fake:
        mu_global_schedule = "cosine"

    with pytest.raises(ScheduleError, match="unknown mu_global schedule 'cosine'"):
        make_schedule(Fake())
    with pytest.raises(ScheduleError, match="already registered"):
        register_schedule("linear", lambda m: None)


def test_negative_round_rejected():
    with pytest.raises(ScheduleError):
        LinearSchedule(1.0, 0.0, 10).mu_global(-1)


def _clients(spread_scale, rng, c=4, p=50):
    base = rng.normal(size=p)
    return (base + spread_scale * rng.normal(size=(c, p))).astype(np.float32)


def test_variance_adaptive_follows_spread_within_bounds():
    rng = np.random.default_rng(1)
    s = VarianceAdaptiveSchedule(5e-3, 1e-4, ema_decay=0.0)  # no smoothing: direct ratio
    counts = np.array([10, 20, 30, 40])
    assert s.mu_global(0) == 5e-3
    s.observe_round(_clients(1.0, rng), counts)
    assert s.mu_global(1) == pytest.approx(5e-3)          # reference round
    s.observe_round(_clients(0.5, rng), counts)
    assert 5e-4 < s.mu_global(2) < 2.5e-3                 # ~ quarter of the variance
    s.observe_round(_clients(1e-4, rng), counts)
    assert s.mu_global(3) == pytest.approx(1e-4)          # floor mu_final
    s.observe_round(_clients(3.0, rng), counts)
    assert s.mu_global(4) == pytest.approx(5e-3)          # ceiling mu_init
    # past decisions are kept; undecided rounds get the latest
    assert s.mu_global(0) == 5e-3 and s.mu_global(99) == s.mu_global(4)


def test_variance_adaptive_ema_smooths_a_single_outlier():
    rng = np.random.default_rng(2)
    counts = np.ones(4)
    raw = VarianceAdaptiveSchedule(1.0, 0.0, ema_decay=0.0)
    smooth = VarianceAdaptiveSchedule(1.0, 0.0, ema_decay=0.8)
    for scale in (1.0, 1.0, 0.1):
        clients = _clients(scale, rng)
        raw.observe_round(clients, counts)
        smooth.observe_round(clients, counts)
    assert raw.mu_global(3) < 0.05
    assert smooth.mu_global(3) > 0.75


def test_variance_adaptive_identical_clients_keep_mu_init():
    s = VarianceAdaptiveSchedule(5e-3, 1e-4, 0.5)
    for _ in range(3):
        s.observe_round(np.ones((2, 8), dtype=np.float32), [1, 1])
    assert s.mu_global(3) == 5e-3


def test_state_dict_round_trip_replays_identically():
    rng = np.random.default_rng(3)
    rounds = [_clients(scale, rng) for scale in (1.0, 0.7, 0.4, 0.2)]
    full = VarianceAdaptiveSchedule(5e-3, 1e-4, 0.8)
    for c in rounds:
        full.observe_round(c, np.ones(4))
    part = VarianceAdaptiveSchedule(5e-3, 1e-4, 0.8)
    for c in rounds[:2]:
        part.observe_round(c, np.ones(4))
    resumed = VarianceAdaptiveSchedule(5e-3, 1e-4, 0.8)
    resumed.load_state_dict(part.state_dict())
    for c in rounds[2:]:
        resumed.observe_round(c, np.ones(4))
    assert [resumed.mu_global(r) for r in range(6)] == [full.mu_global(r) for r in range(6)]
    with pytest.raises(ScheduleError, match="cannot be loaded"):
        LinearSchedule(1, 0, 1).load_state_dict(full.state_dict())


def test_variance_adaptive_config_validation():
    with pytest.raises(ConfigError, match="mu_global_spread_ema"):
        load_config(overrides=["method.mu_global_spread_ema=1.0"])
    with pytest.raises(ConfigError, match="mu_global_final"):
        load_config(overrides=["method.mu_global_schedule=variance_adaptive",
                               "method.mu_global_final=0.01"])
    cfg = load_config(overrides=["method.mu_global_schedule=variance_adaptive"])
    assert isinstance(make_schedule(cfg.method), VarianceAdaptiveSchedule)
