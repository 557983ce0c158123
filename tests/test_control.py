"""Issue 3: controllers, allocation, maneuvers, metrics, bad input."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import configs, control, metrics, plant, rollout, runner, setup, trajectories
from omnijax.control import allocation
from omnijax.params import default_params

F64 = jnp.float64
P64 = default_params(F64)
FULL = ("hedral", "tilt", "tilt_hedral")


@pytest.mark.parametrize("controller,pos_tol,att_tol", [("smc", 1e-3, 0.05), ("pid", 0.02, 1.0)])
@pytest.mark.parametrize("name", FULL)
def test_tracking_without_uncertainty(name, controller, pos_tol, att_tol):
    """RMS errors after a 5 s transient, for maneuvers 1-4 (10 s horizon, float32 as in production)."""
    sim = setup.make_sim(name, controller, duration=10.0, dt=1e-3, eval_start=5.0)
    for m in ("m1", "m2", "m3", "m4"):
        res = runner.run_draws(sim, setup.make_inputs(sim, m), 0, np.arange(2), chunk=2)
        assert res["status"][0] == metrics.OK, (name, controller, m)
        assert res["rms_pos"][0] < pos_tol, (name, controller, m, res["rms_pos"][0])
        assert res["rms_att_deg"][0] < att_tol, (name, controller, m, res["rms_att_deg"][0])


@pytest.mark.parametrize("controller", ["smc", "pid"])
def test_half_tilt_is_refused(controller):
    with pytest.raises(ValueError, match=r"'half_tilt' is under-actuated: rank\(G_b\) = 5"):
        setup.make_sim("half_tilt", controller, duration=1.0, eval_start=0.0)
    with pytest.raises(ValueError, match="under-actuated"):
        control.make_controller(controller, "half_tilt")


def test_fast_allocation_is_min_norm_pinv():
    rng = np.random.default_rng(3)
    for name in FULL:
        cfg = configs.get_config(name)
        for _ in range(5):
            x = jnp.asarray(np.r_[rng.normal(size=3), rng.uniform(-1, 1, 3), rng.normal(size=6)])
            G = plant.affine_G(cfg, P64, x)
            w = jnp.asarray(rng.normal(size=6))
            v = allocation.min_norm_solve(G, w, scale=P64.k_f)
            np.testing.assert_allclose(v, jnp.linalg.pinv(G) @ w, rtol=1e-8)
            np.testing.assert_allclose(G @ v, w, rtol=1e-8, atol=1e-10)
            # no null-space direction lowers the norm
            _, _, Vt = np.linalg.svd(np.asarray(G))
            for n in Vt[6:]:
                for eps in (1e3, -1e3, 1.0):
                    assert np.linalg.norm(v + eps * n) >= np.linalg.norm(v) * (1 - 1e-12)
            # NOTES point 3: min-norm of G v = w equals G_b^+ T^{-1} w
            v_b = allocation.pinv_rows(configs.G_b(cfg, P64), scale=P64.k_f) @ plant.inverse_dynamics(
                P64, x, w + plant.affine_b(P64, x))
            np.testing.assert_allclose(v_b, v, rtol=1e-8)


def test_allocation_keeps_float32_precision():
    cfg = configs.get_config("tilt_hedral")
    p32 = default_params(jnp.float32)
    Gb32 = configs.G_b(cfg, p32)
    w = jnp.asarray([0.3, -0.2, 9.81, 0.01, -0.02, 0.005], jnp.float32)
    v32 = allocation.min_norm_solve(Gb32, w, scale=p32.k_f)
    v64 = np.linalg.pinv(np.asarray(configs.G_b(cfg, P64))) @ np.asarray(w, np.float64)
    np.testing.assert_allclose(np.asarray(v32, np.float64), v64, rtol=1e-5, atol=1e-5 * np.abs(v64).max())


def test_hover_npcf_is_one():
    sim = setup.make_sim("hedral", "smc", duration=5.0, dt=1e-3, eval_start=0.0)
    for ctrl in ("smc", "pid"):
        sim = setup.make_sim("hedral", ctrl, duration=5.0, dt=1e-3, eval_start=0.0)
        res = runner.run_draws(sim, setup.make_inputs(sim, {"kind": "hover"}, dtype=F64), 0, np.arange(2), chunk=2)
        assert abs(res["npcf"][0] - 1.0) < 1e-6


def test_cf_definition():
    assert metrics.cf(1.0, 1.0) == 0.0
    assert metrics.cf(1.0, 3.0) == pytest.approx(100.0)


@pytest.mark.parametrize("m", ["m1", "m2", "m3", "m4", {"kind": "helix", "radius": 1.5, "period": 20},
                               {"kind": "sinusoid", "amplitude": 0.5, "omega": 1.1, "phase": 0.3}])
def test_maneuver_derivatives(m):
    traj = trajectories.Trajectory(*(jnp.asarray(a, F64) for a in trajectories.get_maneuver(m)))
    h = 1e-5
    for t in (0.0, 1.3, 7.7, 22.0):
        xd, v, a = trajectories.reference(traj, t)
        xp, vp, _ = trajectories.reference(traj, t + h)
        xm, vm, _ = trajectories.reference(traj, t - h)
        np.testing.assert_allclose(v, (xp - xm) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(a, (vp - vm) / (2 * h), atol=1e-8)


def test_maneuver_4_geometry():
    traj = trajectories.Trajectory(*(jnp.asarray(a, F64) for a in trajectories.get_maneuver("m4")))
    for t in np.linspace(0, 30, 7):
        xd, _, _ = trajectories.reference(traj, t)
        assert float(jnp.hypot(xd[0], xd[1])) == pytest.approx(2.0)
        # heading points at the helix axis: body x axis (R_O^T e_x) is along -position
        fwd = np.asarray(jnp.array([jnp.cos(xd[5]), jnp.sin(xd[5])]))
        assert fwd @ (-np.asarray(xd[0:2]) / 2.0) == pytest.approx(1.0)
    assert float(trajectories.reference(traj, 30.0)[0][2]) == pytest.approx(3.0)


def test_control_rate_zero_order_hold():
    sim = setup.make_sim("hedral", "smc", duration=10.0, dt=1e-3, control_dt=2e-3, eval_start=5.0)
    assert sim.n_sub == 2 and sim.n_steps == 5000
    res = runner.run_draws(sim, setup.make_inputs(sim, "m3"), 0, np.arange(2), chunk=2)
    assert res["status"][0] == metrics.OK and res["rms_pos"][0] < 1e-3


def test_saturation_fraction_reported():
    """1.5 s: with these bounds the draw diverges at 1.98 s, and a failed draw reports no
    whole-flight fraction (NaN)."""
    sim = setup.make_sim("hedral", "smc", duration=1.5, dt=1e-3, eval_start=0.0)
    res = runner.run_draws(sim, setup.make_inputs(sim, "m3", omega_max=650.0, angle_max_deg=5.0), 0, np.arange(2),
                           chunk=2)
    assert res["status"][0] == metrics.OK and res["sat_omega_frac"][0] > 0.1 and res["sat_angle_frac"][0] > 0.1
    free = runner.run_draws(sim, setup.make_inputs(sim, "m3"), 0, np.arange(2), chunk=2)
    assert free["sat_omega_frac"][0] == 0.0 and free["sat_angle_frac"][0] == 0.0


def test_bad_input_messages():
    with pytest.raises(ValueError, match="unknown maneuver 'm9'"):
        trajectories.get_maneuver("m9")
    with pytest.raises(ValueError, match="unknown controller 'lqr'"):
        setup.make_sim("hedral", "lqr", duration=1.0, eval_start=0.0)
    with pytest.raises(ValueError, match="smc gain 'lam' must be positive"):
        control.make_gains("smc", {"lam": [1, 1, 1, 0, 1, 1]})
    with pytest.raises(ValueError, match="pid gain 'kP' must be positive"):
        control.make_gains("pid", {"kP": -1.0})
    with pytest.raises(ValueError, match="smc gain 'k' must be non-negative"):
        control.make_gains("smc", {"k": -2.0})
    with pytest.raises(ValueError, match="whole multiple of the plant step"):
        setup.make_sim("hedral", "smc", duration=1.0, dt=1e-3, control_dt=1.5e-3, eval_start=0.0)
    with pytest.raises(ValueError, match="unknown smc gain"):
        control.make_gains("smc", {"kP": 1.0})


def test_external_controller_api_matches_rollout():
    """The bound Controller (used by external plants) computes the rollout's first command."""
    ctrl = control.make_controller("smc", "tilt", default_params(F64))
    ref = trajectories.reference_fn("m3")
    x0 = jnp.concatenate([ref(0.0)[0], ref(0.0)[1]])  # the rollout starts on the reference (sim.initial)
    _, u = ctrl.step(ctrl.init(), x0, ref(0.0))
    sim = setup.make_sim("tilt", "smc", duration=0.002, dt=1e-3, record=True, eval_start=0.0)
    cell = setup.make_inputs(sim, "m3", dtype=F64)
    _, _, series = jax.jit(rollout.rollout, static_argnums=0)(sim, cell, 1.0, jax.random.PRNGKey(0))
    np.testing.assert_allclose(series[3][0], u, rtol=1e-12)
