"""Benchmark of omnijax's vectorized core: draw-steps per second against batch size.

Reference workload (issue "Benchmarks of the vectorized core"): Hedral, SMC, maneuver 3,
RK4 with dt = 1 ms, the controller at every plant step (control_dt = dt), float32; once with
no uncertainties ("none") and once with every perturbation kind switched on ("all").

    python benchmarks/core.py [--batches 1,64,1024,4096,16384] [--target-s 3] [--json FILE]
    python benchmarks/core.py --cost-only          # flops per draw-step and the machine peak
    python benchmarks/core.py --targets --core-json A --crazyflow-json B --reference-json C

What is timed: ``runner._chunk_fn(sim, devices)``, the jitted ``shard_map(vmap(rollout))``
that ``runner.run_draws`` calls per chunk (batch = one chunk), on every local device
(batch 1: one device, since a shard needs at least one draw). Compilation
(``.lower(...).compile()``) is timed apart, with omnijax's persistent cache off (``OMNIJAX_CACHE=0``
unless the environment says otherwise), so ``compile_s`` is XLA compiling; where a cache folder is
given to jax (``JAX_COMPILATION_CACHE_DIR``, as ``gpu.py`` does), ``compile_from_cache`` says whether
the program was loaded from it instead; one warm-up execution; then at least
``--repeats`` executions and ``--min-time`` seconds, each closed by ``block_until_ready``.
``draw_steps_per_s`` = batch x n_steps / median wall (``best`` is also recorded). The
per-draw prelude (perturbation sampling, G_b^+ of the nominal model, initial command) and
the final metrics are inside the timed call, so the figure is what a sweep sees.

The simulated duration is chosen per batch so that one execution lasts about
``--target-s`` seconds (the rate is a rough prior, not a measured one; the per-step cost
does not depend on the duration).

Floating-point work of one step (``--cost``): XLA's ``cost_analysis()`` counts a ``while``
body once, whatever its trip count (a 2-step and a 10-step rollout report the same
figures), so the total of a lowered rollout is prelude + one step, not n_steps x one step.
Instead, the body of the outer ``lax.scan`` (one control step = controller + one RK4 plant
step + metrics + failure checks) is taken from the jaxpr of the vmapped rollout and lowered
on its own; its cost divided by the batch is the per-draw-step figure. The prelude is
reported as the rest (rollout total - one step), both counted on the unoptimized HLO
(``Lowered.cost_analysis``: no compile of the whole rollout for it).

Peak (``--peak``): a large float32 matmul on every host device at once (each device one
matmul, in parallel), the best of a few runs; and the theoretical peak
cores x GHz x FMA units x SIMD lanes x 2 from lscpu (the FMA-unit count is not reported by
lscpu: 2 per core is assumed for an AVX-512 Xeon of this generation, say so in reports).
"""
from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")
os.environ.setdefault("OMNIJAX_CACHE", "0")  # compile_s is a compilation, not a load from ~/.cache/omnijax

import argparse  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import re  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from omnijax import (  # noqa: E402
    perturbations,
    rollout as R,
    runner,
)

# configs.rank() builds float64 params without x64 enabled: harmless here (rank check only).
warnings.filterwarnings("ignore", message="Explicitly requested dtype float64")

BATCHES = (1, 64, 1024, 4096, 16384)
UNCERTAINTIES = ("none", "all")
DT = 1e-3
NOTE = ("1 draw-step = reference + SMC (closed-form inverse dynamics, G_b^+ matvec, atan2/sqrt "
        "inverse map) + actuator model (delay line, lag, rate limit, gain, clamp) + body wrench "
        "(+ gyroscopic moment) + RK4 of the 12-state Euler-angle rigid body with disturbance, "
        "dt = 1 ms + metric accumulators + failure checks; float32")
TARGETS = dict(none=6e6, all=5e6, numpy_per_core=100.0, crazyflow=1.0, compile_s=20.0)  # the speed issue's


def rate_prior(batch: int) -> float:
    """Rough draw-steps/s on a 2-core host, only to choose a duration per batch."""
    return min(1.5e5 * batch, 3e6 * max(1, (os.cpu_count() or 1)) / 2)


def _modules(package: str):
    """(perturbations, setup, metrics) of ``package``: omnijax, or another version of it loaded
    beside it (``pair.py``)."""
    return tuple(importlib.import_module(f"{package}.{m}") for m in ("perturbations", "setup", "metrics"))


