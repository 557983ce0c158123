"""Issue 11: the full gyroscopic reaction, actuators inside the integrator, exact long sums,
honest rows, and the readings of the paper's uncertainties (each shown in the right direction
and size)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import actuators, configs, engine, frames, metrics, perturbations, plant, runner, setup, turbulence
from omnijax.integrate import rk4_step_inputs
from omnijax.params import default_params

F64 = jnp.float64
FULL = ("hedral", "tilt", "tilt_hedral")


# -- the full gyroscopic reaction -----------------------------------------------------------

def _prescribed(cfg, t):
    """Rotor speeds ramping and servos sweeping, with their exact rates."""
    n = jnp.arange(4.0)
    om = 600.0 + 100.0 * jnp.sin(0.8 * t + n)
    om_d = 80.0 * jnp.cos(0.8 * t + n)
    ns = cfg.nv - 4
    m = jnp.arange(float(ns))
    ang = 0.4 * jnp.sin(0.7 * t + 0.9 * m)
    ang_d = 0.28 * jnp.cos(0.7 * t + 0.9 * m)
    return jnp.concatenate([om, ang]), jnp.concatenate([om_d, ang_d])


def _free_flight(cfg, p, with_dh_dt=True, T=10.0, dt=2.5e-4):
    def f(x, t):
        u, u_d = _prescribed(cfg, t)
        if with_dh_dt:
            return jnp.concatenate([x[6:12], plant.accelerations(cfg, p, x, u, u_dot=u_d)])
        wr = configs.wrench(cfg, p, u).at[3:6].add(-frames.cross(plant.body_rate(x), plant.rotor_momentum(cfg, p, u)))
        return jnp.concatenate([x[6:12], plant.accelerations_from_wrench(p, x, wr)])

    def step(x, k):
        t = k * dt
        return rk4_step_inputs(f, x, dt, t, t + 0.5 * dt, t + dt), None

    x0 = jnp.zeros(12, F64).at[3:6].set(jnp.array([0.1, -0.2, 0.3])).at[9:12].set(jnp.array([0.2, 0.1, 0.3]))
    xT = jax.lax.scan(step, x0, jnp.arange(round(T / dt), dtype=F64))[0]

    def L(x, t):  # total angular momentum of body plus rotors, inertial axes
        w = plant.body_rate(x)
        return frames.R_O(x[3:6]).T @ (p.J * w + plant.rotor_momentum(cfg, p, _prescribed(cfg, t)[0]))

    return L(x0, 0.0), L(xT, T), xT


@pytest.mark.parametrize("name", FULL)
def test_total_angular_momentum_is_conserved_only_with_dh_dt(name):
    """Free body (k_f = k_m = 0, no gravity), rotors ramping, servos sweeping: R_O^T (J omega + h)
    is conserved to 1e-9 over 10 s with -(omega x h + dh/dt); with dh/dt dropped it is not. The
    residual is RK4's (it falls 16x per halving of dt: 7.5e-8 at 1 ms, 2.9e-10 at 0.25 ms)."""
    cfg = configs.get_config(name)
    p = default_params(F64, g=1.0, k_f=1.0, k_m=1.0)._replace(g=jnp.asarray(0.0), k_f=jnp.asarray(0.0),
                                                               k_m=jnp.asarray(0.0))
    L0, L1, xT = _free_flight(cfg, p)
    assert abs(float(jnp.cos(xT[4]))) > 0.2  # stayed clear of the Euler singularity
    assert float(jnp.linalg.norm(L1 - L0) / jnp.linalg.norm(L0)) < 1e-9
    L0, L1, _ = _free_flight(cfg, p, with_dh_dt=False)
    assert float(jnp.linalg.norm(L1 - L0) / jnp.linalg.norm(L0)) > 1e-2


