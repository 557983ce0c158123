"""Backend-aware tracing (``omnijax.backend``): the choices per platform, the rollout lowered for
CUDA on this CPU-only machine (``jax.export``), and rows that do not depend on the choice."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import backend, elementary, fusion, perturbations, rollout, setup


def test_choices_per_platform():
    """XLA:CPU gets the barriers, the polynomials and compaction; every other platform none of them;
    ``target`` sets the platform for the block and restores it; outside any, jax's default backend."""
    assert backend.choices("cpu") == backend.Choices(True, True, True)
    for name in ("gpu", "cuda", "ROCm", "tpu"):
        assert backend.choices(name) == backend.Choices(False, False, False), name
    assert backend.current() == backend.platform_name(jax.default_backend())
    with backend.target("cuda"):
        assert backend.current() == "gpu" and not backend.choices().barriers
        with backend.target("cpu"):
            assert backend.choices().polynomials
        assert backend.current() == "gpu"
    assert backend.current() == backend.platform_name(jax.default_backend())
    with pytest.raises(ValueError, match="platform"):
        backend.platform_name("")


def test_the_choice_is_made_at_trace_time():
    """The same function traced for CPU and for CUDA: a kept value behind a conditional and the
    float32 sine a polynomial (no sine op) on CPU, plain jnp on CUDA; compaction on CPU only."""
    def f(x, pred):
        with fusion.barrier(pred):
            return fusion.kept(elementary.sin, x)

    x = jnp.ones(8, jnp.float32)
    cpu = jax.jit(backend.traced_for("cpu", f)).lower(x, True).as_text()
    cuda = jax.jit(backend.traced_for("cuda", f)).lower(x, True).as_text()
    assert cpu.count("stablehlo.case") == 1 and "stablehlo.sine" not in cpu
    assert "stablehlo.case" not in cuda and cuda.count("stablehlo.sine") == 1
    with backend.target("cpu"):
        assert rollout.compaction_windows(64) == (32, 16)
        assert rollout.compaction_windows(rollout.COMPACT_MIN_BATCH - 1) == ()
    with backend.target("gpu"):
        assert rollout.compaction_windows(1 << 20) == ()


# ----------------------------------------------------------------------------- rows both ways

COUNTS = ("rate_limited_frac", "range_limited_frac", "sat_omega_frac", "sat_angle_frac")  # fractions of steps
TOTAL_VARIATION = ("chatter_omega", "chatter_beta", "chatter_gamma")  # sums of |u_k - u_(k-1)|


def test_rows_do_not_depend_on_the_choice():
    """A float32 cell (Hedral: its servo angles' trig and the Euler angles'; BLDC errors, mass,
    random disturbance) flown on this CPU traced both ways: with CPU's choices (barriers,
    polynomials) and with a GPU's (neither). The suite's float32 tolerance (tests/test_fusion.py's
    stored-reference test): status identical, every metric of the draws that fly the whole flight
    within 1e-5 relative, the command's total variation (chattering) within 1e-4, the limited-step
    fractions within one control step."""
    kinds = ["bldc_error", "mass", "random_disturbance"]
    sim = setup.make_sim("hedral", "smc", 0.6, eval_start=0.1, actuator_dynamics=perturbations.actuator_dynamics(kinds))
    cell = setup.make_inputs(sim, "m3", perturbations_spec=kinds, dtype=jnp.float32)
    keys = jax.vmap(lambda i: perturbations.draw_key(0, i))(jnp.arange(4, dtype=jnp.uint32))

    def run(c, k):
        return jax.vmap(lambda kk: rollout.rollout(sim, c, 1.0, kk)[0])(k)

    cpu, gpu = (jax.jit(backend.traced_for(p, run))(cell, keys) for p in ("cpu", "cuda"))
    ok = np.asarray(cpu["status"]) == 0
    assert np.array_equal(cpu["status"], gpu["status"]) and ok.sum() >= 2, cpu["status"]
    for k in cpu:
        a, b = np.asarray(cpu[k], np.float64)[ok], np.asarray(gpu[k], np.float64)[ok]
        if k in COUNTS:
            np.testing.assert_allclose(a, b, rtol=0, atol=1.01 / sim.n_steps, err_msg=k)
        else:
            np.testing.assert_allclose(a, b, rtol=1e-4 if k in TOTAL_VARIATION else 1e-5, atol=1e-12, err_msg=k)
