"""A reduced ``omnijax sweep sweeps/paper_uif.yaml``, timed with and without early stopping.

    python benchmarks/lab/uif_early_stop.py [--sweep sweeps/paper_uif.yaml] [--draws 64] [--cells 2]
        [--pick-seed 0] [--cell-ids c0004,c0017] [--before DIR] [--repeats 1] [--order before,after]
        [--json FILE]

The sweep file is loaded as is, with ``draws`` and ``chunk`` set to ``--draws`` (one part per
cell, as the paper sweep has), and ``--cells`` of its cells with random perturbations are
picked at random (``--pick-seed``; or named by ``--cell-ids``). Each side runs in its own
Python process (fresh compilation caches), the sides alternate (before, after, before, ...),
and each process runs every picked cell through ``sweep.run_part`` (what ``omnijax sweep``
runs per part) twice: ``cold`` includes the compilations, ``warm`` is the second pass.

- ``after``: this checkout, as shipped (decided draws stop: ``omnijax.rollout``).
- ``before``: ``--before DIR``, the ``omnijax`` package of another checkout (e.g. the commit
  before early stopping: ``git archive REV omnijax | tar -x -C DIR``); without it, this
  checkout with ``Sim.early_stop=False`` and ``bisect.search(early_stop=False)`` (every draw
  flies the whole flight at every probe, and every scan point).

Printed and in ``--json``: seconds per side and cell, the factors before/after (cold and
warm wall time, and warm process CPU seconds: on a shared machine the wall time of the same
code varies by 2x and more with the load, its CPU seconds much less), and how many rows'
kappa* differ between the sides (0 expected against this checkout
with early_stop off; a few chaotic draws may differ against another commit's compiled loop).
The machine may be shared: the load average and the process CPU use are recorded.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def pick_cells(sweep_path: str, draws: int, n_cells: int, seed: int, ids: list[str] | None):
    """(sweep dict with draws/chunk reduced, the picked cell dicts)."""
    import numpy as np

    from omnijax import perturbations, sweep

    sw = sweep.load(sweep_path)
    sw = {**sw, "draws": int(draws), "chunk": int(draws)}
    cells = sweep.cells(sw)
    if ids:
        by_id = {c["cell_id"]: c for c in cells}
        missing = [i for i in ids if i not in by_id]
        if missing:
            raise SystemExit(f"no cell(s) {missing} in {sweep_path}")
        return sw, [by_id[i] for i in ids]
    random = [c for c in cells if c.get("perturbations") and not perturbations.is_deterministic(c["perturbations"])]
    rng = np.random.default_rng(seed)
    take = rng.choice(len(random), size=min(n_cells, len(random)), replace=False)
    return sw, [random[i] for i in sorted(take)]


def worker(args) -> None:
    """One side: run the cells twice, print a JSON line of timings and kappa* per row."""
    if args.side == "before" and not args.before:  # this checkout, nothing stops early
        from omnijax import bisect, engine

        real = engine.build
        engine.build = lambda cell: (lambda s, i: (s._replace(early_stop=False), i))(*real(cell))
        def whole(real):
            return lambda *a, **k: real(*a, **{**k, "early_stop": False})

        bisect.search, bisect.certify = whole(bisect.search), whole(bisect.certify)
    import jax
    import numpy as np

    from omnijax.sweep import executors

    cells = json.loads(Path(args.cells_json).read_text())
    out = dict(side=args.side, omnijax=str(Path(executors.__file__).resolve().parents[1]),
               devices=[str(d) for d in jax.local_devices()], cells={})
    for phase in ("cold", "warm"):
        for cell in cells:
            n = int(cell["draws"])
            t0, c0 = time.perf_counter(), time.process_time()
            df = executors.run_part(cell["cell"], 0, n, n)
            wall = time.perf_counter() - t0
            rec = out["cells"].setdefault(cell["cell"]["cell_id"], {})
            rec[f"{phase}_s"] = wall
            rec[f"{phase}_cpu_s"] = time.process_time() - c0
            rec[f"{phase}_cpu_util"] = rec[f"{phase}_cpu_s"] / (wall * len(jax.local_devices()))
            rec["kappa_star"] = np.asarray(df["kappa_star"], float).tolist()
    for phase in ("cold", "warm"):
        for what in ("s", "cpu_s"):
            out[f"{phase}_{what}"] = sum(r[f"{phase}_{what}"] for r in out["cells"].values())
    print("RESULT " + json.dumps(out))


def run_side(side: str, args, cells_json: Path) -> dict:
    env = dict(os.environ)
    path = str(Path(args.before).resolve()) if side == "before" and args.before else str(ROOT)
    env["PYTHONPATH"] = path + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, __file__, "--worker", side, "--cells-json", str(cells_json)]
    if args.before:
        cmd += ["--before", args.before]
    load0 = os.getloadavg()[0]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=str(ROOT))
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode or not lines:
        raise SystemExit(f"{side} side failed (rc {proc.returncode}):\n{proc.stderr[-4000:]}")
    rec = json.loads(lines[-1][7:])
    rec.update(load_avg_1min_start=load0, load_avg_1min_end=os.getloadavg()[0])
    return rec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sweep", default=str(ROOT / "sweeps" / "paper_uif.yaml"))
    ap.add_argument("--draws", type=int, default=64)
    ap.add_argument("--cells", type=int, default=2)
    ap.add_argument("--pick-seed", type=int, default=0)
    ap.add_argument("--cell-ids", default=None, help="comma-separated cell ids instead of a random pick")
    ap.add_argument("--before", default=None, help="directory holding the 'before' omnijax package")
    ap.add_argument("--repeats", type=int, default=1, help="before/after pairs")
    ap.add_argument("--order", default="before,after", help="which side runs first in each pair")
    ap.add_argument("--json", default=None)
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--cells-json", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        args.side = args.worker
        return worker(args)

    sys.path.insert(0, str(ROOT))
    import tempfile

    import numpy as np

    from omnijax.sweep import executors

    sw, cells = pick_cells(args.sweep, args.draws, args.cells, args.pick_seed,
                           args.cell_ids.split(",") if args.cell_ids else None)
    with tempfile.TemporaryDirectory() as tmp:
        cells_json = Path(tmp) / "cells.json"
        cells_json.write_text(json.dumps([{"cell": c, "draws": sw["draws"]} for c in cells]))
        runs = []
        for _ in range(args.repeats):
            for side in args.order.split(","):
                runs.append(run_side(side, args, cells_json))
                r = runs[-1]
                print(f"{side:>6s}: cold {r['cold_s']:7.1f} s, warm {r['warm_s']:7.1f} s "
                      f"(CPU {r['warm_cpu_s']:.1f} s)  "
                      + "  ".join(f"{cid} {v['warm_s']:.1f} s" for cid, v in r["cells"].items())
                      + f"  (load {r['load_avg_1min_start']:.1f})", flush=True)
    best = {side: {ph: min(r[ph] for r in runs if r["side"] == side) for ph in ("cold_s", "warm_s", "warm_cpu_s")}
            for side in ("before", "after")}
    b, a = [r for r in runs if r["side"] == "before"][-1], [r for r in runs if r["side"] == "after"][-1]
    differ = sum(int(np.sum(~np.isclose(a["cells"][c]["kappa_star"], b["cells"][c]["kappa_star"], rtol=1e-12,
                                        equal_nan=True))) for c in a["cells"])
    summary = dict(sweep=args.sweep, draws=sw["draws"], cells=[c["cell_id"] for c in cells],
                   labels={c["cell_id"]: c.get("labels") for c in cells}, before=args.before or "early_stop=False",
                   factor_cold=best["before"]["cold_s"] / best["after"]["cold_s"],
                   factor_warm=best["before"]["warm_s"] / best["after"]["warm_s"],
                   factor_warm_cpu=best["before"]["warm_cpu_s"] / best["after"]["warm_cpu_s"], best=best,
                   kappa_star_rows_differ=differ, usable_cpus=executors.usable_cpus(), runs=runs)
    print(f"cells {summary['cells']} ({', '.join(str(v) for v in summary['labels'].values())}), {sw['draws']} draws; "
          f"before = {summary['before']}")
    print(f"factor before/after: cold {summary['factor_cold']:.2f}x, warm {summary['factor_warm']:.2f}x, warm CPU "
          f"seconds {summary['factor_warm_cpu']:.2f}x (best of {args.repeats}); rows whose kappa* differ: {differ}")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))
    return summary


if __name__ == "__main__":
    main()
