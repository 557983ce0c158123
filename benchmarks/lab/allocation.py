"""Bound-aware allocation: accuracy and cost per step of each method, batch 4096, float32; and
the cost of the full closed-loop step per allocation and per attitude representation.

    python3 benchmarks/lab/allocation.py [--batch 4096] [--configs hedral,tilt,tilt_hedral] [--json FILE]
                                     [--rollout]      # also the full closed-loop step per allocation
                                     [--attitudes euler,so3]  # ... and per attitude option (with --rollout)

Workload: per draw, the wrench that holds a hover at an attitude drawn uniformly over the sphere
of gravity directions (roll uniform, sin(pitch) uniform, yaw uniform), plus a random demand of up
to 2 m/s^2 and 5 rad/s^2 (what a feedback law adds), ranges omega <= 1500 rad/s and +-90 deg.
Methods (omnijax.control.bounded): the paper's min-norm (G_b^+ w, then the inverse map, clamped
by the actuators), the semismooth Newton used by the 'bounded' allocation (K steps), and
Dykstra's alternating projections (N steps). Accuracy is measured in float64 on the float32
answers against a float64 reference (Newton, 30 steps; the unit tests check it against Dykstra
with 4000 steps): wrench residual where the wrench is reachable within the bounds, excess of
|v| over the reference's (the objective), and whether every value is inside the bounds.
Timing: ``jit(vmap(method))``, compiled apart, one warm-up, then the median of >= 5 runs
ending in ``block_until_ready``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from omnijax import configs, control, plant, rollout, setup  # noqa: E402
from omnijax.control import bounded  # noqa: E402
from omnijax.params import default_params  # noqa: E402


def workload(n, seed=0):
    """(n, 12) states and (n, 6) demanded accelerations."""
    rng = np.random.default_rng(seed)
    roll = rng.uniform(-math.pi, math.pi, n)
    pitch = np.arcsin(rng.uniform(-0.999, 0.999, n))  # away from theta = +-90 deg (Euler form of the state)
    yaw = rng.uniform(-math.pi, math.pi, n)
    x = np.zeros((n, 12))
    x[:, 3:6] = np.stack([roll, pitch, yaw], 1)
    acc = np.concatenate([rng.uniform(-1, 1, (n, 3)) * 2.0 / math.sqrt(3), rng.uniform(-1, 1, (n, 3)) * 5.0], 1)
    return x, acc


def model_for(cfg, dtype):
    p = default_params(dtype)
    lim = setup.default_limits(cfg, dtype=dtype)
    return p, lim, control.control_model(cfg, p, control.make_gains("smc", dtype=dtype), lim)


def methods(cfg, model, lim):
    """name -> per-draw function wrench (6,) -> u (nu,)."""
    bm = model.bounded

    def min_norm(w):
        return jnp.clip(configs.inverse(cfg, model.Gb_pinv @ w), lim[0], lim[1])

    def newton(k):
        def f(w):
            v_star = model.Gb_pinv @ w
            return bounded.allocate(cfg, bm, v_star, w / model.nominal.k_f, configs.inverse(cfg, v_star), False, k)[0]
        return f

    def dykstra(k):
        def f(w):
            v = bounded.solve(cfg, bm, model.Gb_pinv @ w, lim[0], lim[1], k)
            return jnp.clip(configs.inverse(cfg, v), lim[0], lim[1])
        return f

    out = {"min_norm": min_norm}
    out.update({f"newton_{k}": newton(k) for k in (1, 2, 3, 4, 6)})
    out.update({f"dykstra_{k}": dykstra(k) for k in (40, 200, 1000)})
    return out


TIMES = {}


def timed(fn, *args, runs=5, min_time=0.5):
    lowered = jax.jit(fn).lower(*args)
    t0 = time.perf_counter()
    comp = lowered.compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(comp(*args))
    times, cpu, t_start = [], [], time.perf_counter()
    while len(times) < runs or time.perf_counter() - t_start < min_time:
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(comp(*args))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    TIMES["cpu_s"] = float(np.median(cpu))  # process CPU time of one call: robust to a shared machine
    return float(np.median(times)), compile_s


def bench_config(name, batch, only=None):
    cfg = configs.get_config(name)
    x, acc = workload(batch)
    p64, lim64, m64 = model_for(cfg, jnp.float64)
    _, lim32, m32 = model_for(cfg, jnp.float32)
    w64 = jax.vmap(lambda xx, a: plant.inverse_dynamics(p64, xx, a))(jnp.asarray(x), jnp.asarray(acc))
    w32 = jnp.asarray(w64, jnp.float32)
    # reference: float64 Newton, 30 steps
    ref = methods(cfg, m64, lim64)
    u_ref = jax.jit(jax.vmap(lambda w: bounded.allocate(cfg, m64.bounded, m64.Gb_pinv @ w, w / p64.k_f,
                                                         configs.inverse(cfg, m64.Gb_pinv @ w), False, 30)[0]))(w64)
    wrench = jax.jit(jax.vmap(lambda u: configs.wrench(cfg, p64, u)))
    vnorm = jax.jit(jax.vmap(lambda u: jnp.linalg.norm(configs.forward(cfg, u))))
    r_ref = wrench(u_ref) - w64
    reach = np.asarray(jnp.linalg.norm(r_ref, axis=1)) < 1e-6
    n_ref = np.asarray(vnorm(u_ref))
    del ref
    rows = []
    lo, hi = np.asarray(lim64[0]), np.asarray(lim64[1])
    for mname, fn in methods(cfg, m32, lim32).items():
        if only is not None and mname not in only:
            continue
        vf = jax.vmap(fn)
        sec, comp = timed(vf, w32)
        u = np.asarray(vf(w32), np.float64)
        r = np.asarray(wrench(jnp.asarray(u)) - w64)
        rf, rm = np.linalg.norm(r[:, :3], axis=1), np.linalg.norm(r[:, 3:], axis=1)
        excess = np.asarray(vnorm(jnp.asarray(u))) / n_ref - 1
        tol = 1e-6 * np.maximum(np.abs(lo), np.abs(hi))  # float32 images of the bounds
        inside = np.all((u >= lo - tol) & (u <= hi + tol), axis=1)
        rows.append(dict(
            config=name, method=mname, batch=batch, us_per_call=sec * 1e6, ns_per_draw=sec / batch * 1e9,
            cpu_ns_per_draw=TIMES["cpu_s"] / batch * 1e9,
            compile_s=comp, reachable_frac=float(reach.mean()),
            force_res_median_N=float(np.median(rf[reach])), force_res_max_N=float(rf[reach].max()),
            moment_res_max_Nm=float(rm[reach].max()),
            solved_frac=float(np.mean((rf[reach] < 1e-4) & (rm[reach] < 1e-4))),
            norm_excess_max=float(np.abs(excess[reach]).max()), inside_frac=float(inside.mean()),
        ))
        print(json.dumps(rows[-1]), flush=True)
    return rows


def bench_rollout(batch, duration=0.1, attitudes=("euler",)):
    """Cost per closed-loop step (controller + allocation + one RK4 plant step with the actuator
    model) per allocation and attitude representation (``sim.attitude``): ``jit(vmap(rollout))``
    on one device, Tilt-Hedral, SMC, maneuver 3."""
    from omnijax import perturbations

    out = []
    for alloc, att in ((a, t) for t in attitudes for a in bounded.ALLOCATIONS):
        sim = setup.make_sim("tilt_hedral", "smc", duration, allocation=alloc, eval_start=0.0, attitude=att)
        # bounded_rate: with the servo slew limit (150 deg/s) the allocation respects
        spec = [{"kind": "servo_delay"}] if alloc == "bounded_rate" else None
        cell = setup.make_inputs(sim, "m3", perturbations_spec=spec)
        keys = jax.vmap(lambda i: perturbations.draw_key(0, i))(jnp.arange(batch, dtype=jnp.uint32))

        def fly(cell, keys, sim=sim):
            return jax.vmap(lambda k: rollout.rollout(sim, cell, jnp.float32(1.0), k)[0]["rms_pos"])(keys)

        sec, comp = timed(fly, cell, keys, runs=3, min_time=0.5)
        rec = {"allocation": alloc, "attitude": att, "batch": batch, "steps": sim.n_steps, "s_per_call": sec,
               "compile_s": comp,
               "ns_per_draw_step": sec / (batch * sim.n_steps) * 1e9,
               "cpu_ns_per_draw_step": TIMES["cpu_s"] / (batch * sim.n_steps) * 1e9, "devices": 1}
        print(json.dumps(rec), flush=True)
        out.append(rec)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--configs", default="hedral,tilt,tilt_hedral")
    ap.add_argument("--rollout", action="store_true", help="also time the full closed-loop step per allocation")
    ap.add_argument("--attitudes", default="euler", help="with --rollout: comma-separated subset of euler,so3")
    ap.add_argument("--methods", default=None, help="comma-separated subset of the methods (default: all)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    only = None if args.methods is None else set(args.methods.split(","))
    rows = [r for c in args.configs.split(",") for r in bench_config(c.strip(), args.batch, only)]
    roll = bench_rollout(args.batch, attitudes=tuple(args.attitudes.split(","))) if args.rollout else []
    res = dict(device=jax.devices()[0].device_kind, platform=jax.default_backend(), allocation=rows, rollout=roll)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return res


if __name__ == "__main__":
    main()
