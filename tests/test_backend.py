"""Backend-aware tracing (``omnijax.backend``): the choices per platform, the rollout lowered for
CUDA on this CPU-only machine (``jax.export``), and rows that do not depend on the choice."""
import collections
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import backend, elementary, fusion, metrics, perturbations, precision, rollout, setup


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
        B = rollout.COMPACT_MIN_BATCH
        assert rollout.compaction_windows(2 * B) == (B, B // 2)
        assert rollout.compaction_windows(rollout.COMPACT_MIN_BATCH - 1) == ()
    with backend.target("gpu"):
        assert rollout.compaction_windows(1 << 20) == ()


# ----------------------------------------------------------------------------- lowered for CUDA

_STR = re.compile(r'"(?:[^"\\]|\\.)*"')
_FUNC = re.compile(r"^\s*func\.func (?:public |private )?@([\w.$-]+)\(")
_CALL = re.compile(r"\bcall @([\w.$-]+)\(")
_OP = re.compile(r"(stablehlo\.[a-z_]+|custom_call @[\w.$-]+)")


def loop_ops(text: str) -> collections.Counter:
    """The operations of a StableHLO module's text that run inside a ``stablehlo.while`` (its cond
    and do regions), following the calls into the functions the loops call."""
    funcs, cur, stack = {}, None, []
    for line in text.splitlines():
        m = _FUNC.match(line)
        if m:
            cur = funcs.setdefault(m.group(1), {"loop": [], "all": []})
        code = line.split(" loc(")[0]  # a generic op's name is quoted: "stablehlo.case"(...)
        if cur is not None:
            ops = _OP.findall(code) + [f"call @{c}" for c in _CALL.findall(code)]
            cur["all"] += ops
            if any(stack):
                cur["loop"] += ops
        opens_loop = line.strip() in ("cond {", "} do {")
        for ch in _STR.sub('""', line):
            if ch == "{":
                stack.append(opens_loop)
            elif ch == "}":
                stack.pop()
    ops = collections.Counter(o for f in funcs.values() for o in f["loop"])
    todo, seen = [o[6:] for o in ops if o.startswith("call @")], set()
    while todo:
        name = todo.pop()
        if name not in seen:
            seen.add(name)
            ops.update(funcs[name]["all"])
            todo += [o[6:] for o in funcs[name]["all"] if o.startswith("call @")]
    return ops


@pytest.fixture(scope="module")
def lowered():
    """{platform: StableHLO text} of the runner's per-device program (``rollout_batch`` of 64 draws,
    compacting where the platform does, early stopping on) for core.py's "all" workload (Hedral, SMC,
    every kind on, a lag on every channel), a float32 cell traced with x64 on (so that a float64
    constant or intermediate would show), exported for 'cpu' and for 'cuda' on this machine:
    lowering only, no compilation (a few seconds each)."""
    with precision.x64():
        kinds = list(perturbations.NAMES)
        sim = setup.make_sim("hedral", "smc", duration=0.01, dt=1e-3, control_dt=1e-3, eval_start=0.0,
                             max_delay=perturbations.max_delay_steps(kinds, 1e-3), sequences=True)
        cell = setup.make_inputs(sim, "m3", perturbations_spec=kinds, dtype=jnp.float32)
        n, f = 64, jnp.float32
        args = (cell, jnp.ones(n, f), jnp.arange(n, dtype=jnp.uint32), jnp.uint32(0),
                jnp.full((n, len(perturbations.NAMES)), jnp.nan, f), jnp.full((n, len(metrics.DECIDABLE)), jnp.inf, f))

        def per_device(cell, kappas, idx, seed, quantiles, bounds):  # as runner._chunk_fn's
            keys = jax.vmap(lambda i: perturbations.draw_key(seed, i))(idx)
            return rollout.rollout_batch(sim, cell, kappas, keys, quantiles, bounds)

        return {p: jax.export.export(jax.jit(backend.traced_for(p, per_device)), platforms=[p])(*args).mlir_module()
                for p in ("cpu", "cuda")}


def test_cuda_lowering_has_no_conditional_in_the_time_loop(lowered):
    """Lowered for CUDA: no ``stablehlo.case`` or ``if`` runs inside the time loop (XLA:GPU would
    run each as its own control-flow region), no host callback anywhere, no float64 in the float32
    cell, and the loop's sines are jnp's (device intrinsics). The same program lowered for CPU
    holds its fusion barriers in the loop and no sine op there (the polynomials), so the walk finds
    what it looks for."""
    cuda, cpu = loop_ops(lowered["cuda"]), loop_ops(lowered["cpu"])
    assert cuda["stablehlo.while"] >= 1 and cuda["stablehlo.case"] == 0 and cuda["stablehlo.if"] == 0, cuda
    assert cuda["stablehlo.sine"] > 0 and cuda["stablehlo.cosine"] > 0
    assert cpu["stablehlo.case"] >= 10 and cpu["stablehlo.sine"] == 0, cpu
    text = lowered["cuda"]
    calls = set(re.findall(r"custom_call @([\w.$-]+)", text))
    assert not [c for c in calls if "callback" in c.lower()], calls
    assert not float64_ops(text), float64_ops(text)[:5]
    assert float64_ops(text.replace("xf32>", "xf64>"))  # the same program in float64 would show


_F64 = re.compile(r"\bf64\b")
_RANKED_F64 = re.compile(r"tensor<[0-9?x]+f64>")
_PASSING = re.compile(r"^\s*(?:%\S+ = )?(?:stablehlo\.constant|(?:func\.)?call @|func\.func|(?:stablehlo\.)?return)\b")
_DOWN = re.compile(r"stablehlo\.convert .*: \(tensor<f64>\) -> tensor<\w+>$")


def float64_ops(text: str) -> list:
    """The lines of a StableHLO module that compute in float64: any float64 array, or a float64
    scalar that is more than a constant passed on or converted down (a Python number, weakly typed,
    that jnp passes into its helpers as a float64 scalar under x64 and converts where it meets a
    float32 operand)."""
    bad = []
    for line in text.splitlines():
        code = line.split(" loc(")[0]
        if line.startswith("#loc") or not _F64.search(code):
            continue
        if _RANKED_F64.search(code) or not (_PASSING.match(code) or _DOWN.search(code.strip())):
            bad.append(code.strip())
    return bad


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
    sim = setup.make_sim("hedral", "smc", 0.6, eval_start=0.1, actuator_dynamics=perturbations.actuator_dynamics(kinds),
                         sequences=perturbations.has_sequences(kinds))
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
