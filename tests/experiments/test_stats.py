"""feddpr_stats against hand-computed values and an independent numeric integration."""
import math

import numpy as np
import pytest

import feddpr_stats as st


def t_pdf(x, df):
    c = math.exp(math.lgamma((df + 1) / 2) - math.lgamma(df / 2)) / math.sqrt(df * math.pi)
    return c * (1 + x * x / df) ** (-(df + 1) / 2)


@pytest.mark.parametrize("df", sorted(st.T_975))
def test_t_quantile_matches_printed_table(df):
    assert st.t_quantile(0.975, df) == pytest.approx(st.T_975[df], abs=6e-4)


def test_t_quantile_other_levels_and_limits():
    assert st.t_quantile(0.995, 3) == pytest.approx(5.841, abs=1e-3)
    assert st.t_quantile(0.95, 10) == pytest.approx(1.812, abs=1e-3)
    assert st.t_quantile(0.975, 10_000) == pytest.approx(1.960, abs=1e-3)
    assert st.t_quantile(0.025, 5) == pytest.approx(-2.571, abs=1e-3)
    assert st.t_quantile(0.5, 4) == 0.0
    with pytest.raises(ValueError):
        st.t_quantile(1.0, 3)


def test_t_cdf_exact_cases_and_integration():
    assert st.t_cdf(0.0, 7) == pytest.approx(0.5)
    assert st.t_cdf(1.0, 1) == pytest.approx(0.75, abs=1e-12)       # Cauchy: 1/2 + atan(1)/pi
    assert st.t_cdf(-1.0, 1) == pytest.approx(0.25, abs=1e-12)
    x = np.linspace(0.0, 2.3, 20001)
    area = np.trapezoid([t_pdf(v, 4) for v in x], x)
    assert st.t_cdf(2.3, 4) == pytest.approx(0.5 + area, abs=1e-7)


def test_mean_ci_hand_computed():
    ci = st.mean_ci([1, 2, 3, 4, 5])
    half = 2.776445 * math.sqrt(2.5) / math.sqrt(5)
    assert (ci.n, ci.mean) == (5, 3.0)
    assert ci.std == pytest.approx(math.sqrt(2.5))
    assert ci.lo == pytest.approx(3 - half, abs=1e-5)
    assert ci.hi == pytest.approx(3 + half, abs=1e-5)
    one = st.mean_ci([4.0, float("nan"), None])
    assert one.n == 1 and one.mean == 4.0 and math.isnan(one.lo)
    assert st.mean_ci([]).n == 0


def test_paired_test_hand_computed():
    a = {0: 5.0, 1: 7.0, 2: 6.0, 3: 9.0, 9: 100.0}   # seed 9 has no partner: dropped
    b = {0: 4.0, 1: 5.0, 2: 5.0, 3: 6.0, 7: -3.0}
    r = st.paired_test(a, b)
    sd = math.sqrt(2.75 / 3)                          # d = 1, 2, 1, 3
    assert r.n == 4 and r.seeds == (0, 1, 2, 3)
    assert r.mean_diff == pytest.approx(1.75)
    assert r.t == pytest.approx(1.75 / (sd / 2))
    half = 3.182446 * sd / 2
    assert (r.ci.lo, r.ci.hi) == (pytest.approx(1.75 - half, abs=1e-5),
                                  pytest.approx(1.75 + half, abs=1e-5))
    x = np.linspace(0.0, r.t, 40001)
    p = 2 * (0.5 - np.trapezoid([t_pdf(v, 3) for v in x], x))
    assert r.p_t == pytest.approx(p, abs=1e-6)
    # all four differences positive: only all-plus / all-minus flips are as extreme -> 2/16
    assert r.p_perm == pytest.approx(2 / 16)
    assert r.mean_a == pytest.approx(6.75) and r.rel_diff == pytest.approx(1.75 / 5.0)


def test_paired_test_degenerate():
    same = st.paired_test({0: 1.0, 1: 2.0}, {0: 1.0, 1: 2.0})
    assert same.mean_diff == 0 and same.p_t == 1.0
    shifted = st.paired_test({0: 2.0, 1: 3.0}, {0: 1.0, 1: 2.0})
    assert shifted.t == math.inf and shifted.p_t == 0.0
    lonely = st.paired_test({0: 1.0}, {0: 0.0})
    assert lonely.n == 1 and math.isnan(lonely.p_t)


