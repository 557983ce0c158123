"""Bound-aware allocation (issue 16): hovering at the edge of the servo ranges, equality with the
paper's min-norm allocation where no bound is active, the bounds, rates and shortest path."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import configs, control, plant, setup, simulate as S
from omnijax.control import allocation, bounded
from omnijax.params import default_params
from omnijax.sweep.schema import SweepError

EDGE = {"kind": "hover", "position": [0.0, 0.0, 2.0], "attitude_deg": [10.0, 85.0, 30.0]}


def _fly(config, maneuver, alloc, duration, controller="smc", perturbations=None, dt=1e-3, initial="reference"):
    view = S.cell_view(config, controller, maneuver, duration=duration, eval_start=0.0, dt=dt,
                       perturbations_spec=perturbations)
    view["sim"]["allocation"] = alloc
    view["sim"]["initial"] = initial
    return S.fly(S.check_view(view))


def _setup(name, dtype=jnp.float64, angle_max_deg=90.0, du=None):
    cfg = configs.get_config(name)
    p = default_params(dtype)
    lim = setup.default_limits(cfg, angle_max_deg=angle_max_deg, dtype=dtype)
    model = control.control_model(cfg, p, control.make_gains("smc", dtype=dtype), lim, du)
    return cfg, p, lim, model


def _hover_wrench(p, att_deg, dtype=jnp.float64):
    x = jnp.concatenate([jnp.zeros(3, dtype), jnp.asarray(np.radians(att_deg), dtype), jnp.zeros(6, dtype)])
    return plant.inverse_dynamics(p, x, jnp.zeros(6, dtype))


_dykstra = jax.jit(lambda cfg, bm, v, lo, hi: bounded.solve(cfg, bm, v, lo, hi, 4000), static_argnums=0)


@jax.jit
def _allocate_jit(cfg, model, w, u_prev, rate):
    v_star = model.Gb_pinv @ w
    return bounded.allocate(cfg, model.bounded, v_star, w / model.nominal.k_f, u_prev, rate)


_allocate_jit = jax.jit(_allocate_jit.__wrapped__, static_argnums=(0, 4))


def _allocate(cfg, model, w, u_prev=None, rate=False):
    u_prev = configs.inverse(cfg, model.Gb_pinv @ w) if u_prev is None else u_prev
    return _allocate_jit(cfg, model, w, u_prev, rate)


def test_tilt_hedral_holds_the_edge_hover_only_with_the_bounded_allocation():
    """Done-when: hover at (10, 85, 30) deg for 10 s. min-norm asks gamma_1 = 166.5 deg, is clamped
    to 90 deg and diverges; the bounded allocation holds it with every angle within +-90 deg."""
    good = _fly("tilt_hedral", EDGE, "bounded", 10.0)
    m = good.metrics
    assert m["status"] == 0, f"bounded: status {m['status']}, failed at {m['fail_time']} s"
    assert m["rms_att_deg"] < 0.5, f"bounded: RMS attitude error {m['rms_att_deg']} deg"
    assert m["rms_pos"] < 1e-3, f"bounded: RMS position error {m['rms_pos']} m"
    lim = math.radians(90.0) * (1 + 1e-6)
    assert np.abs(good.u[:, 4:]).max() <= lim, "bounded: a commanded servo angle beyond +-90 deg"
    assert np.abs(good.u_applied[:, 4:]).max() <= lim, "bounded: an applied servo angle beyond +-90 deg"
    assert m["sat_angle_frac"] == 0.0, "bounded: the actuators had to clamp an angle"
    assert m["range_limited_frac"] > 0.99, "the min-norm command should leave the range at every step here"
    bad = _fly("tilt_hedral", EDGE, "min_norm", 10.0).metrics
    assert bad["status"] == 1, f"min-norm was expected to diverge, status {bad['status']}"
    assert bad["fail_time"] < 1.0, bad["fail_time"]


def test_bounded_edge_hover_with_a_mass_error():
    """The same hover flown with a 10 % heavier plant than the controller's model (PID: its
    integral removes the offset): still ok, inside the ranges."""
    r = _fly("tilt_hedral", EDGE, "bounded", 5.0, controller="pid",
             perturbations=[{"kind": "mass", "magnitude": 0.1}])
    m = r.metrics
    assert m["status"] == 0, m
    assert m["rms_att_deg"] < 0.5, m["rms_att_deg"]
    assert np.abs(r.u[:, 4:]).max() <= math.radians(90.0) * (1 + 1e-6)


@pytest.mark.parametrize("config", ["tilt_hedral", "hedral"])  # Tilt runs Hedral's 8-input code path
def test_bounded_equals_min_norm_where_no_bound_is_active(config):
    """Done-when: over maneuvers 1-4 the bounded allocation's commands equal min-norm's (to 1e-6,
    relative) at every step before a bound first becomes active (here: no bound ever is)."""
    for man in ("m1", "m2", "m3", "m4"):
        a = _fly(config, man, "min_norm", 2.0, dt=2e-3)
        b = _fly(config, man, "bounded", 2.0, dt=2e-3)
        lo, hi = (np.asarray(x) for x in setup.default_limits(configs.get_config(config)))
        active = np.any((a.u < lo) | (a.u > hi), axis=1)
        n = int(np.argmax(active)) if active.any() else len(a.u)
        assert n > 0, f"{config} {man}: a bound is active from the start"
        scale = np.maximum(np.abs(a.u[:n]), 1.0)
        err = np.max(np.abs(b.u[:n] - a.u[:n]) / scale)
        assert err <= 1e-6, f"{config} {man}: bounded differs from min-norm by {err:.2e} before any bound is active"
        assert a.metrics["range_limited_frac"] == b.metrics["range_limited_frac"]
        if not active.any():
            assert b.metrics["status"] == a.metrics["status"] == 0
            assert b.metrics["rms_pos"] == pytest.approx(a.metrics["rms_pos"], rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("config", ["tilt_hedral", "hedral", "tilt"])
def test_bounded_allocation_is_the_min_norm_point_within_the_bounds(config):
    """Against an independent method (Dykstra's alternating projections, float64, 4000 steps,
    which converges to argmin ||v|| over {G_b v = w} and the bounds): same wrench, same norm,
    at hover attitudes over the sphere; always inside the bounds, float32 included."""
    cfg, p, lim, model = _setup(config)
    cfg32, p32, lim32, model32 = _setup(config, jnp.float32)
    rng = np.random.default_rng(0)
    atts = np.concatenate([[[10.0, 85.0, 30.0], [0.0, 60.0, 0.0], [80.0, 0.0, 0.0]],
                           rng.uniform([-120, -85, -180], [120, 85, 180], (12, 3))])
    checked = 0
    for att in atts:
        w = _hover_wrench(p, att)
        u, _ = _allocate(cfg, model, w)
        assert np.all(np.asarray(u) >= np.asarray(lim[0]) - 1e-12), f"{config} at {att}: below a bound"
        assert np.all(np.asarray(u) <= np.asarray(lim[1]) + 1e-12), f"{config} at {att}: above a bound"
        v_ref = _dykstra(cfg, model.bounded, model.Gb_pinv @ w, lim[0], lim[1])
        u_ref = jnp.clip(configs.inverse(cfg, v_ref), lim[0], lim[1])
        res_ref = float(jnp.linalg.norm(configs.wrench(cfg, p, u_ref) - w))
        if res_ref > 1e-6:  # not reachable within the bounds (or Dykstra not converged): skip
            continue
        checked += 1
        res = float(jnp.linalg.norm(configs.wrench(cfg, p, u) - w))
        assert res < 1e-8, f"{config} at {att}: wrench residual {res:.2e} N (reference {res_ref:.2e})"
        n, n_ref = float(jnp.linalg.norm(configs.forward(cfg, u))), float(jnp.linalg.norm(v_ref))
        assert n == pytest.approx(n_ref, rel=1e-5), f"{config} at {att}: |v| {n} against the reference {n_ref}"
        # float32: inside the bounds and a small residual.
        u32, _ = _allocate(cfg32, model32, _hover_wrench(p32, att, jnp.float32))
        assert np.all(np.asarray(u32) >= np.asarray(lim32[0])) and np.all(np.asarray(u32) <= np.asarray(lim32[1]))
        res32 = float(jnp.linalg.norm(configs.wrench(cfg, p, jnp.asarray(u32, jnp.float64)) - w))
        assert res32 < 1e-4, f"{config} at {att}: float32 residual {res32:.2e} N"
    assert checked >= 5, f"only {checked} reachable attitudes checked"


def test_unreachable_wrench_puts_the_moment_first():
    """Tilt at (10, 85, 30) deg cannot hover within +-90 deg: the allocation stays inside the bounds
    and, with the stated weights S = diag(1, 1, 1, 10, 10, 10), misses the moment less than the
    unweighted choice would (S = 1), at the cost of the force."""
    cfg, p, lim, model = _setup("tilt")
    w = _hover_wrench(p, [10.0, 85.0, 30.0])
    u, _ = _allocate(cfg, model, w)
    r = np.asarray(configs.wrench(cfg, p, u) - w)
    assert np.all(np.asarray(u) >= np.asarray(lim[0]) - 1e-12) and np.all(np.asarray(u) <= np.asarray(lim[1]) + 1e-12)
    flat = model.bounded._replace(Gw=model.bounded.Gb_s, S=jnp.ones(6, jnp.float64))
    v = bounded.solve_newton(cfg, flat, w / p.k_f, lim[0], lim[1])
    r_flat = np.asarray(configs.wrench(cfg, p, jnp.clip(configs.inverse(cfg, v), lim[0], lim[1])) - w)
    assert np.linalg.norm(r) > 1e-2, "this wrench was expected to be unreachable"
    assert np.linalg.norm(r[3:]) < np.linalg.norm(r_flat[3:]), (r, r_flat)


def test_min_norm_solution_inside_the_bounds_is_returned():
    """Where v* = G_b^+ w is inside the bounds the allocation returns inverse(v*) itself (the same
    arithmetic: equal to the rounding of jit against eager evaluation)."""
    cfg, p, _, model = _setup("tilt_hedral", jnp.float32)
    for att in ([0.0, 0.0, 0.0], [20.0, 25.0, 90.0], [-15.0, 10.0, 40.0]):
        w = _hover_wrench(p, att, jnp.float32)
        u, act = _allocate(cfg, model, w)
        u_mn = configs.inverse(cfg, model.Gb_pinv @ w)
        assert not bool(act.range)
        np.testing.assert_allclose(np.asarray(u), np.asarray(u_mn), rtol=1e-6)


def test_rate_box_and_activity_flags():
    """bounded_rate: no channel moves more than rate x dt_c from the previous command; the flags
    tell range and rate activity apart."""
    dt_c = 1e-3
    rates = jnp.asarray([2e4] * 4 + [math.radians(150.0)] * 8, jnp.float64)  # rad/s^2, rad/s
    cfg, p, _, model = _setup("tilt_hedral", du=rates * dt_c)
    w = _hover_wrench(p, [10.0, 60.0, 30.0])
    u_mn = configs.inverse(cfg, model.Gb_pinv @ w)
    u_prev = u_mn.at[8].add(math.radians(2.0))  # gamma_1 2 deg away: more than 0.15 deg in one period
    u, act = _allocate(cfg, model, w, u_prev, rate=True)
    assert bool(act.rate) and not bool(act.range)
    assert np.all(np.abs(np.asarray(u - u_prev)) <= np.asarray(rates) * dt_c * (1 + 1e-9))
    u_free, act_free = _allocate(cfg, model, w, u_mn, rate=True)
    assert not bool(act_free.rate)
    np.testing.assert_allclose(np.asarray(u_free), np.asarray(u_mn), rtol=1e-14)  # jit against eager: rounding


def test_servo_commands_take_the_shortest_path():
    """With a +-200 deg servo range, an axis that crosses gamma = 180 deg is commanded at 182 deg
    (2 deg on from 178 deg), not at -178 deg (356 deg the long way)."""
    cfg = configs.get_config("tilt_hedral")
    lo, hi = setup.default_limits(cfg, angle_max_deg=200.0, dtype=jnp.float64)
    u_prev = jnp.asarray([600.0] * 4 + [0.0] * 4 + [math.radians(178.0)] + [0.0] * 3)
    u = u_prev.at[8].set(math.radians(-178.0))  # what atan2 returns for 182 deg
    out = bounded.shortest_path(cfg, u, u_prev, lo, hi)
    assert math.degrees(float(out[8])) == pytest.approx(182.0)
    lo90, hi90 = setup.default_limits(cfg, dtype=jnp.float64)  # +-90 deg: 182 deg is out of range, unchanged
    assert float(bounded.shortest_path(cfg, u, u_prev, lo90, hi90)[8]) == pytest.approx(float(u[8]))


def test_allocation_option_is_validated():
    with pytest.raises(ValueError, match="unknown allocation 'qp'.*min_norm"):
        setup.make_sim("hedral", "smc", 1.0, allocation="qp", eval_start=0.0)
    assert setup.make_sim("hedral", "pid", 1.0, allocation="bounded-rate", eval_start=0.0).allocation == "bounded_rate"
    view = S.cell_view("hedral", "smc", "m1", duration=1.0)
    view["sim"]["allocation"] = "qp"
    with pytest.raises(SweepError, match="sim.allocation"):
        S.check_view(view)


def test_min_norm_pinv_unchanged_by_the_model_extension():
    """The control model with limits keeps the paper's G_b^+ (the default path is untouched)."""
    cfg, p, _, model = _setup("hedral")
    Gb = configs.G_b(cfg, p)
    np.testing.assert_allclose(np.asarray(model.Gb_pinv), np.asarray(allocation.pinv_rows(Gb, scale=p.k_f)))
    assert jax.tree.structure(control.control_model(cfg, p, model.gains)).num_leaves < \
        jax.tree.structure(model).num_leaves


