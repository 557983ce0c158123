"""How sure a UIF cell is: distribution-free statistics of N independent draws.

- ``quantile_ci``: a confidence interval for a quantile from two order statistics; it holds
  for any distribution (continuous or not), because the count of draws below the true
  quantile is binomial (n, q).
- ``clopper_pearson``: the exact (conservative) binomial interval of a pass fraction.
- ``certificate_eps`` / ``certificate_n``: if all N draws pass at a gain chosen as the largest
  per-draw threshold (one decision variable), then P(fail) <= eps with confidence 1 - beta
  whenever (1 - eps)^N <= beta, i.e. N >= ln(1/beta) / ln(1/(1 - eps)) (the scenario
  bound with one support constraint; also the plain bound for a gain fixed in advance).
- ``kendall_tau``: rank agreement of two orderings (tau-b, ties allowed).
"""
from __future__ import annotations

import math

import numpy as np
from scipy import stats as _st

from . import defaults as D


def order_ci_indices(n: int, q: float, level: float = 0.95) -> tuple[int | None, int | None]:
    """1-based order indices (l, u) with P(X_(l) <= xi_q <= X_(u)) >= level (equal tails).

    l is the largest index with P(Binom(n, q) <= l - 1) <= (1 - level)/2, u the smallest with
    P(Binom(n, q) <= u - 1) >= 1 - (1 - level)/2; None where no order statistic is far
    enough out (the bound is then the support's end: n too small for this q and level)."""
    if n < 1 or not 0 < q < 1 or not 0 < level < 1:
        raise ValueError(f"need n >= 1, 0 < q < 1, 0 < level < 1; got n={n}, q={q}, level={level}")
    a = (1.0 - level) / 2.0
    cdf = _st.binom.cdf(np.arange(n + 1), n, q)  # cdf[k] = P(B <= k)
    low = np.nonzero(cdf[:n] <= a)[0]  # l - 1 = k with P(B <= k) <= a, l in 1..n
    high = np.nonzero(cdf[:n] >= 1.0 - a)[0]  # u - 1 = k with P(B <= k) >= 1 - a
    l_idx = int(low[-1]) + 1 if len(low) else None
    u_idx = int(high[0]) + 1 if len(high) else None
    return l_idx, u_idx


def quantile_ci(x, q: float, level: float = 0.95, lower_end: float = -math.inf,
                upper_end: float = math.inf) -> tuple[float, float, float]:
    """(estimate, lo, hi) for the q-quantile of the distribution that drew ``x``.

    The estimate is the order statistic X_(ceil(n q)) (no interpolation, so +inf values,
    e.g. unreachable draws, are ranked as the largest); lo and hi are the order statistics
    of ``order_ci_indices``, or ``lower_end`` / ``upper_end`` where n is too small."""
    x = np.sort(np.asarray(x, dtype=float))
    if np.isnan(x).any():
        raise ValueError("quantile_ci: NaN in the sample (rank unreachable draws as +inf)")
    n = len(x)
    if n == 0:
        return math.nan, math.nan, math.nan
    est = float(x[max(math.ceil(n * q), 1) - 1])
    l_idx, u_idx = order_ci_indices(n, q, level)
    lo = float(x[l_idx - 1]) if l_idx is not None else lower_end
    hi = float(x[u_idx - 1]) if u_idx is not None else upper_end
    return est, lo, hi


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact two-sided interval (lo, hi) of a binomial proportion with k successes of n:
    P(Binom(n, lo) >= k) = (1 - level)/2 and P(Binom(n, hi) <= k) = (1 - level)/2."""
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"clopper_pearson: need 0 <= k <= n, n >= 1; got k={k}, n={n}")
    a = (1.0 - level) / 2.0
    lo = 0.0 if k == 0 else float(_st.beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(_st.beta.ppf(1.0 - a, k + 1, n - k))
    return lo, hi


def certificate_eps(n: int, beta: float = D.BISECT["beta"]) -> float:
    """The smallest eps with N >= ln(1/beta) / ln(1/(1 - eps)): eps = 1 - beta^(1/N)."""
    if n < 1 or not 0 < beta < 1:
        raise ValueError(f"certificate_eps: need n >= 1 and 0 < beta < 1; got n={n}, beta={beta}")
    return float(-math.expm1(math.log(beta) / n))


def certificate_n(eps: float, beta: float = D.BISECT["beta"]) -> int:
    """Draws needed for the certificate: N = ceil(ln(1/beta) / ln(1/(1 - eps)))."""
    if not 0 < eps < 1 or not 0 < beta < 1:
        raise ValueError(f"certificate_n: need 0 < eps < 1 and 0 < beta < 1; got eps={eps}, beta={beta}")
    return int(math.ceil(math.log(beta) / math.log1p(-eps) * (1 - 1e-9)))  # no float round-up of an exact N


def kendall_tau(a, b) -> float:
    """Kendall's tau-b between two scorings of the same items (+inf allowed; NaN if either is constant)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    keep = ~(np.isnan(a) | np.isnan(b))
    if keep.sum() < 2:
        return math.nan
    ra, rb = _st.rankdata(a[keep]), _st.rankdata(b[keep])
    if np.all(ra == ra[0]) or np.all(rb == rb[0]):
        return math.nan
    return float(_st.kendalltau(ra, rb).statistic)
