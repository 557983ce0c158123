"""Issue 5: batched gain bisection and UIF."""
import numpy as np
import pandas as pd
import pytest

from omnijax import bisect, rollout, runner

CRIT = bisect.PassCriterion()


def test_known_threshold_found_to_resolution():
    thresholds = np.geomspace(0.05, 50.0, 40)
    res = bisect.search(None, None, 0, np.arange(40), CRIT, kappa_lo=0.01, kappa_hi=100.0, iterations=10,
                        passes=lambda k, d: k >= thresholds[d])
    r = res["resolution"][0]
    assert r < 1.01
    assert np.all(res["kappa_star"] >= thresholds) and np.all(res["kappa_star"] <= thresholds * r * (1 + 1e-12))
    assert not res["unreachable"].any()


def test_ends_and_unreachable():
    thr = np.array([0.001, 5.0, 1e3])
    res = bisect.search(None, None, 0, np.arange(3), CRIT, kappa_lo=0.01, kappa_hi=100.0, iterations=8,
                        passes=lambda k, d: k >= thr[d])
    assert res["kappa_star"][0] == 0.01 and res["at_lower_bound"][0]
    assert np.isnan(res["kappa_star"][2]) and res["unreachable"][2] and not res["unreachable"][1]


def test_non_monotone_pass_region():
    """Passing only inside [2, 20] (high gains destabilise): the smallest passing kappa is found."""
    res = bisect.search(None, None, 0, np.arange(1), CRIT, kappa_lo=0.01, kappa_hi=100.0, iterations=10,
                        passes=lambda k, d: (k >= 2.0) & (k <= 20.0))
    assert 2.0 <= res["kappa_star"][0] <= 2.0 * res["resolution"][0]


def kappa_star(magnitude):
    sim = rollout.make_sim("hedral", "smc", duration=6.0, dt=1e-3, eval_start=3.0)
    spec = [{"kind": "constant_disturbance", "magnitude": magnitude}] if magnitude else []
    cell = runner.make_cell(sim, "m2", perturbations_spec=spec)
    crit = bisect.PassCriterion(settle_by=3.0)
    res = bisect.search(sim, cell, 0, np.arange(2), crit, kappa_lo=0.01, kappa_hi=100.0, iterations=6, chunk=2)
    return res


def test_kappa_grows_with_disturbance_and_unreachable_is_reported():
    ks = [kappa_star(m)["kappa_star"][0] for m in (0.0, 0.02, 0.05, 0.1)]
    assert all(b > a for a, b in zip(ks, ks[1:])), ks
    huge = kappa_star(3.0)  # a 3 g push: needs k far beyond kappa_hi's reach with tanh saturation
    assert huge["unreachable"].all() and np.isnan(huge["kappa_star"]).all()


def test_uif_table():
    rows = []
    for pert, ks in (("none", [0.2, 0.2, 0.2]), ("mass", [0.4, 0.5, 0.6]), ("servo_delay", [1.0, np.nan, np.nan])):
        for i, k in enumerate(ks):
            rows.append(dict(config="hedral", perturbation=pert, draw=i, kappa_star=k, unreachable=np.isnan(k),
                             resolution=1.01))
    t = bisect.uif_table(pd.DataFrame(rows)).set_index("perturbation")
    assert t.loc["none", "uif_median"] == pytest.approx(1.0)
    assert t.loc["mass", "uif_median"] == pytest.approx(2.5)
    assert t.loc["mass", "uif_max"] == pytest.approx(3.0)
    assert t.loc["servo_delay", "unreachable"] == 2 and t.loc["servo_delay", "uif_median"] == pytest.approx(5.0)


def test_nominal_uif_is_one_from_real_search(tmp_path):
    res = kappa_star(0.0)
    df = pd.DataFrame({"config": "hedral", "perturbation": "none", **{k: res[k] for k in
                       ("draw", "kappa_star", "unreachable", "resolution")}})
    t = bisect.uif_table(df)
    assert t["uif_median"].iloc[0] == pytest.approx(1.0)
    bisect.uif_figure(t, tmp_path / "uif.png")
    assert (tmp_path / "uif.png").stat().st_size > 1000


def test_pass_criterion_validation():
    with pytest.raises(ValueError, match="pass: unknown key"):
        bisect.PassCriterion.from_dict({"rms": 1})
    with pytest.raises(ValueError, match="pass.rms_pos: expected a non-negative number"):
        bisect.PassCriterion.from_dict({"rms_pos": -1})
    with pytest.raises(ValueError, match="kappa_lo < kappa_hi"):
        bisect.search(None, None, 0, np.arange(1), CRIT, kappa_lo=1.0, kappa_hi=0.5, passes=lambda k, d: k > 0)
