"""Small-sample statistics for the reproduction.

- ``t_cdf`` / ``t_quantile``: the Student-t distribution, from scipy.stats; ``T_975`` is a
  printed table for df 1..30 that the tests check them against.
- ``mean_ci``: mean and t-based confidence interval of values across seeds.
- ``paired_test``: difference a - b paired by seed: mean, CI, paired t-test and an exact (or
  Monte-Carlo) sign-flip permutation test.
- ``band_verdict`` / ``direction_verdict``: the three-way reading of a CI against a claim
  (holds / does not hold / inconclusive) used by the report.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import scipy.stats

HOLDS = "holds"
FAILS = "does not hold"
INCONCLUSIVE = "inconclusive"

# Two-sided 95% critical values t_{0.975, df} (standard printed table), df = 1..30.
T_975 = {
    1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306,
    9: 2.262, 10: 2.228, 11: 2.201, 12: 2.179, 13: 2.160, 14: 2.145, 15: 2.131, 16: 2.120,
    17: 2.110, 18: 2.101, 19: 2.093, 20: 2.086, 21: 2.080, 22: 2.074, 23: 2.069, 24: 2.064,
    25: 2.060, 26: 2.056, 27: 2.052, 28: 2.048, 29: 2.045, 30: 2.042,
}


def t_cdf(t: float, df: float) -> float:
    """P(T <= t) for Student's t with ``df`` degrees of freedom (scipy.stats)."""
    if df <= 0:
        raise ValueError(f"degrees of freedom must be > 0, got {df}")
    return float(scipy.stats.t.cdf(t, df))


def t_quantile(p: float, df: float) -> float:
    """Inverse of ``t_cdf`` (scipy.stats)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {p}")
    return float(scipy.stats.t.ppf(p, df))


@dataclass(frozen=True)
class MeanCI:
    n: int
    mean: float
    std: float           # sample standard deviation (ddof=1); nan for n < 2
    lo: float            # CI bounds; nan for n < 2
    hi: float
    level: float = 0.95

    @property
    def half_width(self) -> float:
        return (self.hi - self.lo) / 2.0


def _finite(values: Sequence[float]) -> np.ndarray:
    arr = np.asarray([np.nan if v is None else v for v in values], dtype=np.float64).ravel()
    return arr[np.isfinite(arr)]


def mean_ci(values: Sequence[float], level: float = 0.95) -> MeanCI:
    """Mean and t-interval over the finite values (seeds); NaN bounds with fewer than 2."""
    x = _finite(values)
    n = int(x.size)
    if n == 0:
        return MeanCI(0, math.nan, math.nan, math.nan, math.nan, level)
    mean = float(x.mean())
    if n < 2:
        return MeanCI(1, mean, math.nan, math.nan, math.nan, level)
    std = float(x.std(ddof=1))
    half = t_quantile(0.5 + level / 2.0, n - 1) * std / math.sqrt(n)
    return MeanCI(n, mean, std, mean - half, mean + half, level)


@dataclass(frozen=True)
class PairedResult:
    n: int                 # number of seeds present in both groups
    seeds: tuple
    mean_diff: float       # mean of a - b
    ci: MeanCI             # CI of the mean difference
    t: float
    p_t: float             # two-sided paired t-test
    p_perm: float          # two-sided sign-flip permutation test
    mean_a: float
    mean_b: float

    @property
    def rel_diff(self) -> float:
        """(mean a - mean b) / |mean b|."""
        return self.mean_diff / abs(self.mean_b) if self.mean_b else math.nan


def sign_flip_p(diffs: np.ndarray, max_exact: int = 16, draws: int = 20000,
                seed: int = 0) -> float:
    """Two-sided p of |mean(d)| under random sign flips (exact up to ``max_exact`` pairs)."""
    d = np.asarray(diffs, dtype=np.float64)
    n = d.size
    if n == 0:
        return math.nan
    observed = abs(d.mean())
    if n <= max_exact:
        signs = np.array(list(itertools.product((1.0, -1.0), repeat=n)))
    else:
        rng = np.random.default_rng(seed)
        signs = rng.choice((1.0, -1.0), size=(draws, n))
    stats = np.abs(signs @ d) / n
    # tolerance: flips equal to the observed value up to rounding count as "as extreme"
    return float(np.mean(stats >= observed - 1e-12 * max(1.0, observed)))


def smallest_sign_flip_p(n: int) -> float:
    """Return the smallest two-sided p an exact sign-flip test of n pairs can give.

    That is 2 / 2^n (all differences of one sign). With 5 seeds it is 0.0625, so no claim
    reaches 0.05 by it.
    """
    return 2.0 / 2.0 ** n if n > 0 else math.nan


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjustment of a family of p-values.

    NaN entries are left out of the family and stay NaN. The k-th smallest of m becomes max
    over j <= k of (m - j + 1) p_(j), capped at 1. It controls the family-wise error rate at
    any dependence between the tests.
    """
    finite = sorted((p, i) for i, p in enumerate(p_values) if p is not None and math.isfinite(p))
    m, adjusted, running = len(finite), [math.nan] * len(p_values), 0.0
    for rank, (p, i) in enumerate(finite):
        running = max(running, min(1.0, (m - rank) * p))
        adjusted[i] = running
    return adjusted


