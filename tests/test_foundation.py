"""Issue 2: configurations, input maps, plant, input-affine form, integration, bad input."""
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from paper_matrices import paper_Gb

from omnijax import configs, frames, plant, runner, setup
from omnijax.control import allocation
from omnijax.integrate import rk4_step
from omnijax.params import default_params, hover_speed

F64 = jnp.float64
P64 = default_params(F64)
FULL = ("hedral", "tilt", "tilt_hedral")


@pytest.mark.parametrize("name", FULL)
def test_G_b_equals_paper(name):
    Gb = np.asarray(configs.G_b(configs.get_config(name), P64))
    ref = paper_Gb(name)
    for i, j in np.ndindex(ref.shape):
        assert Gb[i, j] == pytest.approx(ref[i, j], abs=1e-15), f"{name} G_b[{i},{j}]"


def test_rank():
    assert {n: configs.rank(c) for n, c in configs.CONFIGS.items()} == {
        "hedral": 6, "tilt": 6, "half_tilt": 5, "tilt_hedral": 6, "hexarotor": 6}


@pytest.mark.parametrize("name", configs.CONFIGS)
def test_round_trip_and_rotor_frames(name):
    cfg = configs.get_config(name)
    rng = np.random.default_rng(1)
    n = cfg.n_rotors
    omega = rng.uniform(1.0, 1500.0, (200, n))
    angles = rng.uniform(-np.radians(80), np.radians(80), (200, cfg.n_servos))
    u = jnp.asarray(np.hstack([omega, angles]))
    back = jax.vmap(lambda uu: configs.inverse(cfg, configs.forward(cfg, uu)))(u)
    np.testing.assert_allclose(back, u, rtol=1e-12, atol=1e-12)
    # zero speed maps back to zero speed
    z = configs.inverse(cfg, configs.forward(cfg, u[0].at[0:n].set(0.0)))
    np.testing.assert_array_equal(z[0:n], 0.0)
    # omega^2 R_n^T e_z (paper's rotation sequences) equals P_n v (the v-structure)
    for uu in u[:20]:
        R = configs.rotor_frames(cfg, uu)
        axes = jnp.einsum("nji,j->ni", R, jnp.array([0.0, 0.0, 1.0]))
        lhs = uu[0:n, None] ** 2 * axes
        rhs = jnp.einsum("nkj,j->nk", jnp.asarray(cfg.P), configs.forward(cfg, uu))
        np.testing.assert_allclose(lhs, rhs, rtol=1e-12, atol=1e-9)


def random_state(rng):
    x = np.zeros(12)
    x[0:3] = rng.normal(size=3)
    x[3:6] = rng.uniform(-1.2, 1.2, 3)
    x[6:12] = rng.normal(size=6)
    return jnp.asarray(x)


