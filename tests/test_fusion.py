"""Fusion barriers (``omnijax.fusion``): what they change in the compiled step, and that they
change no result."""
import json
import math
import re

import jax
import jax.numpy as jnp
import metrics_reference
import numpy as np
import pytest

from omnijax import frames, fusion, perturbations, plant, precision, rollout, setup
from omnijax.integrate import rk4_step_inputs


def _count(hlo: str, op: str) -> int:
    return len(re.findall(rf"\s{op}\(", hlo))


def test_kept_is_a_plain_call_outside_a_barrier_and_the_same_value_inside():
    o = jnp.array([0.3, -0.2, 1.1])
    direct = frames._trig(o)
    plain = fusion.kept(frames._trig, o)
    assert isinstance(plain, tuple) and all(np.array_equal(a, b) for a, b in zip(plain, direct))
    outside = frames.trig(o)
    assert isinstance(outside, frames.Trig)
    inside = jax.jit(lambda o, p: _with_barrier(p, lambda: frames.trig(o)))
    np.testing.assert_array_equal(np.asarray(inside(o, True)), np.asarray(outside))
    # A false predicate poisons the kept values rather than computing them a second time.
    assert np.isnan(np.asarray(inside(o, False))).all()
    assert jnp.allclose(frames.R_O(o), frames.Rx(o[0]) @ frames.Ry(o[1]) @ frames.Rz(o[2]))


def test_a_kept_region_is_in_the_program_once():
    """The false branch computes nothing: one sine per kept sine, also for a region kept inside
    another (two copies in each conditional would make four)."""
    def inner(x):
        return jnp.sin(fusion.kept(jnp.sin, x))

    with precision.x64():
        text = jax.jit(lambda x, p: _with_barrier(p, lambda: fusion.kept(inner, x))).lower(jnp.ones(3), True).as_text()
    assert len(re.findall(r"stablehlo.sine", text)) == 2
    assert len(re.findall(r"stablehlo.case", text)) == 2


def _with_barrier(pred, fn):
    with fusion.barrier(pred):
        return fn()


def _plant_step_hlo(barrier: bool) -> str:
    """The optimized HLO of one vmapped RK4 step of the Euler plant with a fixed wrench, in float64,
    where ``omnijax.elementary`` is jnp's sine and cosine (float32's polynomials have no op to
    count)."""
    with precision.x64():
        return _plant_step_hlo64(barrier)


def _plant_step_hlo64(barrier: bool) -> str:
    f = jnp.float64
    p = setup.default_params(f)
    act = (jnp.zeros(6, f).at[2].set(15.0), jnp.zeros(3, f), jnp.zeros(3, f))
    z3, z6 = jnp.zeros(3, f), jnp.zeros(6, f)

    def step(x, pred):
        def f(xx, a):
            return plant.state_derivative_actuated(p, xx, a, z6, z3)

        def rk4():
            return rk4_step_inputs(f, x, 1e-3, act, act, act)
        return _with_barrier(pred if barrier else None, rk4)

    x = jnp.zeros((64, 12), f).at[:, 3:6].set(0.1)
    return jax.jit(jax.vmap(step, in_axes=(0, None))).lower(x, True).compile().as_text()


def test_the_plant_step_computes_each_sine_once_per_stage():
    """With barriers, each RK4 stage computes sin and cos of its three angles once (each appears
    once in the text: only the true branch of its conditional computes; cos theta also in the fusion of
    1 / cos theta). Without them, the plant on components (frames.R_O_rows, plant.body_accelerations)
    still evaluates each sine once per stage: XLA has no (B, 3, 3) matrix fusion to copy them into
    (the array form copied them: 16 against 12 in float64, 36 against 12 in float32)."""
    kept, fused = _plant_step_hlo(True), _plant_step_hlo(False)
    assert _count(kept, "conditional") >= 4
    assert _count(kept, "cosine") <= 4 * 4
    runs = _count(kept, "sine")  # sines evaluated per step with barriers
    assert runs == 3 * 4, runs
    assert _count(fused, "sine") == runs and _count(fused, "cosine") == 3 * 4, (
        _count(fused, "sine"), _count(fused, "cosine"))


