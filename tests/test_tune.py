"""Issue 39: mode tune, robust gains [kappa_t, kappa_r] of least NPCF, certified on held-out draws."""
import math

import numpy as np
import pytest
from scipy import stats as st

from omnijax import api, simulate, tune
from omnijax.sweep.schema import SweepError

SIM = dict(duration=3.0, dt=1.0e-3, control_dt=1.0e-3, eval_start=1.0, initial="reference")
MASS = [{"kind": "mass"}]  # +5 %, deterministic: every draw is the same plant
GRID = dict(config=["hedral"], controller=["smc"], maneuver=["m3"], perturbations=[MASS])
TUNE = dict(kappa_o=1.0, kappa_hi=30.0, train=1, holdout=2, population=8, scan_rounds=3, generations=3, sigma0=0.2)
SWEEP = dict(name="tune_test", seed=0, mode="tune", sim=SIM, tune=TUNE, grid=GRID)
BISECT = dict(name="tune_test_uif", seed=0, mode="bisect", sim=SIM, draws=1, chunk=1,
              bisect=dict(kappa_o=1.0, kappa_hi=30.0, scan_points=5, iterations=10, criterion_draws=0, holdout=False),
              grid=GRID)


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("tune")
    api.run(SWEEP, out=root / "tune", progress=False)
    api.run(BISECT, out=root / "uif", progress=False)
    return root / "tune", root / "uif"


def test_the_scalar_gain_is_the_uif_kappa_star(folders):
    """On a deterministic cell (mass +5 %) the scalar gain the tuner's scan finds is the smallest
    kappa at which the one plant passes: the UIF search's kappa* (bisect mode, another search on
    other flights), within the two searches' resolutions; the tuned gains pass as well, at no higher
    NPCF, and both pass the held-out draws."""
    t_folder, u_folder = folders
    table, _ = tune.tune_table(api.load(t_folder))
    uif = api.load(u_folder).iloc[0]
    r = table.iloc[0]
    scan_res = math.log(TUNE["kappa_hi"] / TUNE["kappa_o"]) / ((TUNE["population"] - 1) * (TUNE["population"] + 1) ** 2)
    assert abs(math.log(r["kappa_t_scalar"] / uif["kappa_star"])) <= scan_res + math.log(uif["resolution"]) + 1e-6, (
        r["kappa_t_scalar"], uif["kappa_star"])
    assert r["kappa_t_scalar"] == r["kappa_r_scalar"] and 1.5 < r["kappa_t_scalar"] < 30
    assert r["feasible_tuned"] and r["feasible_scalar"]
    assert r["pass_tuned"] == r["pass_scalar"] == TUNE["holdout"]
    assert r["npcf_tuned"] <= r["npcf_scalar"]
    assert r["kappa_t_least"] <= r["kappa_t_tuned"] and r["kappa_r_least"] <= r["kappa_r_tuned"]


def test_every_candidate_is_judged_by_its_margins(folders):
    """Each candidate's feasibility is its training draws' margin (>= tune.margin = 0 here); the
    scan flies its rounds on the diagonal, the search the rest; the rows are as many as declared."""
    df = api.load(folders[0])
    calls = TUNE["scan_rounds"] + TUNE["generations"]
    assert len(df) == calls * TUNE["population"] * TUNE["train"] + 2 * TUNE["holdout"]
    train = df[df["phase"] != "holdout"]
    assert (train["feasible"] == (train["margin"] >= 0)).all()
    scan = train[train["phase"] == "scalar"]
    assert (scan["kappa_t"] == scan["kappa_r"]).all() and set(train["phase"]) == {"scalar", "search"}
    tuned, scalar = train[train["choice"] == "tuned"], train[train["choice"] == "scalar"]
    assert tuned["npcf_change"].iloc[0] == train[train["feasible"]]["npcf_change"].min() <= 0
    assert (scalar if len(scalar) else tuned)["npcf_change"].iloc[0] == 0  # the scalar gain against itself


def test_a_tune_row_replays(folders):
    df = api.load(folders[0])
    row = df[(df["phase"] == "search")].iloc[3]
    rep = simulate.replay(folders[0], row["cell_id"], int(row["draw"]))
    assert rep.exact and rep.max_rel_diff <= 1e-6, (rep.max_rel_diff, rep.note)
    assert rep.result.metrics["kappa_t"] == pytest.approx(row["kappa_t"], rel=1e-6)


def test_judge_counts_the_draws_below_the_margin():
    """Feasible exactly where at most floor(epsilon n) draws keep less than the margin (NaN: fails),
    against a count written apart; the cost is the median of the finite NPCF, or of the finite
    relative changes against a reference batch (the same plants at the scalar gain)."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 40))
        m = rng.normal(0.3, 0.5, (5, n))
        m[rng.random((5, n)) < 0.05] = np.nan
        m[rng.random((5, n)) < 0.05] = -np.inf
        eps, delta = float(rng.choice([0.0, 0.05, 0.2])), float(rng.choice([0.0, 0.1]))
        feas, viol = tune.judge(m, eps, delta)
        below = np.sum(~(m >= delta), axis=1)
        assert np.array_equal(feas, below <= math.floor(eps * n))
        assert np.array_equal(feas, viol <= 0)
    npcf = rng.random((5, 9)) + 1.0
    ref = rng.random(9) + 1.0
    np.testing.assert_allclose(tune.cost(npcf), np.median(npcf, axis=1))
    npcf[0, 3] = np.nan
    change = [np.median([npcf[i, j] / ref[j] - 1 for j in range(9) if not np.isnan(npcf[i, j])]) for i in range(5)]
    np.testing.assert_allclose(tune.cost(npcf, ref), change)
    assert tune.cost(np.full((1, 3), np.nan))[0] == np.inf


def test_the_certified_fraction_is_clopper_pearsons_lower_bound():
    """k = n: the bound solves p^n = 1 - confidence; k < n: P(Binom(n, p) >= k) = 1 - confidence."""
    assert tune.lower_bound(512, 512, 0.95) == pytest.approx(0.05 ** (1 / 512), rel=1e-12)
    for k, n in ((511, 512), (250, 256), (3, 10)):
        p = tune.lower_bound(k, n, 0.95)
        assert st.binom.sf(k - 1, n, p) == pytest.approx(0.05, rel=1e-6)


def test_the_scan_points_nest():
    pts = tune.scan_points(1.0, 100.0, 8, True)
    assert pts[0] == 1.0 and pts[-1] == pytest.approx(100.0) and np.allclose(np.diff(np.log(pts)), np.log(pts[1]))
    inner = tune.scan_points(pts[2], pts[3], 8, False)
    assert pts[2] < inner.min() and inner.max() < pts[3]


def test_tune_sweeps_are_checked():
    for bad, field in (({**SWEEP, "grid": {**GRID, "kappa": [2.0]}}, "grid.kappa"),
                       ({**SWEEP, "grid": {**GRID, "controller": ["pid"]}}, r"grid.controller\[0\]"),
                       ({**SWEEP, "draws": 10}, "draws"),
                       ({**SWEEP, "tune": {**TUNE, "epsilon": 1.0}}, r"tune.epsilon"),
                       ({**SWEEP, "tune": {**TUNE, "kappa_hi": 0.5}}, r"tune.kappa_hi"),
                       ({**SWEEP, "tune": {**TUNE, "steps": 3}}, "tune")):
        with pytest.raises(SweepError, match=field):
            api.validate(bad)
