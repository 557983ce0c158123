"""Issue 39: the signed margin of the pass criterion, and kappa* by a safeguarded root finder on it."""
from pathlib import Path

import numpy as np
import pytest

from omnijax import bisect

CRIT = bisect.PassCriterion()
BASE = dict(settling_time=np.array([2.0]), rms_pos=np.array([0.004]), max_pos=np.array([0.01]),
            rms_att_deg=np.array([0.2]), max_att_deg=np.array([0.6]), status=np.array([0]))


def rows(n, rng):
    """Results scattered around the criterion's bounds, with exact ties, NaN, inf and failed draws."""
    bound = {c: BASE[c][0] + getattr(CRIT, f) for f, c in bisect.RELATIVE.items()}
    res = {c: bound[c] * rng.choice([0.5, 0.99, 1.0, 1.01, 2.0], n) for c in bound}
    res["rms_pos"][:5] = bound["rms_pos"]  # exactly at the bound: passes
    res["max_pos"][5] = np.nan
    res["settling_time"][6] = np.inf
    res["status"] = np.where(rng.random(n) < 0.1, 1, 0)
    res["chatter_omega"] = rng.uniform(0, 2, n)
    res["sat_omega_frac"] = rng.choice([0.0, 0.1], n)
    return res


@pytest.mark.parametrize("crit", [CRIT, CRIT.scaled(0.5), CRIT.scaled(0.0),
                                  bisect.PassCriterion(rms_pos_tol=None, max_chatter_omega=1.0, max_sat_omega_frac=0.0),
                                  bisect.PassCriterion(**{f: None for f in bisect.RELATIVE})])
def test_margin_sign_is_the_criterion(crit):
    res = rows(400, np.random.default_rng(0))
    m = crit.margin(res, BASE)
    np.testing.assert_array_equal(m >= 0, crit.passes(res, BASE))
    assert np.all(m[res["status"] != 0] == -np.inf) and not np.isnan(m).any()


def test_margin_is_the_fraction_of_the_tolerance_left():
    """One draw 0.5 cm over the baseline's RMS (tolerance 1 cm) and 0.25 deg over its peak attitude
    error (tolerance 0.5 deg), the rest at the baseline: margin = min(1 - 0.5, 1 - 0.5, 1, ...) = 0.5."""
    res = {k: v.copy() for k, v in BASE.items()}
    res["rms_pos"] = res["rms_pos"] + 0.005
    res["max_att_deg"] = res["max_att_deg"] + 0.25
    assert CRIT.margin(res, BASE)[0] == pytest.approx(0.5, rel=1e-12)
    res["settling_time"] = res["settling_time"] + 1.5  # 1.5 s late with 1 s tolerance: -0.5
    assert CRIT.margin(res, BASE)[0] == pytest.approx(-0.5, rel=1e-12)


def test_margin_on_every_row_of_the_shipped_paper_uif_sweep():
    """The 9216 rows of ``omnijax sweep sweeps/paper_uif.yaml`` on main at 0b6750c (bisection, before the
    margin), each at its kappa* (at kappa_hi where unreachable), with its cell's baseline: the margin's
    sign is the criterion's pass flag, and it passes exactly where that search found kappa*."""
    d = np.load(Path(__file__).parent / "data" / "paper_uif_rows.npz")
    res = {k: d[k] for k in d.files}
    base = {k: res[f"baseline_{k}"] for k in (*bisect.BASELINE_COLUMNS, "status")}
    m = CRIT.margin(res, base)
    assert len(m) == 9216 and (m < 0).sum() == res["unreachable"].sum() == 256
    np.testing.assert_array_equal(m >= 0, CRIT.passes(res, base))
    np.testing.assert_array_equal(m >= 0, ~res["unreachable"])


class Counting:
    """A synthetic margin in log kappa, with its sign the pass flag; counts the probes flown."""

    def __init__(self, margin):
        self.margin, self.probes, self.calls = margin, 0, 0

    def margins(self, k, d, c):
        self.probes += len(d)
        self.calls += 1
        return self.margin(np.asarray(k, float), np.asarray(d))

    def passes(self, k, d, c):
        return self.margins(k, d, c) >= 0


def run(hook, n, **kw):
    return bisect.search(None, None, 0, np.arange(n), CRIT, **hook, **kw)


@pytest.mark.parametrize("shape", ["linear", "tanh", "power", "kinked"])
def test_root_finder_against_bisection(shape):
    """Thresholds theta_d in [1.05, 90]; margins of four shapes with their root at theta_d: both
    searches bracket it within the resolution. One probe per draw and round (chunk=1): the root
    finder flies at most ITP's bound (bisection's steps + 1) per draw, and on the smooth shapes
    at most 3/4 of bisection's probes; a kink at the root (slopes 4 and 0.3) defeats the secant."""
    theta = np.geomspace(1.05, 90.0, 64)
    f = {"linear": lambda k, d: np.log(k / theta[d]),
         "tanh": lambda k, d: np.tanh(3 * np.log(k / theta[d])),
         "power": lambda k, d: 1 - (theta[d] / k) ** 2,
         "kinked": lambda k, d: np.where(k < theta[d], 4 * np.log(k / theta[d]), 0.3 * np.log(k / theta[d]))}[shape]
    root, bis = Counting(f), Counting(f)
    a, b = (run({"margins": root.margins}, 64, iterations=7, scan_points=9, chunk=1),
            run({"passes": bis.passes}, 64, iterations=7, scan_points=9, chunk=1))
    r = a["resolution"][0]
    assert r == b["resolution"][0] == pytest.approx(100 ** (1 / 8 / 2 ** 7))
    for res in (a, b):
        assert np.all(res["kappa_star"] >= theta) and np.all(res["kappa_star"] <= theta * r * (1 + 1e-12))
    assert np.all(np.abs(np.log(a["kappa_star"] / b["kappa_star"])) <= np.log(r) * (1 + 1e-9))
    scan = 64 * 9  # the scan flies every draw at every point (no early stopping without rollouts)
    assert bis.probes - scan == 64 * 7 and root.probes - scan <= 64 * 8
    if shape != "kinked":
        assert root.probes - scan <= 0.75 * (bis.probes - scan), (root.probes, bis.probes)


def test_root_finder_fills_the_chunk():
    """Lanes to spare in a call (``runner.free_lanes``): several probes per draw and round, and fewer rounds."""
    theta = np.geomspace(1.05, 90.0, 8)
    h = Counting(lambda k, d: 1 - (theta[d] / k) ** 2)
    res = run({"margins": h.margins}, 8, iterations=7, scan_points=9, chunk=128)
    r = res["resolution"][0]
    assert np.all(res["kappa_star"] >= theta) and np.all(res["kappa_star"] <= theta * r * (1 + 1e-12))
    assert h.calls <= 9 + 3 * 16  # one call per scan point and per probe column: at most 3 rounds of 16


def test_root_finder_keeps_the_smallest_passing_gain_and_survives_failed_probes():
    """Passing only in a window [2, 20] (a high gain destabilises), and -inf margins (failed flights)
    on the failing side: the smallest passing kappa, within the resolution."""
    def f(k, d):
        m = np.minimum(np.log(k / 2.0), np.log(20.0 / k))
        return np.where(k < 1.5, -np.inf, m)

    h = Counting(f)
    res = run({"margins": h.margins}, 1, iterations=10, scan_points=5)
    assert 2.0 <= res["kappa_star"][0] <= 2.0 * res["resolution"][0]
