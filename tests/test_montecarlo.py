"""Issue 4: reproducible draws, perturbation kinds, disturbance process, failure as data, no recompilation."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import engine, metrics, perturbations, rollout, runner, setup
from omnijax.params import default_params

F64 = jnp.float64
ALL = list(perturbations.NAMES)


def short(record=False, duration=0.4):
    return setup.make_sim("hedral", "smc", duration=duration, dt=1e-3, eval_start=0.1, record=record, sequences=True)


def frame(res):
    return {k: np.asarray(v) for k, v in res.items()}


SAMPLED = ("m_plant", "bldc_gain_1", "servo_gain_3", "xi_const_x", "xi_rand_mean_y", "tau_servo", "e_plant")


CALM = [k for k in ALL if k not in ("bldc_error", "servo_delay", "gyroscopic")]


def assert_same_rows(rows, ref, compare: bool, rtol: float, atol: float):
    """The sampled perturbations bit-identical; with ``compare``, status identical and every column to rtol/atol."""
    for k in SAMPLED:
        np.testing.assert_array_equal(rows[k], ref[k], err_msg=k)
    if compare:
        np.testing.assert_array_equal(rows["status"], ref["status"])
        for k in ref:
            np.testing.assert_allclose(rows[k], ref[k], rtol=rtol, atol=atol, err_msg=k)


@pytest.mark.parametrize("dtype,rtol", [(jnp.float32, 1e-5), (F64, 1e-11)])
def test_same_rows_across_chunk_sizes(dtype, rtol):
    """The sampled perturbations are bit-identical for every kind; the metrics agree to ``rtol``:
    XLA compiles a different loop for each batch shape (vector body vs scalar tail), and sin/tanh
    and fused multiply-adds may round differently in the last bit (observed: 1e-6 relative in
    float32). The metrics are compared on draws that fly smoothly: with BLDC errors, the lag-free
    gyroscopic reaction or the
    servo slew limit at kappa = 1 most draws chatter or diverge (command total variation up to
    9e4 deg/s), a sliding-mode switch that amplifies any last-bit difference (7 % in chatter_beta,
    in float64 too): that is the dynamics, not the bookkeeping."""
    sim = short()
    draws = np.arange(5, 18)  # chunk 4 (the other tests' program): full chunks and a padded tail
    for spec, compare in ((ALL, False), (CALM, True)):
        cell = setup.make_inputs(sim, "m3", perturbations_spec=spec, dtype=dtype)
        one, four = (frame(runner.run_draws(sim, cell, 7, draws, chunk=c)) for c in (1, 4))
        assert_same_rows(four, one, compare, rtol, rtol * 1e-2)


def test_same_rows_on_one_and_two_devices():
    """Rows do not depend on the device count: the rows are dealt to the devices and back, and
    each draw keeps its key. The one- and two-device programs are separate XLA compilations (only
    the second runs XLA's SPMD pipeline) that fuse differently, so their arithmetic differs in the
    last bit, and the chattering metrics (a command's total variation) amplify that ~100x on calm
    draws (measured: 1.6e-14 in float64; 1.7e-5 in float32, which no 1e-5 tolerance can hold) and
    up to ~1e6x on chattering ones (``test_same_rows_across_chunk_sizes``). So, as there: the
    sampled perturbations are bit-identical for every kind, and status and every metric agree on
    the calm kinds, in float64 to 1e-11."""
    assert len(jax.local_devices()) >= 2
    sim = short()
    draws = np.arange(12)
    for spec, compare in ((ALL, False), (CALM, True)):
        cell = setup.make_inputs(sim, "m3", perturbations_spec=spec, dtype=F64)
        one, two = (frame(runner.run_draws(sim, cell, 3, draws, chunk=4, devices=jax.local_devices()[:nd]))
                    for nd in (1, 2))
        assert_same_rows(two, one, compare, 1e-11, 1e-13)


def test_seed_changes_random_draws_only():
    sim = short()
    cell = setup.make_inputs(sim, "m3", perturbations_spec=["mass", "bldc_error"])
    a = runner.run_draws(sim, cell, 1, np.arange(4), chunk=4)
    b = runner.run_draws(sim, cell, 2, np.arange(4), chunk=4)
    assert np.all(a["m_plant"] == b["m_plant"])  # fixed magnitude
    assert not np.allclose(a["bldc_gain_1"], b["bldc_gain_1"])


# For each kind alone: the Draw fields it may change (everything else must equal the nominal draw).
EXPECT = {
    "random_disturbance": {"a_seq"},
    "constant_disturbance": {"a_const"},
    "servo_error": {"act.gain"},
    "bldc_error": {"act.gain"},
    "servo_delay": {"act.rate"},  # default reading: a slew-rate limit
    "bldc_delay": {"act.tau"},
    "mass": {"plant.m"},
    "prop_coeffs": {"plant.k_f", "plant.k_m"},
    "inertia": {"plant.J"},
    "gyroscopic": {"plant.J_r"},
    "unmodeled_eccentricity": {"nominal.e"},
    "eccentricity_error": {"plant.e"},
    "torque_disturbance": {"M_d"},
    "dryden_turbulence": {"a_seq"},
}


@functools.partial(jax.jit, static_argnums=(4, 5, 6))
def sample(ps, nominal, limits, key, nu, dt, n_dist):
    """``perturbations.sample`` as one program for every PerturbationSet (its arrays are traced):
    called eagerly, each call compiled its conditionals and small operations anew."""
    return perturbations.sample(ps, nominal, limits, key, nu, dt, n_dist)


def flat_draw(d):
    out = {}
    for name, part in (("plant", d.plant), ("nominal", d.nominal), ("act", d.act)):
        out.update({f"{name}.{k}": np.asarray(v) for k, v in part._asdict().items()})
    out["a_const"], out["a_seq"], out["M_d"] = np.asarray(d.a_const), np.asarray(d.a_seq), np.asarray(d.M_d)
    return out


@pytest.mark.parametrize("kind", ALL)
def test_each_kind_changes_what_it_should(kind):
    nominal = default_params(F64)
    lim = setup.default_limits(setup.make_sim("hedral", "smc", 1.0, eval_start=0.0).cfg, dtype=F64)
    key = perturbations.draw_key(0, 3)
    ps0 = perturbations.build([], F64)
    ps1 = perturbations.build([kind], F64)
    base = flat_draw(sample(ps0, nominal, lim, key, 8, 1e-3, 50)[0])
    pert = flat_draw(sample(ps1, nominal, lim, key, 8, 1e-3, 50)[0])
    changed = {k for k in base if not np.array_equal(base[k], pert[k])}
    assert changed == EXPECT[kind]
    # the controller never sees the plant's mass, inertia, k_f, J_r
    assert np.array_equal(pert["nominal.m"], base["nominal.m"])
    assert np.array_equal(pert["nominal.J"], base["nominal.J"])


def test_paper_magnitudes():
    nominal = default_params(F64)
    lim = setup.default_limits(setup.make_sim("hedral", "smc", 1.0, eval_start=0.0).cfg, dtype=F64)
    d, vals = sample(perturbations.build(ALL, F64), nominal, lim, perturbations.draw_key(0, 0), 8, 1e-3, 50)
    assert float(d.plant.m) == pytest.approx(1.05)
    assert float(d.plant.k_f) == pytest.approx(6e-6 * 0.9)
    np.testing.assert_allclose(d.plant.J, np.array([10e-3, 10e-3, 17e-3]) * 1.2)
    assert float(d.plant.e) == pytest.approx(0.05 * 1.2) and float(d.nominal.e) == 0.0
    eps_b = np.abs(np.asarray(d.act.gain[:4]) - 1)
    eps_s = np.abs(np.asarray(d.act.gain[4:]) - 1)
    assert np.all((eps_b >= 0.04) & (eps_b <= 0.10)) and np.all((eps_s >= 0.01) & (eps_s <= 0.05))
    assert float(d.act.tau[0]) == pytest.approx(100e-6)


def test_random_disturbance_range_mean_and_rate():
    sim = setup.make_sim("hedral", "smc", duration=20.0, dt=1e-3, disturbance_rate_hz=100.0, eval_start=0.0,
                         sequences=True)
    assert sim.dist_every == 10 and sim.n_dist == 2000
    nominal = default_params(F64)
    ps = perturbations.build([{"kind": "random_disturbance", "direction": "axes"}], F64)
    d, _ = perturbations.sample(ps, nominal, setup.default_limits(sim.cfg, dtype=F64), perturbations.draw_key(0, 1),
                                8, sim.dt, sim.n_dist)
    assert np.all(np.asarray(d.a_seq)[:, 2] == 0)
    xi = np.asarray(d.a_seq)[:, :2] / 9.81
    assert xi.min() >= 0.0353 and xi.max() <= 0.0707
    assert abs(xi.mean() - (0.0353 + 0.0707) / 2) < 1e-3  # uniform: mean of 4000 values, std 7e-5 * ...
    resultant = np.hypot(xi[:, 0], xi[:, 1])
    assert resultant.min() >= 0.05 - 1e-4 and resultant.max() <= 0.10 + 1e-4
    # a_d is held for 10 plant steps (100 Hz) and is redrawn at each 10th step
    a = np.stack([np.asarray(rollout.disturbance(sim, rollout.span(sim), d, j)) for j in range(40)])
    assert np.all(a[:, 2:] == 0)
    for blk in range(4):
        assert np.all(a[blk * 10:(blk + 1) * 10] == a[blk * 10])
    assert len({tuple(r) for r in a[::10]}) == 4
    np.testing.assert_allclose(a[0, :2], xi[0] * 9.81)


def test_diverged_draw_is_flagged_and_others_untouched():
    sim = short()  # the other tests' flight: their program
    cell = setup.make_inputs(sim, "m3", perturbations_spec=["bldc_error"])
    draws = np.arange(6)  # in chunks of 4 (a full one, a padded one), the other tests' program
    good = runner.run_draws(sim, cell, 0, draws, kappa=10.0, chunk=4)  # at kappa = 1 BLDC errors diverge
    kap = np.full(6, 10.0)
    kap[2] = -200.0  # a destabilising gain for draw 2 only
    bad = runner.run_draws(sim, cell, 0, draws, kappa=kap, chunk=4)
    assert bad["status"][2] != metrics.OK and np.isfinite(bad["fail_time"][2])
    # honest rows: the failed draw has no whole-flight metric, only what it flew
    assert np.isnan(bad["rms_pos"][2]) and np.isnan(bad["npcf"][2]) and np.isfinite(bad["rms_pos_flown"][2])
    assert bad["flown_time"][2] == pytest.approx(bad["fail_time"][2])
    assert np.all(np.isfinite(np.delete(bad["rms_pos"], 2))) and np.all(np.isnan(np.delete(bad["fail_time"], 2)))
    for k in good:
        if k != "kappa":
            np.testing.assert_array_equal(np.delete(bad[k], 2), np.delete(good[k], 2), err_msg=k)


def test_no_recompilation_across_chunks_and_cells(max_traces):
    sim = short()
    cell = setup.make_inputs(sim, "m3", perturbations_spec=["mass"])
    max_traces(1)  # chex raises on a second trace
    runner.run_draws(sim, cell, 0, np.arange(8), chunk=4)
    runner.run_draws(sim, cell, 0, np.arange(8, 20), chunk=4)  # three more chunks, the last padded
    other = setup.make_inputs(sim, "m1", params={"m": 1.2}, perturbations_spec=ALL)  # other traced inputs
    runner.run_draws(sim, other, 5, np.arange(4), chunk=4)
    with pytest.raises(AssertionError, match="traced"):  # the check can fail: a new batch shape retraces
        runner.run_draws(sim, other, 5, np.arange(6), chunk=6)


def test_engine_rows_and_deterministic_cells():
    cell = {"config": "hedral", "controller": "smc", "maneuver": "m3", "seed": 4,
            "sim": {"duration": 0.3, "eval_start": 0.1}, "perturbations": ["mass"], "labels": {"config": "hedral"}}
    df = engine.run_chunk(cell, np.arange(3))
    assert list(df["draw"]) == [0, 1, 2] and set(df["seed"]) == {4}
    assert df["m_plant"].nunique() == 1 and df["status_name"].iloc[0] == "ok"
    cell["perturbations"] = ["bldc_error"]
    df2 = engine.run_chunk(cell, np.arange(3))
    assert df2["bldc_gain_1"].nunique() == 3
    # the shortcut for deterministic cells gives the rows a full run gives
    sim, inputs = engine.build({**cell, "perturbations": ["mass"]})
    full = runner.run_draws(sim, inputs, 4, np.arange(3), chunk=3)
    # (the shortcut runs a batch of another shape: float32 rows agree to 1e-5, as across chunk sizes)
    np.testing.assert_allclose(df["rms_pos"].to_numpy(), full["rms_pos"], rtol=1e-5)


@pytest.mark.parametrize("dtype", [jnp.float32, F64])
def test_kinds_drawn_together_are_the_per_kind_draws(dtype):
    """``perturbations._short`` draws every short kind in three threefry hashes (``omnijax.threefry``:
    a fraction of the compile time): the first n values of each kind's row are bit for bit its own
    draw of n values by jax.random (``_draw``), at every shape ``sample`` takes from it, random and
    at fixed quantiles, and the constant disturbance's direction is ``_direction``'s."""
    ps = perturbations.build([{"kind": k, "sign": "random"} if k == "constant_disturbance" else k for k in ALL], dtype)
    key = perturbations.draw_key(7, 11)
    q = perturbations.no_quantiles(dtype).at[perturbations.INDEX["mass"]].set(0.3)
    q = q.at[perturbations.INDEX["bldc_error"]].set(0.9)
    rows, direction = jax.jit(lambda k, q: perturbations._short(ps, k, q, 4))(key, q)
    i_cd = perturbations.INDEX["constant_disturbance"]
    np.testing.assert_array_equal(direction, jax.jit(lambda k: perturbations._direction(k, i_cd, 1, dtype))(key))
    shapes = ((), (1, 2), (3,), (4,))
    own = jax.jit(lambda k, q: {f"{name} {shape}": perturbations._draw(ps, perturbations.INDEX[name], k, shape,
                                                                       q[perturbations.INDEX[name]])
                                for name in perturbations.SHORT for shape in shapes})(key, q)  # one program
    for name in perturbations.SHORT:
        for shape in shapes:
            n = int(np.prod(shape))
            mag, sign = own[f"{name} {shape}"]
            np.testing.assert_array_equal(np.asarray(rows[name][0])[:n].reshape(shape), mag, err_msg=name)
            np.testing.assert_array_equal(np.asarray(rows[name][1])[:n].reshape(shape), sign, err_msg=name)

