"""Issue 12 (and 5): the gain search against the designed system, the UIF and its table."""
import math

import numpy as np
import pandas as pd
import pytest

from omnijax import bisect, engine, runner, stats

CRIT = bisect.PassCriterion()


def search(thresholds=None, passes=None, **kw):
    """A synthetic search: draw d passes at kappa >= thresholds[d] (or by ``passes``)."""
    n = len(thresholds) if thresholds is not None else kw.pop("n")
    hook = passes or (lambda k, d, c: np.asarray(k) >= np.asarray(thresholds)[d])
    return bisect.search(None, None, 0, np.arange(n), CRIT, passes=hook, **kw)


def test_known_threshold_found_to_resolution():
    thresholds = np.geomspace(1.05, 90.0, 40)
    res = search(thresholds, iterations=10)
    r = res["resolution"][0]
    assert r == pytest.approx(100 ** (1 / 4 / 2**10)) and r < 1.002
    assert np.all(res["kappa_star"] >= thresholds) and np.all(res["kappa_star"] <= thresholds * r * (1 + 1e-12))
    assert np.array_equal(res["uif"], res["kappa_star"]) and not res["unreachable"].any()


def test_starts_at_the_designed_gain_and_reports_unreachable():
    thr = np.array([0.001, 1.0, 5.0, 1e3])
    res = search(thr, kappa_o=1.0, kappa_hi=100.0)
    assert list(res["kappa_star"][:2]) == [1.0, 1.0] and res["at_lower_bound"][:2].all()  # UIF exactly 1
    assert res["uif"][2] > 1 and not res["at_lower_bound"][2]
    assert np.isnan(res["kappa_star"][3]) and res["unreachable"][3] and not res["unreachable"][:3].any()
    res = search(thr * 2, kappa_o=2.0, kappa_hi=200.0)  # a designed gain of 2: the same UIFs
    np.testing.assert_allclose(res["uif"][:3], [1.0, 1.0, search(thr)["uif"][2]], rtol=1e-12)


def test_non_monotone_pass_region():
    """Passing only inside [2, 20] (high gains destabilise): the smallest passing kappa is found."""
    res = search(n=1, passes=lambda k, d, c: (k >= 2.0) & (k <= 20.0), iterations=10)
    assert 2.0 <= res["kappa_star"][0] <= 2.0 * res["resolution"][0]


def test_vector_reading():
    """k = (kt, kt, kt, 2kr, 2kr, 2kr): UIF = max(k_n) / max(k_o), the cheapest passing direction."""
    need = np.array([[3.0, 1.0], [1.0, 3.0], [2.0, 2.0], [1e3, 1.0]])  # [translational, rotational] thresholds

    def passes(k, d, c):
        k = np.asarray(k)
        return (k[:, 0] >= need[d, 0]) & (k[:, 1] >= need[d, 1])

    res = search(n=4, passes=passes, reading="vector", iterations=12)
    r = res["resolution"][0]
    # only kt must rise to 3: max(3 * 1, 1 * 2) / max(1, 2) = 1.5; only kr: 2 * 3 / 2 = 3; both: 2
    for got, want in zip(res["uif"][:3], (1.5, 3.0, 2.0)):
        assert want <= got <= want * r
    assert list(res["direction"]) == ["t", "r", "scalar", "none"] and res["unreachable"][3]
    np.testing.assert_allclose(res["kappa_t_star"][0], 3.0, rtol=r - 1)
    assert res["kappa_r_star"][0] == 1.0
    scalar = search(n=4, passes=lambda k, d, c: np.asarray(k) >= need[d].max(axis=1), iterations=12)
    assert np.allclose(res["kappa_scalar_star"][:3], scalar["kappa_star"][:3])


def test_relative_criterion_against_the_baseline():
    base = dict(settling_time=[2.0], rms_pos=[0.001], max_pos=[0.002], rms_att_deg=[0.1], max_att_deg=[0.2])
    res = dict(status=np.array([0, 0, 0, 1, 0]), settling_time=np.array([3.0, 3.01, 1.0, np.nan, 2.0]),
               rms_pos=np.array([0.011, 0.001, 0.0111, np.nan, 0.001]), max_pos=np.full(5, 0.012),
               rms_att_deg=np.full(5, 0.6), max_att_deg=np.array([0.7, 0.7, 0.7, np.nan, 0.71]))
    assert list(CRIT.passes(res, base)) == [True, False, False, False, False]  # edge, +1.01 s, +1.01 cm, failed, att
    half, double = CRIT.scaled(0.5), CRIT.scaled(2.0)
    assert half.settle_tol == 0.5 and double.rms_att_tol_deg == 1.0 and double.max_chatter_omega is None
    assert not half.passes(res, base)[0] and double.passes(res, base)[:3].all()
    nan_base = {k: [np.nan] for k in base}  # a designed system that fails: nothing passes
    assert not CRIT.passes(res, nan_base).any()