def specs(unc: str, package: str = "omnijax") -> list:
    return [] if unc == "none" else list(_modules(package)[0].NAMES)


def make(batch: int, unc: str, duration: float, dtype=jnp.float32, record=False, package: str = "omnijax"):
    """Sim and cell of the workload; every draw flies the whole flight (``early_stop=False``): the
    figure is the cost of a step, not shortened by draws that diverged (all of batch 1 "all").
    The program is the one a sweep's cell with these kinds compiles (``engine.build``): "none"
    has no actuator lag, so its actuators pass the command through (``Sim.actuator_dynamics``).
    ``package``: whose omnijax builds them (``_modules``)."""
    pert, stp, _ = _modules(package)
    kinds = specs(unc, package)
    seq = {"sequences": pert.has_sequences(kinds)} if hasattr(pert, "has_sequences") else {}  # pair.py's older packages
    sim = stp.make_sim("hedral", "smc", duration=duration, dt=DT, control_dt=DT, eval_start=0.0,
                       max_delay=pert.max_delay_steps(kinds, DT), record=record,
                       actuator_dynamics=pert.actuator_dynamics(kinds), **seq)._replace(early_stop=False)
    cell = stp.make_inputs(sim, "m3", perturbations_spec=kinds, dtype=dtype)
    return sim, cell


def chunk_args(cell, batch: int, seed: int = 0, package: str = "omnijax"):
    pert, _, met = _modules(package)
    f = cell.nominal.m.dtype
    quantiles = jnp.full((batch, len(pert.NAMES)), jnp.nan, f)  # NaN: magnitudes drawn at random
    bounds = jnp.full((batch, len(met.DECIDABLE)), jnp.inf, f)  # no early stop on a criterion
    return (cell, jnp.ones(batch, f), jnp.arange(batch, dtype=jnp.uint32), jnp.uint32(seed), quantiles, bounds)


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        m = re.search(r"Model name:\s*(.+)", out)
        return m.group(1).strip() if m else platform.processor()
    except Exception:  # noqa: BLE001
        return platform.processor() or platform.machine()


def machine() -> dict:
    return dict(cpu=cpu_model(), cpu_count=os.cpu_count(), jax_version=jax.__version__,
                backend=jax.default_backend(), python=platform.python_version())


def timed(compiled, args, repeats: int, min_time: float):
    """(last output, wall s of each call, CPU s per wall s) of at least ``repeats`` calls of
    ``compiled(*args)`` and ``min_time`` seconds, each closed by ``block_until_ready``."""
    walls, t_start, c_start = [], time.perf_counter(), time.process_time()
    while len(walls) < repeats or time.perf_counter() - t_start < min_time:
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        walls.append(time.perf_counter() - t0)
    return out, walls, (time.process_time() - c_start) / (time.perf_counter() - t_start)


def bench(batch: int, unc: str, target_s: float = 3.0, min_time: float = 3.0, repeats: int = 3,
          duration: float | None = None, barriers: bool = True) -> dict:
    """One record: compile time and draw-steps/s of one chunk of ``batch`` draws (``barriers``
    False: the same program without fusion barriers, ``CellInputs.barrier = None``)."""
    ndev_all = len(jax.local_devices())
    devices = runner.local_devices(1 if batch < ndev_all else None)
    if batch % len(devices):
        raise ValueError(f"batch {batch} is not a multiple of the {len(devices)} devices")
    if duration is None:
        steps = int(np.clip(round(target_s * rate_prior(batch) / batch), 100, 2_000_000))
        duration = steps * DT
    sim, cell = make(batch, unc, duration)
    cell = cell if barriers else cell._replace(barrier=None)
    # Fresh caches, so that compile_s is a real compilation: "none" and "all" are the same
    # program (the kinds are traced 0/1 flags), which jit would otherwise reuse.
    jax.clear_caches()
    runner._chunk_fn.cache_clear()
    fn = runner._chunk_fn(sim, devices)
    args = chunk_args(cell, batch)
    hits = []

    def listen(event, **_):
        hits.append(event == "/jax/compilation_cache/cache_hits")

    jax.monitoring.register_event_listener(listen)
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.monitoring.unregister_event_listener(listen)
    mem = compiled.memory_analysis()  # XLA's buffer plan: what one chunk of this batch needs on the device
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))  # warm-up
    first_s = time.perf_counter() - t0
    out, walls, cpu_s = timed(compiled, args, repeats, min_time)
    # CPU seconds this process got per device-second: well below 1 means the cores were shared.
    cpu_util = cpu_s / len(devices)
    status = np.asarray(out[0]["status"])
    wall = float(np.median(walls))
    buffers = sum(getattr(mem, f"{k}_size_in_bytes", 0) or 0 for k in ("argument", "output", "temp"))
    n = batch * sim.n_steps
    return dict(impl="omnijax", batch=batch, uncertainties=unc, dtype="float32", n_steps=sim.n_steps,
                duration_s=sim.duration, reps=len(walls), wall_s=wall, wall_best_s=min(walls),
                first_call_s=first_s, draw_steps_per_s=n / wall, draw_steps_per_s_best=n / min(walls),
                compile_s=compile_s, compile_from_cache=any(hits), n_ok=int((status == 0).sum()), cpu_util=cpu_util,
                barriers=barriers,
                load_avg_1min=os.getloadavg()[0], temp_bytes=getattr(mem, "temp_size_in_bytes", None),
                buffer_bytes=buffers, **device_memory(devices[0]),
                devices=[str(d) for d in devices], device_kind=devices[0].device_kind, n_devices=len(devices),
                **machine(), note=NOTE)