def test_actuator_jump_exchanges_momentum_with_the_body():
    """A lag-free actuator jump: the body takes the rotors' momentum change (total kept)."""
    cfg = configs.get_config("tilt_hedral")
    p = default_params(F64)
    x = jnp.zeros(12, F64).at[3:6].set(jnp.array([0.2, 0.3, -0.4])).at[9:12].set(jnp.array([0.3, -0.2, 0.5]))
    ua = jnp.concatenate([jnp.array([600.0, 620.0, 640.0, 660.0]), jnp.full(8, 0.1)])
    ub = jnp.concatenate([jnp.array([700.0, 560.0, 650.0, 600.0]), jnp.linspace(-0.5, 0.5, 8)])
    y = plant.rotor_exchange(cfg, p, x, ua, ub)
    total = lambda xx, u: p.J * plant.body_rate(xx) + plant.rotor_momentum(cfg, p, u)  # noqa: E731
    np.testing.assert_allclose(total(y, ub), total(x, ua), rtol=0, atol=1e-15)
    assert float(jnp.max(jnp.abs(y - x))) > 1e-3


def test_actuator_shortcut_gives_the_full_solution():
    """A cell whose perturbations give no actuator a lag or a rate limit flies the static
    shortcut (``rollout.actuator_stage`` with dynamics False): the same rows as the full
    closed-form solution, float64, to 1e-10 (Tilt-Hedral, maneuver 3, 0.5 s, actuator errors,
    mass and the lag-free gyroscopic jumps on)."""
    specs = ["mass", "bldc_error", "servo_error", "gyroscopic"]
    assert not perturbations.actuator_dynamics(specs)
    assert perturbations.actuator_dynamics(["mass", "servo_delay"]) and perturbations.actuator_dynamics(["bldc_delay"])
    assert not engine.build({"config": "hedral", "perturbations": specs})[0].actuator_dynamics
    full = setup.make_sim("tilt_hedral", "smc", duration=0.5, eval_start=0.0)
    cell = setup.make_inputs(full, "m3", perturbations_spec=specs, dtype=F64)
    a, b = (runner.run_draws(s, cell, 3, np.arange(4), chunk=4) for s in (full, full._replace(actuator_dynamics=False)))
    assert np.any(a["status"] == 0) and np.ptp(a["bldc_gain_1"]) > 0
    for k in a:
        np.testing.assert_allclose(np.asarray(b[k], float), np.asarray(a[k], float), rtol=1e-10, atol=1e-13, err_msg=k)


def test_lag_free_rotor_jumps_are_counted_once_in_the_rollout():
    """With the gyroscopic kind and no actuator lag, each command jump moves momentum from the rotors
    to the body once (``plant.rotor_exchange``), not again as a rate: the flight does not depend
    on the plant step (a rate counted at the stage times would grow as 1/dt)."""
    spec = ["gyroscopic"]
    a, b = (_tilt_m3(dt, spec, 1.0) for dt in (1e-3, 2.5e-4))
    assert a == pytest.approx(b, rel=1e-5) and a > 1e-3


# -- actuators inside the integrator ---------------------------------------------------------

@pytest.mark.parametrize("tau,rate", [(0.01, math.inf), (0.01, 20.0), (0.0, 20.0), (0.0, math.inf), (1e-4, 2e3)])
def test_lag_closed_form_matches_a_fine_integration(tau, rate):
    """y' = clip((c - y)/tau, -r, r): the closed form against 2e5 small Euler steps."""
    n = 1
    a = actuators.ActuatorParams(*(jnp.full(n, v, F64) for v in (tau, 0, rate, 1.0, 0.0, -10.0, 10.0)))
    a = a._replace(delay=jnp.zeros(n, jnp.int32))
    y0, c, T = jnp.array([0.2], F64), jnp.array([0.9], F64), 0.05
    seg = actuators.segment(actuators.lag_constants(a, T), y0, c)
    h = T / 200000
    ys, t = [], 0.0
    ts = np.linspace(0, T, 6)[1:]
    yy = 0.2
    for s in ts:
        m = round((s - t) / h)
        for _ in range(m):
            d = (0.9 - yy) / tau if tau > 0 else math.copysign(math.inf, 0.9 - yy) if abs(0.9 - yy) > 1e-12 else 0.0
            yy += h * float(np.clip(d, -rate, rate)) if math.isfinite(np.clip(d, -rate, rate)) else (0.9 - yy)
        t = s
        ys.append(yy)
    got = np.array([float(actuators.output(seg, s)[0][0]) for s in ts])
    np.testing.assert_allclose(got, ys, atol=2e-5)
    # the rate is the derivative of the value
    s, e = 0.013, 1e-7
    num = (actuators.output(seg, s + e)[0] - actuators.output(seg, s - e)[0]) / (2 * e)
    np.testing.assert_allclose(actuators.output(seg, s)[1], num, rtol=1e-5, atol=1e-6)


