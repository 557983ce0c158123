"""The cost of one runner chunk when only some of its rows fly: compaction of decided draws.

    python3 benchmarks/lab/compaction.py [--config tilt_hedral] [--real 256,130,64,10] [--repeats 3] [--rows 256]
        [--duration 15] [--json FILE]

One chunk of 256 rows (one compiled shape, both host devices, float32, SMC, maneuver 3,
random_disturbance, 15 s at 1 ms: a probe of ``sweeps/paper_uif.yaml``'s random cells) in which
the first ``real`` rows fly the whole flight (bounds inf) and the others stop before their first
block (bound ``-1e30``, as the runner's padding rows do). Without compaction every chunk costs
what a full one does (under vmap a loop runs every lane while any lane is undecided); with it
(``rollout.rollout_batch``) the cost follows the rows still flying. Wall seconds per call, the
best of ``--repeats`` after a first (compiling) call. To time another checkout's code, run this
file with ``PYTHONPATH=<that checkout>``.
"""
from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="tilt_hedral")
    ap.add_argument("--real", default="256,130,64,10")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=15.0)
    ap.add_argument("--rows", type=int, default=256, help="rows per chunk")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)

    import jax
    import numpy as np

    import omnijax
    from omnijax import metrics, perturbations, runner, setup

    sim = setup.make_sim(a.config, "smc", a.duration, eval_start=min(5.0, a.duration / 3), actuator_dynamics=False,
                         sequences=True)
    specs = perturbations.normalize(["random_disturbance"], "perturbations", 0.0)
    cell = setup.make_inputs(sim, "m3", None, None, specs)
    n, C = a.rows, len(metrics.DECIDABLE)
    records = []
    for real in (int(r) for r in a.real.split(",")):
        bounds = np.full((n, C), np.inf)
        bounds[real:] = -1e30
        t0 = time.perf_counter()
        runner.run_draws(sim, cell, 0, np.arange(n), kappa=1.0, chunk=n, bounds=bounds)
        first = time.perf_counter() - t0
        wall = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            runner.run_draws(sim, cell, 0, np.arange(n), kappa=1.0, chunk=n, bounds=bounds)
            wall.append(time.perf_counter() - t0)
        rec = dict(config=a.config, rows=n, real=real, first_call_s=first, wall_s=min(wall),
                   devices=len(jax.local_devices()), device=jax.devices()[0].device_kind, omnijax=omnijax.__file__,
                   load_avg_1min=os.getloadavg()[0])
        records.append(rec)
        print(f"{a.config}: {real:4d} of {n} rows fly  {min(wall):6.2f} s per call  (first call {first:.1f} s)",
              flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(records, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