def device_memory(device) -> dict:
    """The device allocator's peak bytes in use so far in this process and its limit (None where the
    device reports none: CPU)."""
    try:
        stats = device.memory_stats() or {}
    except Exception:  # noqa: BLE001  (unimplemented on this backend)
        stats = {}
    return dict(device_peak_bytes=stats.get("peak_bytes_in_use"), device_bytes_limit=stats.get("bytes_limit"))


# ----------------------------------------------------------------------------- cost analysis

def _cost(compiled) -> dict:
    ca = compiled.cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return {k: float(ca.get(k, 0.0)) for k in ("flops", "transcendentals", "bytes accessed")}


def step_body(sim, cell, batch: int):
    """(closed jaxpr of one control step of the vmapped rollout, its in_avals)."""
    keys = jax.vmap(lambda i: perturbations.draw_key(jnp.uint32(0), i))(jnp.arange(batch, dtype=jnp.uint32))
    fn = jax.vmap(lambda k, key: R.rollout(sim, cell, k, key))
    cj = jax.make_jaxpr(fn)(jnp.ones(batch, cell.nominal.m.dtype), keys)
    # The time loop is a while loop over blocks (their count traced) of a loop over a block's control steps,
    # which ends at the flight's last step (``rollout.run_block``: a while loop, its bound traced).
    loops = [o.params["body_jaxpr"].jaxpr for o in cj.jaxpr.eqns if o.primitive.name == "while"]
    inner = [e for body in loops for e in body.eqns if e.primitive.name == "while"]
    if len(inner) != 1:
        raise RuntimeError(f"expected one top-level while loop over blocks holding a loop over a block's control "
                           f"steps, found {len(inner)}")
    return inner[0].params["body_jaxpr"], fn, (jnp.ones(batch, cell.nominal.m.dtype), keys)


def lowered_step(unc: str = "none", batch: int = 64):
    """(the lowered body of one control step of ``batch`` draws, the vmapped rollout, its arguments)."""
    from jax.extend import core as jcore

    sim, cell = make(batch, unc, duration=10 * DT)
    body, fn, fargs = step_body(sim, cell, batch)
    avals = [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in body.in_avals]
    return jax.jit(jcore.jaxpr_as_fun(body)).lower(*avals), fn, fargs


def compiled_step(unc: str = "none", batch: int = 64):
    """(the compiled body of one control step of ``batch`` draws, the vmapped rollout, its arguments)."""
    lowered, fn, fargs = lowered_step(unc, batch)
    return lowered.compile(), fn, fargs


def step_hlo(unc: str = "none", batch: int = 64) -> str:
    """The optimized HLO text of one control step of ``batch`` draws (``hlo_profile.py``)."""
    return compiled_step(unc, batch)[0].as_text()