def test_start_value_is_the_solution_at_the_step_start():
    """``actuators.start_value`` (no exponential) equals ``output(g, 0)`` bit for bit, float32, on
    channels with and without lag, rate limit, ramp, and with targets above, below and at y0."""
    f = jnp.float32
    tau = jnp.array([0.0, 0.02, 0.02, 0.0, 1e-4, 0.05, 0.02, 0.0], f)
    rate = jnp.array([jnp.inf, jnp.inf, 5.0, 5.0, 3.0, 1e3, 40.0, jnp.inf], f)
    n = tau.shape[0]
    rest = (jnp.full(n, v, f) for v in (1.0, 0.0, -10.0, 10.0))  # gain, offset, lo, hi
    a = actuators.ActuatorParams(tau, jnp.zeros(n, jnp.int32), rate, *rest)
    y0 = jnp.array([0.2, -1.0, 0.3, 2.0, 0.0, 7.0, 0.5, 1.0], f)
    c = jnp.array([0.9, 3.0, -0.4, 1.5, 0.0, 6.0, 0.5 + 1e-6, 1.0], f)
    seg = actuators.segment(actuators.lag_constants(a, 1e-3), y0, c)
    assert bool(jnp.any(seg.t1 > 0)) and bool(jnp.any(seg.t1 == 0))  # both branches
    np.testing.assert_array_equal(actuators.start_value(seg), actuators.output(seg, jnp.zeros((), f))[0])


@pytest.mark.parametrize("dtype,rtol", [(F64, 1e-13), (jnp.float32, 2e-6)])
def test_stage_values_are_the_closed_form_at_the_stage_times(dtype, rtol):
    """``actuators._stages`` (one exponential per channel, the decay at dt from the decay at dt/2)
    gives ``output`` at dt/2 and dt, y(0+) and the Simpson-exact first stage from ``integral``
    (with expm1), on channels whose ramp ends at 0, inside either half of the step, past it, and
    without lag or without rate limit."""
    dt = 1e-3
    tau = jnp.array([0.02, 0.02, 0.02, 0.02, 1e-4, 1e-4, 0.0, 0.0, 0.05, 2e-6], dtype)
    rate = jnp.array([jnp.inf, 30.0, 60.0, 1.0, 2e3, jnp.inf, 40.0, jnp.inf, 1e3, 5e2], dtype)
    n = tau.shape[0]
    rest = (jnp.full(n, v, dtype) for v in (1.0, 0.0, -10.0, 10.0))  # gain, offset, lo, hi
    a = actuators.ActuatorParams(tau, jnp.zeros(n, jnp.int32), rate, *rest)
    y0 = jnp.array([0.2, -1.0, 0.3, 2.0, 0.0, 7.0, 0.5, 1.0, 3.0, 0.1], dtype)
    c = jnp.array([0.9, 0.0, 0.3 - 0.64, 1.9, 3.0, 6.0, 0.51, 1.2, 2.0, 0.4], dtype)
    g = actuators.segment(actuators.lag_constants(a, dt), y0, c)
    t1 = np.asarray(g.t1)
    assert np.any(t1 == 0) and np.any((0 < t1) & (t1 < dt / 2)) and np.any((dt / 2 < t1) & (t1 < dt))
    assert np.any(t1 > dt)
    (y_0, yd_0), (y_h, yd_h), (y_1, yd_1), y_p = actuators._stages(g, jnp.asarray(dt, dtype))
    half, end = actuators.output(g, jnp.asarray(dt / 2, dtype)), actuators.output(g, jnp.asarray(dt, dtype))
    want_p = actuators.output(g, jnp.zeros((), dtype))[0]
    want_0 = 6.0 * actuators.integral(g, jnp.asarray(dt, dtype)) / dt - 4.0 * half[0] - end[0]
    want_d0 = 6.0 * (end[0] - want_p) / dt - 4.0 * half[1] - end[1]
    scale = np.abs(np.asarray(c - y0)) + np.abs(np.asarray(y0))
    for got, want, rate_scale in ((y_h, half[0], 1), (yd_h, half[1], 1 / dt), (y_1, end[0], 1), (yd_1, end[1], 1 / dt),
                                  (y_p, want_p, 1), (y_0, want_0, 1), (yd_0, want_d0, 1 / dt)):
        np.testing.assert_allclose(got, want, rtol=rtol, atol=float(rtol * scale.max() * rate_scale))


