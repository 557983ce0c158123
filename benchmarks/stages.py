"""Where the time of one closed-loop step goes: the cost of each rollout stage by ablation.

    python3 benchmarks/stages.py [--config hedral] [--batch 2048] [--json FILE]

Each record times ``jit(vmap(rollout))`` (one device, float32, SMC, maneuver 3, 250 control
steps of 1 ms) with one stage replaced by a pass-through, in wall nanoseconds per draw-step,
the best of 7 calls, in a process pinned to one core (``taskset -c 0`` where it exists: the
process CPU time of XLA:CPU counts its spinning worker threads, so it is not used). A stage's cost is the full step's
minus that record's. The ablated programs compute something else, so this is a profile, not a
result: ``actuators`` keeps the delay line, the errors and the clamps and drops the lag's
closed-form solution at the RK4 stage times (``actuators.stages``); ``controller`` holds the
last command (no control law, no allocation); ``exchange`` drops the momentum exchange of an
actuator jump; ``metrics`` drops both metric stages; ``failure`` the status checks. ``shortcut``
is not an ablation: it is the rollout a cell without actuator lag or rate limit runs
(``Sim.actuator_dynamics`` False, same results).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time

ABLATIONS = ("full", "shortcut", "actuators", "controller", "exchange", "metrics", "failure")


def one(config: str, batch: int, ablate: str) -> dict:
    import jax
    import jax.numpy as jnp

    from omnijax import actuators, control, perturbations, plant, rollout, setup

    if ablate == "actuators":
        def stages(a, lag, y0, c, dt):
            u, _, sat = actuators.applied(a, c, jnp.zeros_like(c))
            z = jnp.zeros_like(c)
            return c, (u, u, u), (z, z, z), sat, u
        actuators.stages = stages
    elif ablate == "controller":
        rollout.control_stage = lambda sim, model, c, ref, dt_c: (
            c.cstate, c.u_prev, control.bounded.Activity(jnp.bool_(False), jnp.bool_(False)))
    elif ablate == "exchange":
        plant.jump_rates = lambda p, o, od, dh: tuple(od)
    elif ablate == "metrics":
        rollout.plant_metrics_stage = lambda cfg, acc, st, dt: acc
        rollout.control_metrics_stage = lambda acc, *args: acc
    elif ablate == "failure":
        rollout.failure_stage = lambda crit, singular_before, x, pose, u, alive, status, attitude=None: status
    sim = setup.make_sim(config, "smc", 0.25, eval_start=0.0, actuator_dynamics=ablate != "shortcut")
    cell = setup.make_inputs(sim, "m3")
    keys = jax.vmap(lambda i: perturbations.draw_key(0, i))(jnp.arange(batch, dtype=jnp.uint32))
    fn = jax.jit(lambda c, k: jax.vmap(lambda kk: rollout.rollout(sim, c, jnp.float32(1.0), kk)[0]["rms_pos"])(k))
    t0 = time.perf_counter()
    comp = fn.lower(cell, keys).compile()
    compile_s = time.perf_counter() - t0
    comp(cell, keys).block_until_ready()
    wall = []
    for _ in range(7):
        t0 = time.perf_counter()
        comp(cell, keys).block_until_ready()
        wall.append(time.perf_counter() - t0)
    return dict(config=config, batch=batch, ablate=ablate, ns_per_draw_step=min(wall) / (batch * sim.n_steps) * 1e9,
                compile_s=compile_s, device=jax.devices()[0].device_kind, platform=jax.default_backend(),
                load_avg_1min=os.getloadavg()[0])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="hedral")
    ap.add_argument("--batch", type=int, default=2048)
    ap.add_argument("--json", default=None)
    ap.add_argument("--one", default=None, choices=ABLATIONS, help=argparse.SUPPRESS)  # a child process
    a = ap.parse_args(argv)
    if a.one:
        print(json.dumps(one(a.config, a.batch, a.one)))
        return 0
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=1"}
    recs = []
    for ab in ABLATIONS:  # one process each: the patches must not leak between records
        pin = ["taskset", "-c", "0"] if shutil.which("taskset") else []
        out = subprocess.run(pin + [sys.executable, __file__, "--config", a.config, "--batch", str(a.batch),
                                    "--one", ab], env=env, check=True, capture_output=True, text=True).stdout
        recs.append(json.loads(out.strip().splitlines()[-1]))
        full = recs[0]["ns_per_draw_step"]
        r = recs[-1]
        print(f"{ab:11s} {r['ns_per_draw_step']:7.0f} ns/draw-step"
              + ("" if ab == "full" else f"   stage cost {full - r['ns_per_draw_step']:6.0f} "
                 f"({100 * (1 - r['ns_per_draw_step'] / full):.0f} %)"), flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(recs, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