def test_bounded_rate_closed_loop_keeps_the_servo_slew_limit():
    """bounded_rate with a 150 deg/s servo slew limit (servo_delay, reading slew_rate, 0.4 s per
    60 deg) on maneuver 3 started at rest (a transient that asks for fast servos): no servo command
    moves more than 150 deg/s x dt_c from the previous one, the flight stays ok, and the rate
    activity is reported apart from the range activity. (Once limited, the command trails the
    min-norm one and catches up at the slew limit, so the rate stays active for a while: ~10 %.)"""
    spec = [{"kind": "servo_delay", "magnitude": 0.4}]
    r = _fly("tilt_hedral", "m3", "bounded_rate", 3.0, perturbations=spec, initial="rest")
    m = r.metrics
    assert m["status"] == 0, m
    step = np.abs(np.diff(r.u[:, 4:], axis=0)).max()
    assert step <= math.radians(150.0) * 1e-3 * (1 + 1e-5), f"servo step {math.degrees(step)} deg in 1 ms"
    assert 0.0 < m["rate_limited_frac"] < 0.5 and m["range_limited_frac"] == 0.0, m
    assert m["rms_att_deg"] < 1.0 and m["rms_pos"] < 0.1, m


def test_allocation_benchmark_smoke():
    """benchmarks/lab/allocation.py runs (tiny batch) and its accuracy columns say what docs/performance.md says:
    the default Newton solve meets every reachable wrench inside the bounds."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "lab" / "allocation.py"
    spec = importlib.util.spec_from_file_location("allocation_bench", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.main(["--batch", "64", "--configs", "tilt_hedral", "--methods", "min_norm,newton_3"])
    rows = {r["method"]: r for r in res["allocation"]}
    assert rows["newton_3"]["solved_frac"] == 1.0 and rows["newton_3"]["inside_frac"] == 1.0
    assert rows["min_norm"]["solved_frac"] <= 1.0 and res["rollout"] == []


@pytest.mark.parametrize("config, holds", [("hedral", True), ("tilt", False)])
def test_closed_loop_agrees_with_the_feasibility_map(config, holds):
    """The edge hover (10, 85, 30) deg with the bounded allocation: Hedral, feasible on the map,
    holds it (min-norm only with its angles clamped and ~9.6 deg RMS error); Tilt, infeasible on
    the map, cannot hold it with any allocation inside its bounds."""
    from omnijax import feasibility

    assert bool(feasibility.hover_map(config, [10.0], [85.0])["feasible"][0, 0]) == holds
    m = _fly(config, EDGE, "bounded", 3.0).metrics
    if holds:
        assert m["status"] == 0 and m["rms_att_deg"] < 0.5 and m["sat_angle_frac"] == 0.0, m
    else:
        assert m["status"] != 0, m