def test_lag_in_applied_units_is_the_error_applied_to_the_lag():
    """``actuators.stages`` runs the lag on z = gain y + offset (rate limit |gain| r): it equals
    the lag in command units with the error and the clamp applied after it (``applied``), on
    channels with gains above, below 1, negative and zero, offsets, ramps, clamps, and without
    lag or rate limit (float64)."""
    dt = 1e-3
    tau = jnp.array([0.02, 0.02, 0.0, 1e-4, 0.05, 0.02, 0.0, 0.01], F64)
    rate = jnp.array([30.0, jnp.inf, 40.0, 2e3, 1e3, 60.0, jnp.inf, 20.0], F64)
    gain = jnp.array([1.05, 0.9, -0.8, 1.0, 1.2, 0.0, 0.97, -1.1], F64)
    offset = jnp.array([0.0, 0.3, -0.2, 0.1, 0.0, 0.4, 0.05, 0.0], F64)
    n = tau.shape[0]
    lo, hi = jnp.full(n, -1.5, F64), jnp.array([10.0, 10.0, 10.0, 10.0, 2.1, 10.0, 1.3, 10.0], F64)
    a = actuators.ActuatorParams(tau, jnp.zeros(n, jnp.int32), rate, gain, offset, lo, hi)
    y0 = jnp.array([0.2, -1.0, 0.3, 0.0, 1.0, 0.5, 1.0, 0.7], F64)
    c = jnp.array([0.9, 0.0, -0.34, 3.0, 2.5, 0.9, 1.6, 0.2], F64)
    cmd = a._replace(gain=jnp.ones(n, F64), offset=jnp.zeros(n, F64))  # the lag in command units
    (y_0, yd_0), (y_h, yd_h), (y_1, yd_1), y_p = actuators._stages(
        actuators.segment(actuators.lag_constants(cmd, dt), y0, c), jnp.asarray(dt, F64))
    want = [actuators.applied(a, y, yd) for y, yd in ((y_0, yd_0), (y_h, yd_h), (y_1, yd_1))]
    z1, u, ud, sat, u_start = actuators.stages(a, actuators.lag_constants(a, dt), y0 * gain + offset, c, dt)
    assert bool(jnp.any(want[2][2])) and not bool(jnp.all(want[2][2]))  # some channels clamped
    np.testing.assert_allclose(z1, y_1 * gain + offset, rtol=1e-12, atol=1e-12)
    for k in range(3):
        np.testing.assert_allclose(u[k], want[k][0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ud[k], want[k][1], rtol=1e-10, atol=1e-9)
    np.testing.assert_array_equal(sat, want[0][2] | want[1][2] | want[2][2])
    np.testing.assert_allclose(u_start, actuators.applied(a, y_p, yd_0)[0], rtol=1e-12, atol=1e-12)


def _tilt_m3(dt, pert, duration=5.0, quantity="rms_att_deg", kappa=1.0):
    sim = setup.make_sim("tilt", "smc", duration=duration, dt=dt, control_dt=1e-3, eval_start=0.0)
    cell = setup.make_inputs(sim, "m3", perturbations_spec=pert, dtype=F64)
    return float(runner.run_draws(sim, cell, 0, np.arange(1), chunk=1, kappa=kappa)[quantity][0])


def test_plant_step_converges_at_fourth_order_with_a_servo_lag():
    """Tilt, maneuver 3, 3 s, control every 1 ms, 10 ms servo lag: halving the plant step, the
    successive differences of rms_att_deg shrink by >= 3.5 (they shrank by ~2 when the body
    saw the lag's end-of-step value), and dt = 1 ms is within 0.2 % of the converged value."""
    pert = [{"kind": "servo_delay", "reading": "lag", "magnitude": 0.01}]
    vals = [_tilt_m3(dt, pert, 3.0) for dt in (1e-3, 5e-4, 2.5e-4, 1.25e-4)]
    d = np.abs(np.diff(vals))
    assert d[0] / d[1] >= 3.5 and d[1] / d[2] >= 3.5, (vals, d)
    assert abs(vals[0] - vals[-1]) / abs(vals[-1]) < 2e-3, vals


def test_bldc_lag_shorter_than_the_step_has_its_size():
    """A 100 us BLDC lag at dt = 1 ms changes the flight as much as a fine-step (31.25 us)
    reference says (the end-of-step value held over the step made it nearly invisible)."""
    pert = [{"kind": "bldc_delay", "magnitude": 1e-4}]
    effect = {dt: _tilt_m3(dt, pert, 2.0, "npcf") - _tilt_m3(dt, [], 2.0, "npcf") for dt in (1e-3, 3.125e-5)}
    assert abs(effect[3.125e-5]) > 1e-9
    assert effect[1e-3] == pytest.approx(effect[3.125e-5], rel=0.05), effect


# -- exact long sums -------------------------------------------------------------------------

def test_float32_long_hover_npcf_is_one():
    """125.664 s level hover in float32: NPCF = 1 within 1e-5 (a naive float32 sum gave 0.99886)."""
    sim = setup.make_sim("hedral", "smc", duration=125.664, dt=1e-3, eval_start=5.0)
    cell = setup.make_inputs(sim, {"kind": "hover", "position": [0, 0, 2]}, dtype=jnp.float32)
    res = runner.run_draws(sim, cell, 0, np.arange(1), chunk=1)
    assert abs(float(res["npcf"][0]) - 1.0) < 1e-5


@pytest.mark.slow
def test_float32_and_float64_power_agree_over_a_long_flight():
    sim = setup.make_sim("tilt_hedral", "smc", duration=125.664, dt=1e-3, eval_start=5.0)
    out = {}
    for f in (jnp.float32, F64):
        cell = setup.make_inputs(sim, "m3", params={"e": 0.05}, dtype=f)
        out[f] = runner.run_draws(sim, cell, 0, np.arange(1), chunk=1)
    assert float(out[jnp.float32]["npcf"][0]) == pytest.approx(float(out[F64]["npcf"][0]), rel=1e-5)


# -- honest rows -----------------------------------------------------------------------------

def test_failed_rows_have_no_whole_flight_metric():
    """BLDC errors of 4-10 %: at kappa = 1 the draws diverge, at kappa = 10 they fly."""
    cell = {"config": "hedral", "controller": "smc", "maneuver": "m3", "seed": 1,
            "sim": {"duration": 6.0, "eval_start": 4.0}, "perturbations": ["bldc_error"]}
    sim, inputs = engine.build(cell)
    df = engine.rows(cell, runner.run_draws(sim, inputs, 1, np.arange(4), kappa=[1.0, 10.0, 1.0, 10.0],
                                            chunk=16))  # padded (free): the chunk of test_falsify.py's program
    bad, good = df[df.status_name != "ok"], df[df.status_name == "ok"]
    assert len(bad) and len(good), df.status_name.value_counts()
    metric_cols = [c for c in metrics.WHOLE_FLIGHT if c in df]
    assert len(metric_cols) >= 10
    assert bad[metric_cols].isna().all().all()
    assert good[metric_cols].notna().all().all()
    assert good["fail_time"].isna().all() and bad["fail_time"].notna().all()
    assert (bad["flown_time"] < 6.0).all() and np.allclose(good["flown_time"].astype(float), 6.0)


# -- the paper's uncertainties, read with care -----------------------------------------------

def _run(config, pert, maneuver="m3", duration=6.0, draws=4, kappa=1.0, controller="smc", eval_start=4.0, **kw):
    """One shared Sim for most tests below (6 s, evaluation from 4 s, 4 draws): one compilation."""
    sim = setup.make_sim(config, controller, duration=duration, dt=1e-3, eval_start=eval_start,
                         sequences=perturbations.has_sequences(pert), **kw)
    cell = setup.make_inputs(sim, maneuver, perturbations_spec=pert, dtype=F64)
    return runner.run_draws(sim, cell, 0, np.arange(draws), chunk=draws, kappa=kappa)


HOVER = {"kind": "hover", "position": [0, 0, 2]}


def test_random_direction_shrinks_the_rms_against_a_fixed_direction():
    fixed = _run("hedral", [{"kind": "random_disturbance", "direction": "axes", "sign": "positive"}], HOVER)
    turned = _run("hedral", [{"kind": "random_disturbance", "direction": "random"}], HOVER)
    assert np.median(turned["rms_pos"]) < 0.5 * np.median(fixed["rms_pos"])


def test_slew_rate_reading_destabilises_at_a_lower_gain_than_the_lag():
    """Both from rest on the moving maneuver-3 reference: the start-up transient asks the servos
    for fast moves. (Started on the reference, neither limit binds on maneuver 3 up to kappa 128:
    the slew-rate instability is a large-signal one.)"""
    kappas = np.array([1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0])

    def first_unstable(pert):
        r = _run("hedral", pert, draws=len(kappas), kappa=kappas, eval_start=0.0, initial="rest")
        bad = (r["status"] != metrics.OK) | ~(r["rms_att_deg"] < 1.0)
        return kappas[np.argmax(bad)] if bad.any() else np.inf

    slew = first_unstable([{"kind": "servo_delay", "reading": "slew_rate", "magnitude": 0.4}])
    lag = first_unstable([{"kind": "servo_delay", "reading": "lag", "magnitude": 0.01}])
    assert slew < lag, (slew, lag)
    assert slew <= 8.0  # near kappa = 3.8 (issue 11)


def test_servo_offset_acts_in_level_flight_where_the_gain_does_not():
    nominal = _run("hedral", [], HOVER)["rms_pos"][0]
    gain = _run("hedral", [{"kind": "servo_error", "reading": "gain", "magnitude": 0.05}], HOVER)
    offset = _run("hedral", [{"kind": "servo_error", "reading": "offset", "magnitude": 0.05}], HOVER)
    assert gain["rms_pos"][0] == pytest.approx(nominal, abs=1e-9)  # beta = 0: beta (1 + eps) = 0
    assert offset["rms_pos"][0] > 1e-4 + nominal


def test_thrust_reading_halves_the_speed_error():
    def err(on):
        spec = {"kind": "bldc_error", "on": on, "magnitude": 0.004, "sign": "positive"}
        return _run("hedral", [spec], HOVER)["rms_pos"][0]

    speed, thrust = err("speed"), err("thrust")
    assert speed > 1e-4
    assert thrust / speed == pytest.approx(0.5, rel=0.02)


def test_constant_torque_moves_the_attitude_as_the_boundary_layer_predicts():
    """e_ddot + lam e_dot = -k tanh(sigma s) + M / J at rest: s = atanh(M/(J k))/sigma, e = s/lam."""
    M = 0.004
    r = _run("hedral", [{"kind": "torque_disturbance", "magnitude": M, "sign": "positive"}], HOVER)
    p, g = default_params(F64), rollout_gains()
    e = np.array([math.atanh(M / p.J[i] / g.k[3 + i]) / g.sigma[3 + i] / g.lam[3 + i] for i in range(3)])
    assert r["rms_att_deg"][0] == pytest.approx(np.degrees(np.linalg.norm(e)), rel=0.03)


def rollout_gains():
    from omnijax import control

    return control.make_gains("smc", None, F64)


def test_dryden_gusts_reach_the_plant_with_their_intensity():
    sim = setup.make_sim("hedral", "smc", duration=600.0, dt=1e-3, eval_start=0.0)
    spec = [{"kind": "dryden_turbulence", "intensity": "moderate", "airspeed": 10.0, "drag": 0.3}]
    lim = setup.default_limits(sim.cfg, dtype=F64)
    d, _ = perturbations.sample(perturbations.build(spec, F64), default_params(F64), lim, perturbations.draw_key(0, 0),
                                8, sim.dt, sim.n_dist, sim.dt * sim.dist_every)
    su, sv, sw, *_ = turbulence.scales(turbulence.INTENSITY_W20["moderate"], 10.0)
    std = np.asarray(d.a_seq).std(axis=0) / 0.3
    np.testing.assert_allclose(std, [float(su), float(sv), float(sw)], rtol=0.35)  # 600 s of L/V ~ 7 s correlation


@pytest.mark.parametrize("spec,match", [
    ({"kind": "random_disturbance", "direction": "up"}, r"direction: expected one of \['axes', 'random'\]"),
    ({"kind": "random_disturbance", "sign": "negative"}, "sign: has no meaning with direction: random"),
    ({"kind": "servo_error", "reading": "bias"}, r"reading: expected one of \['gain', 'offset'\]"),
    ({"kind": "bldc_error", "on": "torque"}, r"on: expected one of \['speed', 'thrust'\]"),
    ({"kind": "servo_delay", "reading": "slew"}, r"reading: expected one of \['slew_rate', 'lag', 'transport'\]"),
    ({"kind": "servo_delay", "reading": "transport", "magnitude": {"normal": [0.01, 0.001]}}, "fixed or uniform"),
    ({"kind": "dryden_turbulence", "intensity": "storm"}, "intensity: expected one of"),
    ({"kind": "dryden_turbulence", "airspeed": 0}, "airspeed: expected a positive speed"),
])
def test_new_options_are_validated(spec, match):
    with pytest.raises(ValueError, match=match):
        perturbations.normalize([spec])


# -- initial state and anti-windup -----------------------------------------------------------

def test_reference_start_has_no_transient():
    # The draws (one flight, repeated) as in the tests above, so that each start shares their program.
    ref = _run("hedral", [], "m3", draws=4, eval_start=0.0, initial="reference")
    rest = _run("hedral", [], "m3", draws=8, eval_start=0.0, initial="rest")
    assert ref["max_pos"][0] < 1e-4 < 0.01 < rest["max_pos"][0]


def test_pid_anti_windup_keeps_the_rotors_off_their_limit():
    """A climb and descent of +-4 m that asks for more thrust than omega_max = 700 rad/s gives, with a
    large position integral gain: conditional integration cuts the time at the limit by more than
    half, and tracks no worse (the integral no longer charges while the rotors cannot respond)."""
    climb = {"kind": "sinusoid", "amplitude": [0, 0, 4.0, 0, 0, 0], "omega": [0, 0, 0.7, 0, 0, 0],
             "offset": [0, 0, 5, 0, 0, 0]}
    sim = setup.make_sim("tilt_hedral", "pid", duration=12.0, dt=1e-3, eval_start=0.0)
    out = {}
    for aw in (0.0, 1.0):
        cell = setup.make_inputs(sim, climb, gains={"anti_windup": aw, "kI": [30, 30, 30, 4, 4, 6]}, omega_max=700.0,
                                dtype=F64)
        out[aw] = runner.run_draws(sim, cell, 0, np.arange(2), chunk=2)
    assert out[0.0]["sat_omega_frac"][0] > 0.03  # the rotors do saturate without it
    assert out[1.0]["sat_omega_frac"][0] < 0.5 * out[0.0]["sat_omega_frac"][0]
    assert out[1.0]["rms_pos"][0] <= 1.01 * out[0.0]["rms_pos"][0]
