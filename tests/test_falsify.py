"""Issue 39: mode falsify, the worst case inside the uncertainty ranges by CMA-ES."""
import numpy as np
import pytest

from omnijax import api, bisect, engine, runner, simulate
from omnijax.sensitivity import quantile_matrix
from omnijax.sweep.schema import SweepError

KINDS = [{"kind": "mass", "magnitude": {"uniform": [0.0, 0.05]}},
         {"kind": "prop_coeffs", "magnitude": {"uniform": [-0.10, 0.0]}}]
SIM = dict(duration=3.0, dt=1.0e-3, control_dt=1.0e-3, eval_start=1.0, initial="reference")
SWEEP = dict(name="falsify_test", seed=0, mode="falsify", sim=SIM,
             falsify=dict(budget=96, population=16, monte_carlo=96, sigma0=0.3),
             grid=dict(config=["hedral"], controller=["smc"], maneuver=["m3"], kappa=[1.0], perturbations=[KINDS]))


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("falsify") / "out"
    api.run(SWEEP, out=out, progress=False)
    return out


def test_the_worst_case_is_the_corner_of_the_ranges(folder):
    """Mass up and k_f down both cost thrust, and the SMC's steady error grows with the deficit: the
    worst draw is the corner mass +5 %, k_f -10 % (quantiles 1 and 0, whatever the signs: these kinds
    have none). The search ends there, below every Monte Carlo draw of the same budget, and its
    worst margin is the corner's own, flown apart."""
    df = api.load(folder)
    fs, mc = df[~df["monte_carlo"]], df[df["monte_carlo"]]
    assert len(fs) == len(mc) == 96 and fs["generation"].max() == 5
    w = fs[fs["worst"]].iloc[0]
    assert w["margin"] == fs["margin"].min() < mc["margin"].min()
    assert w["q_mass"] > 0.9 and w["q_prop_coeffs"] < 0.1, (w["q_mass"], w["q_prop_coeffs"])
    cell = dict(config="hedral", controller="smc", maneuver="m3", mode="simulate", kappa=1.0, perturbations=KINDS,
                sim=SIM)
    sim, inputs = engine.build(cell)
    base = bisect.baseline(sim, inputs, 0, 1.0, "scalar", 16)
    corner = runner.run_draws(sim, inputs, 0, np.arange(1), kappa=1.0, chunk=16,
                              quantiles=quantile_matrix(np.array([[1.0, 0.0]]), ["mass", "prop_coeffs"]))
    m_corner = bisect.PassCriterion().margin(corner, base)[0]
    assert m_corner <= w["margin"] <= m_corner + 0.05 * abs(m_corner), (m_corner, w["margin"])


def test_the_worst_draw_replays(folder):
    df = api.load(folder)
    w = df[df["worst"]].iloc[0]
    rep = simulate.replay(folder, w["cell_id"], int(w["draw"]))
    assert rep.exact and rep.max_rel_diff <= 1e-6, (rep.max_rel_diff, rep.note)


def test_falsify_settings_are_checked():
    for bad, field in ((dict(budget=100, population=16), "falsify.budget"), (dict(sigma0=2.0), "falsify.sigma0"),
                       (dict(population=1), "falsify.population"), (dict(steps=3), "falsify")):
        with pytest.raises(SweepError, match=field.replace(".", r"\.")):
            api.validate({**SWEEP, "falsify": bad})
    with pytest.raises(SweepError, match="draws"):
        api.validate({**SWEEP, "draws": 10})