def paired_test(a: Mapping[int, float], b: Mapping[int, float], level: float = 0.95
                ) -> PairedResult:
    """Test ``a`` against ``b`` (seed -> value) on the seeds present (and finite) in both."""
    seeds = tuple(sorted(s for s in a if s in b and a[s] is not None and b[s] is not None
                         and math.isfinite(a[s]) and math.isfinite(b[s])))
    va = np.array([a[s] for s in seeds], dtype=np.float64)
    vb = np.array([b[s] for s in seeds], dtype=np.float64)
    d = va - vb
    ci = mean_ci(d, level)
    n = len(seeds)
    if n < 2:
        t, p_t = math.nan, math.nan
    elif ci.std == 0.0:
        t = math.copysign(math.inf, ci.mean) if ci.mean != 0 else 0.0
        p_t = 0.0 if ci.mean != 0 else 1.0
    else:
        t = ci.mean / (ci.std / math.sqrt(n))
        p_t = 2.0 * (1.0 - t_cdf(abs(t), n - 1))
    return PairedResult(n, seeds, ci.mean, ci, t, p_t, sign_flip_p(d) if n else math.nan,
                        float(va.mean()) if n else math.nan, float(vb.mean()) if n else math.nan)


def tost_p(test: PairedResult, margin: float) -> float:
    """Two one-sided t-tests of equivalence for a paired result (Schuirmann 1987).

    The p-value of "the mean difference lies outside [-margin, +margin]", the larger of the
    two one-sided p's. Below 0.05 the 90% CI of the difference lies inside the margin, and
    "no difference" may be said at that margin; NaN with fewer than 2 pairs.
    """
    if test.n < 2 or not margin > 0:
        return math.nan
    se = test.ci.std / math.sqrt(test.n)
    if se == 0.0:
        return 0.0 if abs(test.mean_diff) < margin else 1.0
    df = test.n - 1
    p_lower = 1.0 - t_cdf((test.mean_diff + margin) / se, df)   # H0: diff <= -margin
    p_upper = t_cdf((test.mean_diff - margin) / se, df)         # H0: diff >= +margin
    return max(p_lower, p_upper)


def band_verdict(lo: float, hi: float, band_lo: float, band_hi: float) -> str:
    """Read a claim 'the value lies in [band_lo, band_hi]' against our CI [lo, hi].

    CI inside the band -> holds; CI disjoint from it -> does not hold; else inconclusive.
    """
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return INCONCLUSIVE
    if band_lo <= lo and hi <= band_hi:
        return HOLDS
    if hi < band_lo or lo > band_hi:
        return FAILS
    return INCONCLUSIVE


def direction_verdict(lo: float, hi: float, direction: int, margin: float = 0.0) -> str:
    """Read a claim 'x > -margin' (direction +1) or 'x < margin' (direction -1) against a CI.

    The CI is that of x: holds if the whole CI satisfies it, does not hold if the whole CI
    violates the strict claim 'x > 0' / 'x < 0' by more than the margin, inconclusive
    otherwise.
    """
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return INCONCLUSIVE
    if direction > 0:
        if lo > -margin:
            return HOLDS
        if hi < -margin:
            return FAILS
    else:
        if hi < margin:
            return HOLDS
        if lo > margin:
            return FAILS
    return INCONCLUSIVE


def combine_verdicts(verdicts: Sequence[str]) -> str:
    """All parts must hold; any part failing fails the claim."""
    if not verdicts:
        return INCONCLUSIVE
    if any(v == FAILS for v in verdicts):
        return FAILS
    if all(v == HOLDS for v in verdicts):
        return HOLDS
    return INCONCLUSIVE