def test_pass_criterion_and_search_validation():
    with pytest.raises(ValueError, match="pass: unknown key"):
        bisect.PassCriterion.from_dict({"rms": 1})
    with pytest.raises(ValueError, match=r"pass.rms_pos_tol: expected a non-negative number"):
        bisect.PassCriterion.from_dict({"rms_pos_tol": -1})
    with pytest.raises(ValueError, match="pass.settle_by: replaced by settle_tol"):
        bisect.PassCriterion.from_dict({"settle_by": 5.0})
    with pytest.raises(ValueError, match="kappa_o < kappa_hi"):
        search(n=1, passes=lambda k, d, c: k > 0, kappa_o=1.0, kappa_hi=0.5)
    with pytest.raises(ValueError, match="bisect.reading"):
        search(n=1, passes=lambda k, d, c: k > 0, reading="matrix")
    with pytest.raises(ValueError, match="controller 'pid' has no robust gain"):
        bisect.require_robust_gain("pid")


def test_criterion_sensitivity_and_certificate_synthetic():
    rng = np.random.default_rng(0)
    thr = rng.lognormal(1.0, 0.5, 64)  # draws 32-63: the held-out batch
    scale = {0.5: 1.5, 1.0: 1.0, 2.0: 0.8}  # stricter tolerances need more gain

    def passes(k, d, c):
        return np.asarray(k) >= thr[d] * scale[c.settle_tol]

    res = search(n=32, passes=passes, iterations=10, extra={"half": (CRIT.scaled(0.5), 8),
                                                             "double": (CRIT.scaled(2.0), 8)})
    r = res["resolution"][0]
    np.testing.assert_allclose(res["kappa_star_half"][:8] / (thr[:8] * 1.5), 1, atol=r - 1)
    assert np.isnan(res["kappa_star_half"][8:]).all() and res["criterion_subset_half"].sum() == 8
    assert (res["kappa_star_double"][:8] <= res["kappa_star"][:8]).all()
    cert = bisect.certify(None, None, 0, np.arange(32), CRIT, None, res["kappa_star"], res["at_lower_bound"],
                          passes=passes)
    assert cert["kappa_cert"][0] == res["kappa_star"].max() and (cert["cert_pass"] == 1).all()
    assert cert["holdout_draw"].min() == 32 and len(set(cert["holdout_draw"])) == 32  # disjoint from the search
    assert set(cert["holdout_pass"]) <= {0.0, 1.0}
    unreach = bisect.certify(None, None, 0, np.arange(2), CRIT, None, [2.0, np.nan], [False, False], passes=passes)
    assert np.isnan(unreach["kappa_cert"]).all() and np.isnan(unreach["holdout_pass"]).all()


def synthetic_rows():
    rng = np.random.default_rng(1)
    rows = []
    for cid, (ctrl_man, pert, ks) in enumerate([
            ("m3", "none", np.ones(64)), ("m3", "mass", rng.lognormal(1.0, 0.3, 64)),
            ("m3", "bldc_error", np.where(np.arange(64) < 4, np.nan, rng.lognormal(2.0, 0.3, 64))),
            ("m4", "none", np.ones(64)), ("m4", "mass", rng.lognormal(1.5, 0.3, 64))]):
        for i, k in enumerate(ks):
            rows.append(dict(cell_id=f"c{cid}", config="hedral", maneuver=ctrl_man, perturbation=pert, draw=i,
                             kappa_star=k, uif=k, unreachable=np.isnan(k), at_lower_bound=k == 1.0, kappa_o=1.0,
                             resolution=1.0045, kappa_cert=np.nanmax(ks) if not np.isnan(ks).any() else np.nan,
                             cert_pass=1.0, holdout_pass=float(i % 32 != 0), kappa_star_half=k * 1.2,
                             unreachable_half=np.isnan(k), criterion_subset_half=i < 16, kappa_star_double=k / 1.2,
                             unreachable_double=np.isnan(k), criterion_subset_double=i < 16))
    df = pd.DataFrame(rows)
    df.attrs["label_columns"] = ["cell_id", "config", "maneuver", "perturbation"]
    return df


