"""Issue 12: the statistics of a UIF cell, on synthetic cells with known answers."""
import math

import numpy as np
import pytest
from scipy import stats as st

from omnijax import stats

REPS = 4000


def coverage(sampler, n, q, true_quantile, level=0.95, shrink=0):
    """Fraction of REPS synthetic cells whose order-statistic interval holds the true quantile;
    ``shrink`` moves both ends inward by that many order statistics (a deliberately wrong interval)."""
    rng = np.random.default_rng(12)
    x = np.sort(sampler(rng, (REPS, n)), axis=1)
    l_idx, u_idx = stats.order_ci_indices(n, q, level)
    lo = x[:, l_idx - 1 + shrink] if l_idx is not None else np.full(REPS, -np.inf)
    hi = x[:, u_idx - 1 - shrink] if u_idx is not None else np.full(REPS, np.inf)
    return float(np.mean((lo <= true_quantile) & (true_quantile <= hi)))


LOGNORMAL = (lambda rng, size: rng.lognormal(1.0, 0.8, size), lambda q: math.exp(1.0 + 0.8 * st.norm.ppf(q)))
# A kappa*-like cell: 40 % of the draws pass at kappa_o = 1 (a tie), the rest above it, 5 % unreachable (+inf).
def _tied(rng, size):
    u = rng.random(size)
    return np.where(u < 0.4, 1.0, np.where(u > 0.95, np.inf, 1.0 + rng.exponential(3.0, size)))


TIED = (_tied, lambda q: 1.0 if q <= 0.4 else (math.inf if q > 0.95 else 1.0 + st.expon.ppf((q - 0.4) / 0.55,
                                                                                           scale=3.0)))


@pytest.mark.parametrize("dist", [LOGNORMAL, TIED], ids=["lognormal", "tied_with_unreachable"])
@pytest.mark.parametrize("n, q", [(256, 0.5), (256, 0.95), (60, 0.5), (60, 0.95)])
def test_order_statistic_interval_coverage(dist, n, q):
    sampler, quantile = dist
    got = coverage(sampler, n, q, quantile(q))
    assert got >= 0.93, f"coverage {got:.3f} of the nominal 95 % interval for q={q}, n={n}"


def test_coverage_check_can_fail():
    """The same check rejects an interval two order statistics too narrow on each side."""
    sampler, quantile = LOGNORMAL
    assert coverage(sampler, 256, 0.5, quantile(0.5), shrink=2) < 0.93


def test_order_indices_exact_coverage_and_small_n():
    for n, q in ((256, 0.5), (256, 0.95), (30, 0.5)):
        l_idx, u_idx = stats.order_ci_indices(n, q)
        exact = st.binom.cdf(u_idx - 1, n, q) - st.binom.cdf(l_idx - 1, n, q)
        assert exact >= 0.95
        # the equal-tailed choice: one order statistic further in breaks a tail
        assert st.binom.cdf(l_idx, n, q) > 0.025 and st.binom.cdf(u_idx - 2, n, q) < 0.975
    assert stats.order_ci_indices(50, 0.95)[1] is None  # 50 draws cannot bound a p95 from above
    est, lo, hi = stats.quantile_ci(np.arange(1.0, 51.0), 0.95, lower_end=1.0)
    assert est == 48.0 and hi == math.inf and lo < est
    est, lo, hi = stats.quantile_ci([1.0, 1.0, np.inf, np.inf, np.inf], 0.5, lower_end=1.0)
    assert est == math.inf and lo == 1.0 and hi == math.inf


@pytest.mark.parametrize("k, n", [(0, 10), (3, 10), (10, 10), (5, 20), (128, 256), (250, 256), (256, 256)])
def test_clopper_pearson_against_exact_binomial(k, n):
    lo, hi = stats.clopper_pearson(k, n)
    if k > 0:  # P(X >= k | lo) = 2.5 %
        assert st.binom.sf(k - 1, n, lo) == pytest.approx(0.025, rel=1e-6)
    else:
        assert lo == 0.0
    if k < n:  # P(X <= k | hi) = 2.5 %
        assert st.binom.cdf(k, n, hi) == pytest.approx(0.025, rel=1e-6)
    else:
        assert hi == 1.0
    assert lo <= k / n <= hi


def test_clopper_pearson_closed_forms():
    assert stats.clopper_pearson(0, 20)[1] == pytest.approx(1 - 0.025 ** (1 / 20), rel=1e-9)
    assert stats.clopper_pearson(256, 256)[0] == pytest.approx(0.025 ** (1 / 256), rel=1e-9)
    lo, hi = stats.clopper_pearson(5, 20)  # textbook: 0.0866, 0.4910
    assert (round(lo, 4), round(hi, 4)) == (0.0866, 0.4910)


def test_certificate_eps_formula():
    eps = stats.certificate_eps(256, 1e-6)
    assert eps == pytest.approx(1 - 1e-6 ** (1 / 256), rel=1e-12)
    assert eps == pytest.approx(0.0525365, abs=1e-7)  # 5.25 % for the UIF table's 256 draws
    for n in (1, 59, 256, 1000):
        e = stats.certificate_eps(n, 1e-6)
        assert (1 - e) ** n == pytest.approx(1e-6, rel=1e-9)
        assert stats.certificate_n(e, 1e-6) == n  # N >= ln(1/beta) / ln(1/(1 - eps)), tight
        assert math.log(1 / 1e-6) / math.log(1 / (1 - e)) == pytest.approx(n, rel=1e-9)
    assert stats.certificate_n(0.05, 0.05) == 59  # the classic 59-draw rule


def test_certificate_holds_over_synthetic_cells():
    """kappa_cert = max of N thresholds: P(true fail fraction at kappa_cert > eps) <= beta."""
    rng = np.random.default_rng(3)
    n, beta, reps = 50, 0.1, 20000
    eps = stats.certificate_eps(n, beta)
    thresholds = rng.lognormal(0.0, 1.0, (reps, n))
    fail = st.lognorm.sf(thresholds.max(axis=1), 1.0)  # true P(threshold > kappa_cert)
    rate = np.mean(fail > eps)
    assert rate <= beta + 3 * math.sqrt(beta * (1 - beta) / reps), rate
    assert rate >= beta - 3 * math.sqrt(beta * (1 - beta) / reps)  # the bound is tight for continuous thresholds


def test_kendall_tau():
    assert stats.kendall_tau([1, 2, 3, 4], [10, 20, 30, np.inf]) == pytest.approx(1.0)
    assert stats.kendall_tau([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert stats.kendall_tau([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(st.kendalltau([1, 2, 3, 4],
                                                                                        [1, 3, 2, 4]).statistic)
    assert math.isnan(stats.kendall_tau([1, 1, 1], [1, 2, 3]))