def test_sign_flip_monte_carlo_for_many_pairs():
    d = np.r_[np.full(20, 1.0), np.full(20, -1.0)]
    assert st.sign_flip_p(d) == pytest.approx(1.0)
    assert st.sign_flip_p(np.full(20, 1.0)) < 0.001


def test_verdicts():
    assert st.band_verdict(10.8, 12.0, 10.53, 12.87) == st.HOLDS
    assert st.band_verdict(5.0, 9.0, 10.53, 12.87) == st.FAILS
    assert st.band_verdict(9.0, 11.0, 10.53, 12.87) == st.INCONCLUSIVE
    assert st.band_verdict(math.nan, math.nan, 0, 1) == st.INCONCLUSIVE
    assert st.direction_verdict(0.1, 0.5, +1) == st.HOLDS
    assert st.direction_verdict(-0.5, -0.1, +1) == st.FAILS
    assert st.direction_verdict(-0.1, 0.5, +1) == st.INCONCLUSIVE
    assert st.direction_verdict(-0.5, -0.1, -1) == st.HOLDS
    assert st.direction_verdict(-0.3, 0.2, +1, margin=0.4) == st.HOLDS   # "comparable"
    assert st.combine_verdicts([st.HOLDS, st.HOLDS]) == st.HOLDS
    assert st.combine_verdicts([st.HOLDS, st.INCONCLUSIVE]) == st.INCONCLUSIVE
    assert st.combine_verdicts([st.HOLDS, st.FAILS, st.INCONCLUSIVE]) == st.FAILS


def test_holm_adjusts_by_rank_keeps_order_and_skips_nan():
    # hand-computed: sorted 0.01, 0.02, 0.04, 0.30 of m = 4 -> 0.04, 0.06, 0.08, 0.30
    adjusted = st.holm([0.04, 0.30, 0.01, math.nan, 0.02])
    assert adjusted[2] == pytest.approx(0.04) and adjusted[4] == pytest.approx(0.06)
    assert adjusted[0] == pytest.approx(0.08) and adjusted[1] == pytest.approx(0.30)
    assert math.isnan(adjusted[3])
    assert st.holm([0.5, 0.6]) == [pytest.approx(1.0), pytest.approx(1.0)]   # capped at 1
    assert st.holm([0.03, 0.02]) == [pytest.approx(0.04), pytest.approx(0.04)]  # monotone


def test_smallest_sign_flip_p_is_what_the_exact_test_reaches():
    assert st.smallest_sign_flip_p(5) == 0.0625
    assert st.sign_flip_p(np.array([1.0, 2.0, 3.0, 4.0, 5.0])) == st.smallest_sign_flip_p(5)


def test_tost_says_equivalent_only_when_the_90_percent_ci_lies_inside_the_margin():
    a = {s: 10.0 + d for s, d in enumerate([0.05, -0.04, 0.02, -0.01, 0.03])}
    b = {s: 10.0 for s in range(5)}
    test = st.paired_test(a, b)
    # hand: mean 0.01, sd 0.0354, se 0.0158, df 4; t_0.95,4 = 2.1318 -> 90% CI [-0.024, 0.044]
    assert st.tost_p(test, 0.05) < 0.05
    assert st.tost_p(test, 0.04) > 0.05
    half = 2.1318 * test.ci.std / math.sqrt(5)
    for margin in (0.03, 0.045, 0.06):
        inside = -margin < test.mean_diff - half and test.mean_diff + half < margin
        assert (st.tost_p(test, margin) < 0.05) == inside
    # the larger one-sided p is the upper side's (the mean is nearer +margin), by hand
    se = test.ci.std / math.sqrt(5)
    assert st.tost_p(test, 0.05) == pytest.approx(st.t_cdf((0.01 - 0.05) / se, 4), rel=1e-9)
    assert math.isnan(st.tost_p(st.paired_test({0: 1.0}, {0: 2.0}), 0.1))