def cost_per_step(unc: str = "none", batch: int = 64, hlo_path: str | None = None) -> dict:
    """flops / transcendentals / bytes per draw-step (XLA cost analysis of one compiled loop body),
    and the prelude's per draw from the unoptimized HLO (the lowered rollout less its lowered loop
    body: compiling the whole rollout only for its count took 10-30 s on a 2-core CPU)."""
    lowered, fn, fargs = lowered_step(unc, batch)
    comp = lowered.compile()
    step = {k: v / batch for k, v in _cost(comp).items()}
    low_step = _cost(lowered)
    low_total = _cost(jax.jit(fn).lower(*fargs))
    prelude = {k: (low_total[k] - low_step[k]) / batch for k in low_total}
    text = comp.as_text()
    if hlo_path:
        Path(hlo_path).write_text(text)
    n_fusions = len(re.findall(r"^\s*(?:ROOT )?%?\S+ = \S+ fusion\(", text, re.M))
    return dict(uncertainties=unc, cost_batch=batch, flops_per_draw_step=step["flops"],
                transcendentals_per_draw_step=step["transcendentals"],
                bytes_per_draw_step=step["bytes accessed"],
                prelude_flops_per_draw_lowered=prelude["flops"],
                prelude_transcendentals_per_draw_lowered=prelude["transcendentals"],
                step_fusions=n_fusions,
                method="cost_analysis() of the jitted body of the loop over a block's control steps (one step, "
                       "n_sub = 1) taken from the jaxpr of vmap(rollout), divided by the batch; the prelude's: "
                       "the lowered (unoptimized) rollout's less the lowered body's")


# ----------------------------------------------------------------------------- peak

