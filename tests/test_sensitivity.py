"""Issue 12: global sensitivity (Saltelli sampling, Sobol' indices through SALib)."""
import math

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("SALib")

from omnijax import bisect, engine, metrics, sensitivity  # noqa: E402

# Ishigami, a = 7, b = 0.1, x_i ~ U(-pi, pi): analytic first-order and total indices.
A, B = 7.0, 0.1
_V1 = 0.5 * (1 + B * math.pi**4 / 5) ** 2
_V2 = A**2 / 8
_V13 = B**2 * math.pi**8 * (1 / 18 - 1 / 50)
_V = _V1 + _V2 + _V13
S1_TRUE = np.array([_V1 / _V, _V2 / _V, 0.0])
ST_TRUE = np.array([(_V1 + _V13) / _V, _V2 / _V, _V13 / _V])
NAMES = ["x1", "x2", "x3"]


def ishigami_rows(shuffle=False):
    """Rows as a sensitivity sweep writes them: one per Saltelli row, factors in quantile space."""
    X = sensitivity.saltelli(NAMES, 1024, seed=0)
    x = -math.pi + 2 * math.pi * X
    y = np.sin(x[:, 0]) + A * np.sin(x[:, 1]) ** 2 + B * x[:, 2] ** 4 * np.sin(x[:, 0])
    if shuffle:
        y = np.random.default_rng(0).permutation(y)
    df = pd.DataFrame({"cell_id": "c0000", "config": "ishigami", "perturbation": "x1+x2+x3", "draw": np.arange(len(X)),
                       "seed": 0, "factors": "+".join(NAMES), "status": 0, **{f"q_{n}": X[:, j] for j, n in
                                                                             enumerate(NAMES)},
                       "rms_pos": y, "rms_att_deg": y**2, "npcf": 1.0 + 0.0 * y, "pass": (y > 3.5).astype(float)})
    df.attrs["label_columns"] = ["cell_id", "config", "perturbation"]
    return df


def within(t, out="rms_pos"):
    s1 = np.abs(t[f"{out}_S1"].to_numpy() - S1_TRUE) <= t[f"{out}_S1_conf"].to_numpy()
    st = np.abs(t[f"{out}_ST"].to_numpy() - ST_TRUE) <= t[f"{out}_ST_conf"].to_numpy()
    return s1 & st


def test_ishigami_indices_within_their_intervals():
    assert ST_TRUE[0] == pytest.approx(0.5576, abs=1e-4) and S1_TRUE[1] == pytest.approx(0.4424, abs=1e-4)
    df = ishigami_rows()
    assert len(df) == sensitivity.n_samples(3, 1024) == 5120
    table, text = sensitivity.sensitivity_table(df)
    assert list(table["factor"]) == NAMES
    assert within(table).all(), table[["factor", "rms_pos_S1", "rms_pos_S1_conf", "rms_pos_ST", "rms_pos_ST_conf"]]
    assert (table["rms_pos_S1_conf"] < 0.1).all() and (table["rms_pos_ST_conf"] < 0.1).all()  # informative
    assert table["npcf_S1"].isna().all()  # a constant output has no variance to apportion
    assert "5120 samples (N = 1024, D = 3)" in text and "0 failed" in text


def test_ishigami_check_can_fail():
    """Outputs out of Saltelli order (a broken path) miss the known indices."""
    table, _ = sensitivity.sensitivity_table(ishigami_rows(shuffle=True))
    assert not within(table).all()


def test_design_is_reproducible_and_inside_the_unit_cube():
    X = sensitivity.saltelli(["a", "b"], 8, seed=3)
    assert X.shape == (32, 2) and np.array_equal(X, sensitivity.saltelli(["a", "b"], 8, seed=3))
    assert X.min() > 0 and X.max() < 1
    with pytest.raises(ValueError, match="power of 2"):
        sensitivity.saltelli(["a"], 100)
    q = sensitivity.quantile_matrix(X, ["mass", "inertia"])
    from omnijax import perturbations

    assert q.shape == (32, len(perturbations.NAMES))
    assert np.array_equal(q[:, perturbations.INDEX["mass"]], X[:, 0])
    assert np.isnan(q[:, perturbations.INDEX["bldc_error"]]).all()


def test_failed_samples_are_censored():
    h = pd.DataFrame({"status": [0, 1, 0], "rms_pos": [0.1, np.nan, 0.2], "rms_att_deg": [1.0, np.nan, 2.0],
                      "npcf": [1.1, np.nan, 1.3], "pass": [1.0, 0.0, 0.0]})
    ys, failed = sensitivity.responses(h, diverge_pos=5.0, diverge_att_deg=90.0)
    assert failed == 1 and ys["rms_pos"][1] == 5.0 and ys["rms_att_deg"][1] == 90.0 and ys["npcf"][1] == 1.3
    assert list(ys["stable"]) == [1.0, 0.0, 1.0]


def test_rows_of_a_real_cell_follow_the_design():
    """The factors reach the plant: the mass of every row is drawn at its design quantile."""
    cell = dict(config="hedral", controller="smc", maneuver="m2", params={}, gains={}, seed=0, kappa=1.0,
                perturbations=[{"kind": "mass", "magnitude": {"uniform": [0.0, 0.1]}},
                               {"kind": "inertia", "magnitude": {"uniform": [-0.2, 0.2]}}],
                sim=dict(duration=1.0, dt=2e-3, control_dt=2e-3, eval_start=0.5), mode="sensitivity",
                sensitivity=dict(samples=2, draw=7), labels=dict(cell_id="c0000", config="hedral"))
    X = sensitivity.saltelli(["mass", "inertia"], 2, seed=0)
    df = engine.run_chunk(cell, np.arange(len(X)), chunk=2)  # batch 2: one compilation serves baseline and rows
    assert list(df["draw"]) == list(range(8)) and (df["key_draw"] == 7).all()
    np.testing.assert_allclose(df["m_plant"], 1.0 + 0.1 * X[:, 0], rtol=1e-6)
    np.testing.assert_allclose(df["Jxx_plant"], 0.01 * (1 - 0.2 + 0.4 * X[:, 1]), rtol=1e-5)
    np.testing.assert_allclose(df["q_mass"], X[:, 0])
    assert set(df["pass"]) <= {0.0, 1.0} and (df["factors"] == "mass+inertia").all()
    assert (df["baseline_status"] == metrics.OK).all() and set(bisect.BASELINE_COLUMNS) <= {
        c[len("baseline_"):] for c in df.columns if c.startswith("baseline_")}
    table, text = sensitivity.sensitivity_table(df)
    assert list(table["factor"]) == ["mass", "inertia"] and "8 samples (N = 2, D = 2)" in text