def test_uif_table_columns_and_no_pooling(tmp_path):
    table, text = bisect.uif_table(synthetic_rows())
    t = table.set_index(["maneuver", "perturbation"])
    assert len(table) == 5 and list(table.columns[:3]) == ["config", "maneuver", "perturbation"]
    assert t.loc[("m3", "none"), "uif_median"] == 1.0 and t.loc[("m3", "none"), "pass_kappa_o"] == 1.0
    assert t.loc[("m3", "none"), "eps"] == pytest.approx(stats.certificate_eps(64, 1e-6))
    mass = t.loc[("m3", "mass")]
    assert mass["uif_median_lo"] <= mass["uif_median"] <= mass["uif_median_hi"] and mass["uif_p95_hi"] == math.inf
    assert t.loc[("m4", "mass"), "uif_median"] > mass["uif_median"]  # maneuvers are never pooled
    bldc = t.loc[("m3", "bldc_error")]
    assert bldc["unreachable"] == 4 and bldc["uif_max"] == math.inf and math.isnan(bldc["kappa_cert"])
    assert math.isnan(bldc["eps"])  # no certificate without a gain at which every draw passes
    assert bldc["holdout"] == pytest.approx(62 / 64)
    assert (bldc["holdout_lo"], bldc["holdout_hi"]) == pytest.approx(stats.clopper_pearson(62, 64))
    assert mass["uif_median_half"] > mass["uif_median_sub"] > mass["uif_median_double"]
    assert "maneuver=m3: tau(default, halved) = 1.000" in text and "maneuver=m4" in text
    bisect.uif_figure(table, tmp_path / "uif.png")
    assert (tmp_path / "uif.png").stat().st_size > 1000


# ------------------------------------------------------------------ real closed loop (one compiled Sim per start)

def cell(perturbations, initial="reference", tol=None, criterion_draws=0):
    return dict(config="hedral", controller="smc", maneuver="m3", params={}, gains={}, seed=0,
                perturbations=perturbations, **({"pass": tol} if tol is not None else {}),
                sim=dict(duration=15.0, dt=2e-3, control_dt=2e-3, eval_start=5.0, initial=initial), mode="bisect",
                bisect=dict(criterion_draws=criterion_draws, holdout=False), labels=dict(config="hedral"))


MASS = [{"kind": "mass", "magnitude": 0.05}]


def test_nominal_is_one_without_search_and_zero_perturbation_passes_at_kappa_o(monkeypatch):
    calls = []
    real = runner.run_draws
    monkeypatch.setattr(runner, "run_draws", lambda *a, **k: calls.append(1) or real(*a, **k))
    nominal = engine.run_chunk(cell([], criterion_draws=3), np.arange(4), chunk=2)
    assert len(calls) == 1  # the baseline only: the nominal cell is 1 by definition
    assert (nominal["uif"] == 1.0).all() and (nominal["kappa_star"] == 1.0).all() and nominal.at_lower_bound.all()
    assert list(nominal["criterion_subset_half"]) == [True, True, True, False]
    assert list(nominal["kappa_star_double"][:3]) == [1.0] * 3 and np.isnan(nominal["kappa_star_double"][3])
    # the same column types as a searched cell's, or the sweep's parts do not merge (pyarrow)
    assert nominal["unreachable_half"].dtype == bool and not nominal["unreachable_half"].any()
    # A perturbation of size zero goes through the real search and must equal the baseline exactly:
    # it passes at kappa_o even with every tolerance 0 (a baseline flown at another gain would fail).
    zero = {k: 0.0 for k in bisect.RELATIVE}
    df = engine.run_chunk(cell([{"kind": "mass", "magnitude": 0.0}], tol=zero), np.arange(2), chunk=2)
    assert (df["uif"] == 1.0).all() and df.at_lower_bound.all()
    for col in bisect.BASELINE_COLUMNS:
        assert (df[col] == df[f"baseline_{col}"]).all(), col


def test_kappa_star_is_tight_on_the_real_loop():
    df = engine.run_chunk(cell(MASS), np.arange(2), chunk=2)
    row = df.iloc[0]
    assert row.uif > 1.5 and not row.unreachable and row.kappa_o == 1.0
    sim, inputs = engine.build(cell(MASS))
    base = bisect.baseline(sim, inputs, 0, 1.0, chunk=2)
    k = np.array([row.kappa_star, row.kappa_star / row.resolution])
    res = runner.run_draws(sim, inputs, 0, np.zeros(2, int), kappa=k, chunk=2)
    assert list(CRIT.passes(res, base)) == [True, False]


def test_uif_does_not_depend_on_the_start_up_transient():
    """sim.initial rest vs reference: the baseline carries the same transient as the perturbed run,
    so a deterministic perturbation's UIF moves by less than the search's resolution."""
    ref = engine.run_chunk(cell(MASS, "reference"), np.arange(2), chunk=2).iloc[0]
    rest = engine.run_chunk(cell(MASS, "rest"), np.arange(2), chunk=2).iloc[0]
    assert rest.baseline_settling_time > 1.0 and ref.baseline_settling_time == 0.0  # there is a transient
    assert abs(math.log(rest.uif / ref.uif)) < math.log(ref.resolution), (ref.uif, rest.uif)