@pytest.mark.parametrize("name", FULL)
def test_affine_form_matches_autodiff(name):
    cfg = configs.get_config(name)
    rng = np.random.default_rng(2)
    for _ in range(10):
        x = random_state(rng)
        acc_of_v = lambda v, x=x: plant.accelerations_from_wrench(P64, x, configs.G_b(cfg, P64) @ v)  # noqa: E731
        v = jnp.asarray(rng.normal(size=cfg.nv) * 4e5)
        G_ad = jax.jacfwd(acc_of_v)(v)
        b_ad = acc_of_v(v) - G_ad @ v
        np.testing.assert_allclose(plant.affine_G(cfg, P64, x), G_ad, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(plant.affine_b(P64, x), b_ad, rtol=1e-9, atol=1e-9)
        # and through the actuator values u: same accelerations
        u = configs.inverse(cfg, v)
        np.testing.assert_allclose(plant.accelerations(cfg, P64, x, u),
                                   plant.affine_b(P64, x) + plant.affine_G(cfg, P64, x) @ v, rtol=1e-9, atol=1e-9)
        # the closed-form inverse dynamics is T^{-1} (acc - b)
        acc = jnp.asarray(rng.normal(size=6))
        np.testing.assert_allclose(plant.inverse_dynamics(P64, x, acc),
                                   jnp.linalg.solve(plant.T_matrix(P64, x), acc - plant.affine_b(P64, x)),
                                   rtol=1e-9, atol=1e-9)


def free_body_run(x0, dt, T):
    p = P64._replace(g=jnp.asarray(0.0, F64))
    f = lambda x: plant.state_derivative(p, x, jnp.zeros(6, F64), None)  # noqa: E731
    step = jax.jit(lambda x, _: (rk4_step(f, x, dt), x))
    xT, xs = jax.lax.scan(step, x0, None, length=round(T / dt))
    return p, xT, xs


def energy_momentum(p, x):
    w = frames.W(x[3:6]) @ x[9:12]
    return 0.5 * jnp.sum(p.J * w * w), frames.R_O(x[3:6]).T @ (p.J * w)


def test_free_rigid_body_conserves_energy_and_momentum():
    x0 = jnp.zeros(12, F64).at[3:6].set(jnp.array([0.1, -0.2, 0.3])).at[9:12].set(jnp.array([0.4, 0.2, 2.0]))
    p, xT, _ = free_body_run(x0, 1e-3, 10.0)
    E0, L0 = energy_momentum(p, x0)
    E1, L1 = energy_momentum(p, xT)
    assert abs(E1 - E0) / E0 < 1e-9
    assert float(jnp.linalg.norm(L1 - L0) / jnp.linalg.norm(L0)) < 1e-9
    assert float(jnp.max(jnp.abs(xT[3:6] - x0[3:6]))) > 0.1  # it did rotate


def test_rk4_fourth_order():
    x0 = jnp.zeros(12, F64).at[3:6].set(jnp.array([0.1, -0.2, 0.3])).at[9:12].set(jnp.array([2.0, -1.5, 3.0]))
    _, ref, _ = free_body_run(x0, 1e-4, 1.0)
    errs = [float(jnp.max(jnp.abs(free_body_run(x0, dt, 1.0)[1] - ref))) for dt in (0.02, 0.01, 0.005)]
    r1, r2 = errs[0] / errs[1], errs[1] / errs[2]
    assert 13.0 < r1 < 19.0 and 13.0 < r2 < 19.0, errs


@pytest.mark.parametrize("name", FULL)
def test_hover_is_equilibrium(name):
    cfg = configs.get_config(name)
    x = jnp.zeros(12, F64).at[2].set(2.0).at[5].set(0.7)  # level, any heading
    v = allocation.min_norm_solve(plant.affine_G(cfg, P64, x), -plant.affine_b(P64, x))
    u = configs.inverse(cfg, v)
    acc = plant.accelerations(cfg, P64, x, u)
    assert float(jnp.max(jnp.abs(acc))) < 1e-9
    np.testing.assert_allclose(u[0:4], hover_speed(P64), rtol=1e-9)
    np.testing.assert_allclose(u[4:], 0.0, atol=1e-12)


def open_loop(name, dtype, T=10.0, dt=1e-3):
    """10 s open loop from hover with a small servo offset and a speed offset (a slow drift)."""
    cfg = configs.get_config(name)
    p = default_params(dtype)
    x0 = jnp.zeros(12, dtype).at[2].set(2.0)
    v = allocation.min_norm_solve(plant.affine_G(cfg, p, x0), -plant.affine_b(p, x0), scale=p.k_f)
    u = configs.inverse(cfg, v).at[4].add(0.02).at[0].add(0.5)
    wr = configs.wrench(cfg, p, u)
    f = lambda x: plant.state_derivative(p, x, wr, None)  # noqa: E731
    xs = jax.lax.scan(lambda x, _: (rk4_step(f, x, dt), x), x0, None, length=round(T / dt))[1]
    return np.asarray(xs, np.float64)


@pytest.mark.parametrize("name", FULL)
def test_float32_matches_float64(name):
    """Tolerance: float32 rounding (eps 6e-8) in each of 1e4 RK4 steps of a smooth drift adds up
    at worst linearly, ~1e4 * 6e-8 = 6e-4 of the state's scale; we require 1e-3 of it."""
    a, b = open_loop(name, jnp.float32), open_loop(name, jnp.float64)
    scale = np.max(np.abs(b), axis=0) + 1e-3
    assert np.max(np.abs(b[:, 3:6])) > 0.05  # the run does move
    assert np.max(np.abs(a - b) / scale) < 1e-3


def test_bad_input_messages():
    with pytest.raises(ValueError, match="unknown configuration 'quad'"):
        configs.get_config("quad")
    with pytest.raises(ValueError, match="parameter m must be positive"):
        default_params(m=0.0)
    with pytest.raises(ValueError, match="parameter J must be positive"):
        default_params(J=(1e-2, -1e-2, 1e-2))
    with pytest.raises(ValueError, match="parameter k_f must be finite"):
        default_params(k_f=float("nan"))
    with pytest.raises(ValueError, match="unknown parameter"):
        default_params(mass=1.0)


def test_singular_attitude_is_a_status():
    sim = setup.make_sim("hedral", "smc", duration=0.2, dt=1e-3, eval_start=0.0)
    cell = setup.make_inputs(sim, {"kind": "hover", "position": [0, 0, 2], "attitude_deg": [0, 90, 0]}, dtype=F64)
    res = runner.run_draws(sim, cell, 0, np.arange(2), chunk=2)
    assert list(res["status"]) == [2, 2]  # singular_attitude
    for k in ("rms_pos", "npcf", "pcf", "max_att_deg"):  # no whole-flight metric for a failed draw
        assert np.all(np.isnan(res[k])), k
    for k in ("rms_pos_flown", "npcf_flown", "flown_time", "fail_time"):  # what it flew: finite, not NaN
        assert np.all(np.isfinite(res[k])), k
    np.testing.assert_allclose(res["fail_time"], sim.dt_c)  # it fails at its first control step


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="counts Linux memory maps")
def test_compiled_cache_is_bounded_and_releases_code(monkeypatch):
    """Each XLA:CPU executable holds memory maps (a rollout ~1400) and a process may hold
    vm.max_map_count (65530): omnijax.compiled keeps SIZE functions, and evicting one unmaps
    its code, where keeping them all grows the maps with every executable."""
    import gc

    from omnijax import compiled

    def nmaps():
        with open(f"/proc/{os.getpid()}/maps") as fh:
            return sum(1 for _ in fh)

    def build(k):
        return jax.jit(lambda x: jax.lax.fori_loop(0, 10, lambda i, y: jnp.sin(y) * k + jnp.cos(y * i), x))

    monkeypatch.setattr(compiled, "SIZE", 2)
    bounded = compiled.cached(build)
    x = jnp.ones(4)
    for k in range(3):
        bounded(float(k))(x)
    before = nmaps()
    for k in range(3, 33):
        bounded(float(k))(x)
    gc.collect()
    after_bounded = nmaps()
    kept = [build(float(k)) for k in range(33, 63)]
    for f in kept:
        f(x)
    after_kept = nmaps()
    assert after_bounded - before <= 6, (before, after_bounded)
    assert after_kept - after_bounded >= 30, (after_bounded, after_kept)  # the check can see executables
    assert bounded(32.0) is bounded(32.0)  # memoised


