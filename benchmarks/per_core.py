"""core.py's chunk in one process per core, each with one host device whose fusions XLA does not split.

    python benchmarks/per_core.py [--batch 4096] [--uncertainties none,all] [--min-time 10] [--json FILE]

Why (docs/performance.md, "XLA:CPU's split fusions"): XLA:CPU's ParallelTaskAssigner cuts each
large loop fusion into as many tasks as the client's intra-op pool has threads (the process's
cores, or its device count if larger), so on two cores 150-190 of the step's fusions are split
in two, and one process with a device per core runs at about 0.94x of two processes pinned to a
core each. The pool is sized when jax's CPU client is made: a client made while the process may
use one core has a one-thread pool and splits nothing (``unsplit_client``). Every thread of the
process is then let onto all the cores again, so the compiler's threads use them (compiling
with both cores: 17.5 s where a process pinned to one core took 22-26 s), and the operating
system puts the workers' one-threaded executions on different cores.

What runs: ``--workers`` (default: the usable cores) processes of this script. Worker 0
compiles core.py's chunk program for batch / workers draws (``runner._chunk_fn`` on its one
device) and writes it to JAX's persistent compilation cache (a temporary folder); then the
others lower the same program and load it from the cache. After one warm-up execution each,
they start together and run for at least ``--min-time`` seconds; worker k flies draws
[k b, (k + 1) b) of the same cell and seed as core.py's batch. The record's ``draw_steps_per_s``
is the sum of the workers' rates (each its batch x n_steps / its median wall; ``_best`` with
their best walls); ``compile_s`` is worker 0's compilation, ``load_s`` the others' lowering and
cache load. ``n_ok`` sums the workers' draws that stayed ok: the same draws as core.py's
batch, so the same count.

This is how a 2-core machine runs the engine fastest; the sweep executors do not yet start
workers this way (docs/performance.md, "XLA:CPU's split fusions").
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEVICE_FLAG = "xla_force_host_platform_device_count"


def _pin(cores: set):
    """Every thread of this process onto ``cores``."""
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cores)
        except OSError:  # a thread that ended meanwhile
            pass


def unsplit_client() -> bool:
    """Start jax's CPU client with one host device and a one-thread intra-op pool (made while the
    process may use only its first core), then let every thread of the process onto all of its
    cores again. Call before jax (or omnijax, which imports it) is imported; False, doing nothing,
    when jax is already imported or CPU affinity is not available (not Linux)."""
    if "jax" in sys.modules or not hasattr(os, "sched_setaffinity"):
        return False
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if DEVICE_FLAG not in f)
    os.environ["XLA_FLAGS"] = f"{flags} --{DEVICE_FLAG}=1".strip()
    cores = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cores)})
    try:
        import jax

        jax.devices("cpu")
    finally:
        _pin(cores)
    return True


def _say(**msg):
    print(json.dumps(msg), flush=True)


def _wait(word: str):
    line = sys.stdin.readline().strip()
    if line != word:
        raise SystemExit(f"worker: expected {word!r} from the driver, got {line!r}")


def worker(k: int, n_workers: int, batch: int, unc: str, duration: float, min_time: float, cache: str):
    """One worker (``--worker K``): the protocol is lines of JSON to the driver, words back."""
    if not unsplit_client():
        raise SystemExit("worker: jax was imported before the client could be made on one core")
    import jax
    import numpy as np

    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    sys.path.insert(0, str(HERE))
    import core

    from omnijax import runner

    sim, cell = core.make(batch, unc, duration)
    fn = runner._chunk_fn(sim, runner.local_devices(None))
    args = core.chunk_args(cell, batch)
    args = args[:2] + (args[2] + np.uint32(k * batch),) + args[3:]  # draws [k b, (k + 1) b)
    if k:
        _wait("compiled")  # worker 0's program is in the cache
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    splits = compiled.as_text().count("outer_dimension_partitions")
    _say(event="compiled", seconds=time.perf_counter() - t0, splits=splits)
    cores = sorted(os.sched_getaffinity(0))
    _pin({cores[k % len(cores)]})  # worker k on its own core for the runs: no migrations, no sharing
    out = jax.block_until_ready(compiled(*args))  # warm-up
    _say(event="ready")
    _wait("go")
    out, walls, cpu_util = core.timed(compiled, args, 3, min_time)
    _say(event="done", walls=walls, n_steps=sim.n_steps, n_ok=int((np.asarray(out[0]["status"]) == 0).sum()),
         cpu_util=cpu_util)


def _read(proc, event: str) -> dict:
    for line in proc.stdout:
        try:
            msg = json.loads(line)
        except ValueError:
            continue  # a library's message on stdout
        if msg.get("event") == event:
            return msg
    proc.wait()
    raise RuntimeError(f"a worker ended (exit {proc.returncode}) before {event!r}: "
                       f"{Path(proc.log).read_text()[-2000:]}")


def _send(proc, word: str):
    proc.stdin.write(word + "\n")
    proc.stdin.flush()


def bench(batch: int = 4096, unc: str = "all", duration: float = 2.197, min_time: float = 10.0,
          workers: int | None = None) -> dict:
    """One record: ``workers`` processes, batch / workers draws each, run at once."""
    import numpy as np

    n = workers or len(os.sched_getaffinity(0))
    if batch % n:
        raise ValueError(f"batch {batch} is not a multiple of the {n} workers")
    b = batch // n
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    with tempfile.TemporaryDirectory(prefix="omnijax-per-core-") as cache:
        cmd = [sys.executable, __file__, "--worker", "{k}", "--workers", str(n), "--batch", str(b),
               "--uncertainties", unc, "--duration", str(duration), "--min-time", str(min_time), "--cache", cache]
        procs = []
        for k in range(n):
            log = Path(cache) / f"worker{k}.log"  # stderr to a file: a full pipe would stop the worker
            with open(log, "w") as err:
                procs.append(subprocess.Popen([c.format(k=k) for c in cmd], stdin=subprocess.PIPE,
                                              stdout=subprocess.PIPE, stderr=err, text=True, env=env))
            procs[-1].log = log
        try:
            t0 = time.perf_counter()
            compiled = [_read(procs[0], "compiled")]
            compile_wall = time.perf_counter() - t0
            for p in procs[1:]:
                _send(p, "compiled")
            compiled += [_read(p, "compiled") for p in procs[1:]]
            for p in procs:
                _read(p, "ready")
            for p in procs:
                _send(p, "go")
            done = [_read(p, "done") for p in procs]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                p.wait()
    steps = done[0]["n_steps"]
    rates = [b * steps / float(np.median(d["walls"])) for d in done]
    best = [b * steps / min(d["walls"]) for d in done]
    return dict(impl="omnijax-per-core", batch=batch, uncertainties=unc, dtype="float32", n_steps=steps,
                duration_s=duration, workers=n, n_devices=n, batch_per_worker=b,
                draw_steps_per_s=sum(rates), draw_steps_per_s_best=sum(best), worker_rates=rates,
                reps=[len(d["walls"]) for d in done], compile_s=compiled[0]["seconds"],
                compile_wall_s=compile_wall, load_s=[c["seconds"] for c in compiled[1:]],
                splits=[c["splits"] for c in compiled], n_ok=sum(d["n_ok"] for d in done),
                cpu_util=[d["cpu_util"] for d in done], load_avg_1min=os.getloadavg()[0])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4096, help="draws in all (split evenly over the workers)")
    ap.add_argument("--uncertainties", default="none,all", help="comma-separated subset of none,all")
    ap.add_argument("--duration", type=float, default=2.197, help="simulated seconds (core.py's at 4096)")
    ap.add_argument("--min-time", type=float, default=10.0, help="timed seconds per worker, at least")
    ap.add_argument("--workers", type=int, help="processes (default: the usable cores)")
    ap.add_argument("--json", help="write the list of records to this file")
    ap.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--cache", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker is not None:
        return worker(a.worker, a.workers, a.batch, a.uncertainties, a.duration, a.min_time, a.cache)
    recs = []
    for unc in (u for u in a.uncertainties.split(",") if u):
        if unc not in ("none", "all"):
            ap.error(f"unknown uncertainties {unc!r}; expected none or all")
        r = bench(a.batch, unc, a.duration, a.min_time, a.workers)
        recs.append(r)
        print(f"batch {a.batch} {unc:4s} in {r['workers']} processes: {r['draw_steps_per_s']:.4g} draw-steps/s "
              f"(best {r['draw_steps_per_s_best']:.4g}; per worker "
              f"{', '.join(f'{x:.4g}' for x in r['worker_rates'])}), "
              f"compile {r['compile_s']:.1f} s, cache loads {', '.join(f'{x:.1f}' for x in r['load_s'])} s, "
              f"split fusions {r['splits']}, ok {r['n_ok']}/{a.batch}", flush=True)
        if a.json:
            Path(a.json).parent.mkdir(parents=True, exist_ok=True)
            Path(a.json).write_text(json.dumps(recs, indent=1))


if __name__ == "__main__":
    main()
