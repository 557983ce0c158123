"""Peak RSS of the Monte Carlo engine against the number of draws (chunk size fixed).

    python benchmarks/montecarlo_rss.py --draws 4096 --chunk 1024 --out results/mc4096.parquet

Runs Hedral, SMC, maneuver 3, 20 s, every perturbation kind on, through ``omnijax.engine``
(the path of ``omnijax sweep``), writes the rows, and prints wall time and peak RSS
(``resource.getrusage``, the process's high-water mark).
"""
import argparse
import os
import resource
import sys
import time

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count()}")

import numpy as np  # noqa: E402

from omnijax import engine, perturbations  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=4096)
    ap.add_argument("--chunk", type=int, default=1024)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--kappa", type=float, default=10.0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    cell = {"config": "hedral", "controller": "smc", "maneuver": "m3", "seed": 0, "kappa": a.kappa,
            "sim": {"duration": a.duration, "eval_start": min(5.0, a.duration / 2)},
            "perturbations": list(perturbations.NAMES), "labels": {"config": "hedral"}}
    t0 = time.perf_counter()
    parts = [engine.run_chunk(cell, np.arange(s, min(s + a.chunk, a.draws)), chunk=a.chunk)
             for s in range(0, a.draws, a.chunk)]
    wall = time.perf_counter() - t0
    import pandas as pd

    df = pd.concat(parts, ignore_index=True)
    if a.out:
        df.to_parquet(a.out)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"draws {a.draws} chunk {a.chunk}: wall {wall:.1f} s, peak RSS {rss:.0f} MiB, "
          f"ok {np.mean(df.status == 0):.1%}, rows {len(df)}", file=sys.stdout)


if __name__ == "__main__":
    main()
