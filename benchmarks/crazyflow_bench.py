"""Time crazyflow's batched step (peer JAX simulator) at several batch sizes.

Run with the interpreter of its own venv (see ``setup_crazyflow.sh``); crazyflow is never a
dependency of omnijax:

    benchmarks/.venv-crazyflow/bin/python benchmarks/crazyflow_bench.py --json out.json

One step, as configured here (closest to the omnijax workload, dt = 1 ms):
  model       ``Dynamics.first_principles``: quaternion rigid body, quadratic thrust/torque
              curves, first-order rotor-speed dynamics, cf21B_500 drone
  integrator  ``Integrator.rk4`` (4 derivative evaluations, held command)
  controller  ``Control.state``: Mellinger state -> attitude -> force/torque -> rotor speed,
              every stage at 1000 Hz, so the full controller runs on every step
  plus        rotor-command clip, floor clip, step counter.
The setpoint is fixed during the timed ``lax.scan`` (hover 1 m above the start).

Compilation (``jit(...).lower(...).compile()``) is timed apart from execution; every execution
is closed by ``block_until_ready``. steps_per_s counts draw-steps: batch * steps / wall.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from importlib.metadata import version

import jax
import jax.numpy as jnp
import numpy as np
from crazyflow.control import Control
from crazyflow.dynamics import Dynamics
from crazyflow.sim import Sim
from crazyflow.sim.integration import Integrator

FREQ = 1000  # Hz, dt = 1 ms as in the omnijax benchmark
NOTE = ("1 step = Mellinger state+attitude+force_torque controller (all at 1 kHz) + "
        "first_principles quadrotor dynamics (with rotor lag) integrated by RK4, dt=1 ms")


def bench(batch: int, steps: int, min_time: float) -> dict:
    t0 = time.perf_counter()
    sim = Sim(n_worlds=batch, n_drones=1, dynamics=Dynamics.first_principles,
              control=Control.state, integrator=Integrator.rk4, freq=FREQ,
              state_freq=FREQ, attitude_freq=FREQ, force_torque_freq=FREQ, device="cpu")
    cmd = np.zeros((batch, 1, 16), dtype=np.float32)
    cmd[..., :3] = np.asarray(sim.data.states.pos)
    cmd[..., 2] += 1.0
    cmd[..., 12] = 1.0  # identity quaternion (xyzw)
    sim.state_control(jnp.asarray(cmd))
    build_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    step = sim._step.lower(sim.data, n_steps=steps).compile()
    compile_s = time.perf_counter() - t0

    data = jax.block_until_ready(step(sim.data))  # warm-up run
    walls = []
    t_start = time.perf_counter()
    while len(walls) < 3 or time.perf_counter() - t_start < min_time:
        t0 = time.perf_counter()
        data = jax.block_until_ready(step(data))
        walls.append(time.perf_counter() - t0)
    wall = float(np.median(walls))
    pos = np.asarray(data.states.pos)
    return dict(impl="crazyflow", crazyflow_version=version("crazyflow"), jax_version=jax.__version__,
                batch=batch, steps=steps, reps=len(walls), wall_s=wall,
                steps_per_s=batch * steps / wall, compile_s=compile_s, build_s=build_s,
                dtype=str(pos.dtype), finite=bool(np.isfinite(pos).all()),
                devices=[str(d) for d in jax.devices()], cpu_count=os.cpu_count(),
                machine=platform.processor() or platform.machine(), note=NOTE)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="1,64,1024,4096,16384",
                    help="comma-separated batch sizes (n_worlds)")
    ap.add_argument("--steps", type=int, default=100, help="steps per timed scan")
    ap.add_argument("--min-time", type=float, default=1.0, help="seconds of timed runs per batch")
    ap.add_argument("--json", help="write the list of records to this file")
    a = ap.parse_args()
    json_path = os.path.abspath(a.json) if a.json else None
    os.chdir(tempfile.gettempdir())  # MuJoCo writes MUJOCO_LOG.TXT to the cwd: keep it out of the repo
    recs = []
    for b in (int(s) for s in a.batches.split(",")):
        r = bench(b, a.steps, a.min_time)
        recs.append(r)
        print(f"batch {b:6d}: {r['steps_per_s']:12.4g} draw-steps/s  compile {r['compile_s']:.2f} s"
              f"  build {r['build_s']:.2f} s  finite={r['finite']}", flush=True)
        if json_path:  # rewrite after each batch so a cut run keeps what it measured
            with open(json_path, "w") as f:
                json.dump(recs, f, indent=1)


if __name__ == "__main__":
    main()