def theoretical_peak() -> dict:
    """cores x GHz x FMA units x lanes x 2 (fp32), from lscpu/cpuinfo; FMA units assumed."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
        mhz = float(re.search(r"cpu MHz\s*:\s*([\d.]+)", flags).group(1))
    except Exception:  # noqa: BLE001
        return {}
    lanes = 16 if " avx512f" in flags else 8 if " avx2" in flags else 4
    fma = " fma" in flags
    units = 2  # assumption: two 512-bit FMA ports per core (Sapphire Rapids-class Xeon)
    cores = os.cpu_count() or 1
    peak = cores * mhz * 1e6 * units * lanes * (2 if fma else 1)
    return dict(theoretical_peak_flops=peak, cpu_mhz=mhz, simd_lanes_fp32=lanes, fma_units_assumed=units,
                peak_formula=f"{cores} cores x {mhz / 1e3:.2f} GHz x {units} FMA units x {lanes} fp32 lanes x 2")


def measured_peak(n: int = 2048, reps: int = 5) -> dict:
    """Best float32 matmul FLOP/s with one n x n matmul per host device, all devices at once."""
    from jax.sharding import Mesh, PartitionSpec as P

    devs = jax.local_devices()
    mesh = Mesh(np.array(devs), ("d",))
    f = jax.jit(jax.shard_map(lambda a, b: a[0] @ b[0], mesh=mesh, in_specs=(P("d"), P("d")),
                              out_specs=P("d")))
    a = jax.random.normal(jax.random.PRNGKey(0), (len(devs), n, n), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (len(devs), n, n), jnp.float32)
    comp = f.lower(a, b).compile()
    jax.block_until_ready(comp(a, b))
    best = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(comp(a, b))
        best = min(best, time.perf_counter() - t0)
    return dict(matmul_peak_flops=2.0 * n**3 * len(devs) / best, matmul_n=n, matmul_devices=len(devs))


# ----------------------------------------------------------------------------- targets

def _load(path):
    if not path or not Path(path).exists():
        return None
    with open(path) as f:
        return json.load(f)


def targets(core_json, crazyflow_json=None, reference_json=None, per_core_json=None) -> list:
    """Lines comparing the figures to the issue's targets (batch 4096; omnijax's best of its
    timed runs, crazyflow's median, since the machine may be shared); ``per_core_json``: the
    same chunk in one process per core (per_core.py), reported beside the one process."""
    recs = _load(core_json) or []
    runs = [r for r in recs if "draw_steps_per_s" in r]
    at = {r["uncertainties"]: r for r in runs if r["batch"] == 4096}
    lines = []

    def line(name, val, target, ok, unit=""):
        lines.append(f"{name:<44s} {val:>12.4g}{unit}  target {target:>8.3g}{unit}  "
                     f"{'PASS' if ok else 'FAIL'}")

    for unc in UNCERTAINTIES:
        if unc in at:
            v = at[unc]["draw_steps_per_s_best"]
            line(f"omnijax draw-steps/s @4096, {unc} (best)", v, TARGETS[unc], v >= TARGETS[unc])
    if runs:
        worst = max(r["compile_s"] for r in runs)
        line("omnijax compile s (worst over runs)", worst, TARGETS["compile_s"], worst < TARGETS["compile_s"], " s")
    cf = _load(crazyflow_json)
    cf4 = [r for r in (cf or []) if r.get("batch") == 4096]
    if cf4 and "none" in at:
        ratio = at["none"]["draw_steps_per_s_best"] / cf4[0]["steps_per_s"]
        line("omnijax / crazyflow @4096 (none)", ratio, TARGETS["crazyflow"], ratio >= TARGETS["crazyflow"], " x")
        if "all" in at:
            ratio = at["all"]["draw_steps_per_s_best"] / cf4[0]["steps_per_s"]
            line("omnijax / crazyflow @4096 (all)", ratio, TARGETS["crazyflow"], ratio >= TARGETS["crazyflow"], " x")
        # crazyflow runs on one core (benchmarks/README.md); omnijax on n_devices
        for unc in (u for u in UNCERTAINTIES if u in at):
            ratio = at[unc]["draw_steps_per_s_best"] / at[unc]["n_devices"] / cf4[0]["steps_per_s"]
            line(f"omnijax per core / crazyflow @4096 ({unc})", ratio, TARGETS["crazyflow"],
                 ratio >= TARGETS["crazyflow"], " x")
    for r in (r for r in (_load(per_core_json) or []) if r.get("batch") == 4096):
        v, unc = r["draw_steps_per_s_best"], r["uncertainties"]
        line(f"one process per core @4096, {unc} (best)", v, TARGETS[unc], v >= TARGETS[unc])
        line(f"  its compile s ({r['workers']} processes, one compiles)", r["compile_s"], TARGETS["compile_s"],
             r["compile_s"] < TARGETS["compile_s"], " s")
        if cf4:
            ratio = v / r["workers"] / cf4[0]["steps_per_s"]
            line(f"  per core / crazyflow @4096 ({unc})", ratio, TARGETS["crazyflow"], ratio >= TARGETS["crazyflow"],
                 " x")
    ref = _load(reference_json)
    if ref and "none" in at:
        ncores = at["none"]["n_devices"]
        per_core = at["none"]["draw_steps_per_s_best"] / ncores
        ratio = per_core / ref["numpy_steps_per_s"]
        line(f"omnijax per core (@4096 / {ncores}) / NumPy 1 core", ratio, TARGETS["numpy_per_core"],
             ratio >= TARGETS["numpy_per_core"], " x")
        if "agreement" in ref:
            a = ref["agreement"]
            lines.append(f"{'agreement with NumPy reference (float64)':<44s} max|dx| {a['max_abs_dx']:.3g} "
                         f"over {a['steps']} steps, tol {a['tol']:.1g}: {'PASS' if a['ok'] else 'FAIL'}")
    for r in recs:
        if "flops_per_draw_step" in r:
            lines.append(f"one draw-step ({r['uncertainties']}): {r['flops_per_draw_step']:.0f} flops, "
                         f"{r['transcendentals_per_draw_step']:.0f} transcendentals, "
                         f"{r['bytes_per_draw_step']:.0f} bytes (XLA cost analysis)")
        if "peak_fraction_matmul" in r:
            lines.append(f"fraction of peak @4096 {r['uncertainties']}: {r['peak_fraction_matmul']:.3%} of the "
                         f"measured matmul peak ({r['matmul_peak_flops']:.3g} FLOP/s), "
                         f"{r.get('peak_fraction_theoretical', 0):.3%} of the theoretical "
                         f"({r.get('theoretical_peak_flops', 0):.3g})")
    return lines


# ----------------------------------------------------------------------------- main

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default=",".join(map(str, BATCHES)))
    ap.add_argument("--uncertainties", default="none,all", help="comma-separated subset of none,all")
    ap.add_argument("--target-s", type=float, default=3.0, help="aimed wall seconds of one execution")
    ap.add_argument("--min-time", type=float, default=3.0, help="timed seconds per record, at least")
    ap.add_argument("--repeats", type=int, default=3, help="timed executions per record, at least")
    ap.add_argument("--duration", type=float, help="simulated seconds (overrides --target-s)")
    ap.add_argument("--no-cost", action="store_true", help="skip the cost analysis and the peak")
    ap.add_argument("--no-barriers", action="store_true", help="time the step without fusion barriers (omnijax.fusion)")
    ap.add_argument("--cost-only", action="store_true", help="only the cost analysis and the peak")
    ap.add_argument("--cost-batch", type=int, default=64, help="batch of the lowered step for the cost analysis")
    ap.add_argument("--peak-n", type=int, default=2048, help="matmul size for the measured peak")
    ap.add_argument("--hlo", help="write the optimized HLO of one vmapped step to this file")
    ap.add_argument("--json", help="write the list of records to this file (rewritten after each)")
    ap.add_argument("--targets", action="store_true", help="only print the comparison with the targets")
    ap.add_argument("--core-json", help="--targets: records of this script")
    ap.add_argument("--crazyflow-json", help="--targets: records of crazyflow_bench.py")
    ap.add_argument("--reference-json", help="--targets: record of compare_reference.py")
    ap.add_argument("--per-core-json", help="--targets: records of per_core.py")
    a = ap.parse_args(argv)
    if a.targets:
        print("\n".join(targets(a.core_json, a.crazyflow_json, a.reference_json, a.per_core_json)))
        return
    uncs = [u for u in a.uncertainties.split(",") if u]
    for u in uncs:
        if u not in UNCERTAINTIES:
            ap.error(f"unknown uncertainties {u!r}; expected none or all")
    recs = []

    def dump():
        if a.json:
            Path(a.json).parent.mkdir(parents=True, exist_ok=True)
            with open(a.json, "w") as f:
                json.dump(recs, f, indent=1)

    print(f"# {cpu_model()}, {os.cpu_count()} cores, jax {jax.__version__}, devices {jax.local_devices()}",
          flush=True)
    if not a.cost_only:
        for b in (int(s) for s in a.batches.split(",")):
            for u in uncs:
                r = bench(b, u, a.target_s, a.min_time, a.repeats, a.duration, barriers=not a.no_barriers)
                recs.append(r)
                print(f"batch {b:6d} {u:4s}: {r['draw_steps_per_s']:10.4g} draw-steps/s (median of {r['reps']}, "
                      f"best {r['draw_steps_per_s_best']:.4g}), compile {r['compile_s']:.2f} s, "
                      f"{r['n_steps']} steps, {r['n_devices']} device(s), cpu util {r['cpu_util']:.2f}, "
                      f"ok {r['n_ok']}/{b}", flush=True)
                dump()
    if not a.no_cost:
        peak = {**theoretical_peak(), **measured_peak(a.peak_n)}
        for u in uncs:
            c = cost_per_step(u, batch=a.cost_batch, hlo_path=a.hlo if u == uncs[0] else None)
            c.update(peak)
            ref = [r for r in recs if r.get("batch") == 4096 and r["uncertainties"] == u]
            if ref:
                achieved = c["flops_per_draw_step"] * ref[0]["draw_steps_per_s_best"]
                c.update(achieved_flops_at_4096=achieved,
                         peak_fraction_matmul=achieved / c["matmul_peak_flops"],
                         peak_fraction_theoretical=achieved / c.get("theoretical_peak_flops", np.nan))
            recs.append(c)
            print(f"one draw-step ({u}): {c['flops_per_draw_step']:.0f} flops, "
                  f"{c['transcendentals_per_draw_step']:.0f} transcendentals, {c['bytes_per_draw_step']:.0f} "
                  f"bytes, {c['step_fusions']} fusions; prelude per draw {c['prelude_flops_per_draw_lowered']:.0f} "
                  f"flops (unoptimized HLO)",
                  flush=True)
            if "peak_fraction_matmul" in c:
                print(f"  at 4096: {c['achieved_flops_at_4096']:.3g} FLOP/s = {c['peak_fraction_matmul']:.2%} of "
                      f"the matmul peak {c['matmul_peak_flops']:.3g}, {c['peak_fraction_theoretical']:.2%} of "
                      f"the theoretical {c.get('theoretical_peak_flops', np.nan):.3g} ({c.get('peak_formula')})",
                      flush=True)
            dump()
        if not recs or all("draw_steps_per_s" not in r for r in recs):
            print(f"peak: matmul {peak['matmul_peak_flops']:.3g} FLOP/s, theoretical "
                  f"{peak.get('theoretical_peak_flops', np.nan):.3g} ({peak.get('peak_formula')})")
    dump()


if __name__ == "__main__":
    main()