def test_rows_are_the_same_with_and_without_barriers():
    """float64, actuator lags and servos (the full actuator solution), every column."""
    with precision.x64():
        sim = setup.make_sim("tilt_hedral", "smc", 0.6, eval_start=0.1, max_delay=3, sequences=True)
        specs = perturbations.normalize([{"kind": "servo_delay", "magnitude": 0.03},
                                         {"kind": "bldc_error", "magnitude": {"uniform": [0.0, 0.1]}},
                                         {"kind": "random_disturbance", "magnitude": 0.05}], "p", 0.0)
        cell = setup.make_inputs(sim, "m3", perturbations_spec=specs, dtype=jnp.float64)
        keys = jax.vmap(lambda i: perturbations.draw_key(0, i))(jnp.arange(3, dtype=jnp.uint32))
        run = jax.jit(lambda c, k: jax.vmap(lambda kk: rollout.rollout(sim, c, 1.0, kk)[0])(k))
        on, off = run(cell, keys), run(cell._replace(barrier=None), keys)
        for k in on:
            np.testing.assert_allclose(np.asarray(on[k]), np.asarray(off[k]), rtol=1e-12, atol=1e-15, err_msg=k)
        assert np.all(np.asarray(on["status"]) == 0)


COUNTS = ("rate_limited_frac", "range_limited_frac", "sat_omega_frac", "sat_angle_frac")  # fractions of steps: discrete
TOTAL_VARIATION = ("chatter_omega", "chatter_beta", "chatter_gamma")  # sums of |u_k - u_(k-1)|


def test_metrics_agree_with_the_stored_reference_on_the_shipped_sweeps():
    """A sample of every shipped sweep's cells (``metrics_reference``), float32, against the rows
    the engine gave before the barriers: every draw's status identical; for the draws that fly the
    whole flight, every metric within 1e-5 relative, the limited-step fractions within one control
    step, the command's total variation (chattering) within 1e-4 -- or, where the stored float32
    value itself is further than that from the same cell flown in float64 (``STORED64``), within
    that distance: a change no larger than float32's own error on that metric. Attitude errors of
    1e-5..1e-3 deg are round-off (float32 is 10-150 % off float64 there), and any change in the
    order or the kind of float32 operations (``omnijax.elementary``) moves them by a few per cent.
    The old engine against itself, with the same draws in other lane positions (another chunk),
    moved chatter by 3.7e-5 and a fraction by one step; a diverging draw's failure time moved by
    7 ms, so the metrics of failed draws are chaotic in float32 and only their status is compared."""
    stored = json.loads(metrics_reference.STORED.read_text())
    stored64 = json.loads(metrics_reference.STORED64.read_text())
    now = metrics_reference.rows()
    ids = [(r["sweep"], r["cell_id"], r["draw"]) for r in now]
    assert ids == [(r["sweep"], r["cell_id"], r["draw"]) for r in stored]
    assert ids == [(r["sweep"], r["cell_id"], r["draw"]) for r in stored64]
    assert {r["sweep"] for r in now} == {p.name for p in (metrics_reference.ROOT / "sweeps").glob("*.yaml")}
    steps = round(metrics_reference.DURATION / 1e-3)
    checked = by_float64 = 0
    for a, b, t in zip(now, stored, stored64):
        where = (a["sweep"], a["draw"])
        assert a["status"] == b["status"], where
        assert set(a) == set(b), where
        if b["status"] != 0:
            continue
        for k, v in b.items():
            if not isinstance(v, float) or (math.isnan(v) and math.isnan(a[k])):
                continue
            if k in COUNTS:
                assert abs(a[k] - v) <= 1.01 / steps, (where, k)
            else:
                rel = 1e-4 if k in TOTAL_VARIATION else 1e-5
                f32_error = abs(v - t[k]) if t["status"] == 0 else 0.0
                if f32_error > rel * abs(v):
                    by_float64 += abs(a[k] - v) > rel * abs(v)
                    assert abs(a[k] - v) <= f32_error, (where, k, a[k], v, t[k])
                else:
                    assert a[k] == pytest.approx(v, rel=rel, abs=1e-12), (where, k)
            checked += 1
    assert checked > 300 and by_float64 < checked // 4, (checked, by_float64)


def test_rollout_options_keep_the_small_dots_out_of_ynnpack():
    """``compiled.options('cpu')`` (the rollouts' jit options) makes XLA:CPU emit the step's small
    batched matvecs and sums itself; by default it hands them to YNNPACK, one call each."""
    from omnijax import compiled

    def step(M, v, a):
        return M @ v, (a * v[:3, None]).sum(0)

    f = jnp.float32  # YNNPACK takes float32 only
    args = (jnp.ones((1024, 6, 8), f), jnp.ones((1024, 8), f), jnp.ones((1024, 3, 3), f))  # 256: no YNNPACK
    default = jax.jit(jax.vmap(step)).lower(*args).compile().as_text()
    ours = jax.jit(jax.vmap(step), compiler_options=compiled.options("cpu")).lower(*args).compile().as_text()
    assert "ynn_fusion" in default
    assert "ynn_fusion" not in ours
    assert compiled.options("gpu") == {}
    assert not compiled._known((("xla_no_such_option", ""),))  # an XLA without the option: none passed