@pytest.mark.parametrize("shape", [(3, 3), (6, 8), (12, 6)])
def test_unrolled_matvecs_equal_numpy(shape):
    """frames.mv / mtv (the hot path's sums of products, instead of batched dots) against NumPy's
    matrix products, float64, and under vmap."""
    rng = np.random.default_rng(7)
    eps = np.finfo(np.float64).eps

    def close(got, A, x):  # the forward error bound of a sum of n products: n eps |A| |x|
        assert np.all(np.abs(np.asarray(got) - A @ x) <= A.shape[1] * eps * (np.abs(A) @ np.abs(x)))

    M, v, w = rng.normal(size=shape), rng.normal(size=shape[1]), rng.normal(size=shape[0])
    close(frames.mv(jnp.asarray(M, F64), jnp.asarray(v, F64)), M, v)
    close(frames.mtv(jnp.asarray(M, F64), jnp.asarray(w, F64)), M.T, w)
    Ms, vs = rng.normal(size=(5, *shape)), rng.normal(size=(5, shape[1]))
    got = np.asarray(jax.vmap(frames.mv)(jnp.asarray(Ms, F64), jnp.asarray(vs, F64)))
    for b in range(5):
        close(got[b], Ms[b], vs[b])


def test_runner_batch_per_backend():
    """The draws per runner call come from the backend's policy (``omnijax.chunks``): CPU's
    measured 1024 (tests/test_chunks.py: an accelerator's)."""
    from omnijax import chunks

    assert runner.batch_size(jax.local_devices()) == chunks.CPU_BATCH


@pytest.mark.parametrize("name", sorted(configs.CONFIGS))
def test_G_b_pattern_holds_every_nonzero_entry(name):
    """configs.G_b_pattern, built from the configuration's constant matrices, against G_b itself at
    random parameters (l, e of either sign, k_f, k_m): off the pattern G_b is zero to round-off (the
    hexarotor's 60-degree arms cancel to 1e-22 there), on it nonzero; G_b_host (numpy, from the same
    terms: the rank check's) equals G_b; G_b_entries is G_b with None
    off the pattern, and plant.actuation gives the same wrench from either."""
    cfg = configs.get_config(name)
    pattern = np.array(configs.G_b_pattern(cfg))
    rng = np.random.default_rng(3)
    for _ in range(5):
        p = default_params(F64)._replace(**{k: jnp.asarray(v, F64) for k, v in dict(
            l=rng.uniform(0.1, 1.0), e=rng.uniform(-0.2, 0.2), k_f=rng.uniform(1e-6, 1e-5),
            k_m=rng.uniform(1e-7, 1e-6)).items()})
        G = np.asarray(configs.G_b(cfg, p))
        assert np.all(np.abs(G[~pattern]) <= 1e-15 * np.abs(G).max()) and np.all(G[pattern] != 0)
        np.testing.assert_allclose(configs.G_b_host(cfg, p), G, rtol=1e-13, atol=1e-15 * np.abs(G).max())
        entries = configs.G_b_entries(cfg, p)
        assert all((e is None) == (not nz) for row, prow in zip(entries, pattern) for e, nz in zip(row, prow))
        u = jnp.asarray(np.concatenate([rng.uniform(300, 900, cfg.n_rotors), rng.uniform(-1, 1, cfg.n_servos)]))
        u_dot = jnp.asarray(rng.normal(size=cfg.nv))
        full = plant.actuation(cfg, p, configs.G_b(cfg, p), u, u_dot)
        skipped = plant.actuation(cfg, p, entries, u, u_dot)
        np.testing.assert_allclose(np.stack(skipped[0]), np.stack(full[0]), rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(np.asarray(configs.wrench(cfg, p, u)), np.stack(skipped[0]), rtol=1e-12, atol=1e-12)
