"""Two versions of omnijax in one process, timed alternately on core.py's workload: a change's speed-up
measured so that the machine's drift (up to 1.5x over minutes on a shared host) reaches both alike.

    python3 benchmarks/pair.py --before REV [--uncertainties none,all] [--batch 4096] [--steps 700]
                               [--rounds 16] [--json FILE]

``REV``'s ``omnijax/`` is extracted (``git archive``) into a temporary folder as the package
``omnijax_before`` (the package imports itself relatively, so both load side by side). For each
uncertainty setting, each version's ``runner._chunk_fn`` is compiled for one chunk of ``--batch``
draws flying ``--steps`` control steps of 1 ms (``core.make``'s sim and cell, built by each version), run once, then the
two are called alternately ``--rounds`` times. Reported per version: best and median draw-steps/s,
compile seconds, draws that flew the whole flight; and the per-round ratios (after / before).
"""
from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")

import argparse  # noqa: E402
import importlib  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tarfile  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import core  # noqa: E402


def extract(rev: str, into: Path) -> str:
    """``rev``'s omnijax/ as the package ``omnijax_before`` under ``into``; returns the package name."""
    tar = subprocess.run(["git", "archive", rev, "omnijax"], cwd=ROOT, check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as t:
        t.extractall(into, filter="data")
    (into / "omnijax").rename(into / "omnijax_before")
    sys.path.insert(0, str(into))
    return "omnijax_before"


def program(package: str, unc: str, batch: int, steps: int):
    """(compiled chunk function, its arguments, compile s, draws ok) of one version: core.py's
    sim, cell and chunk arguments, built by that version (``core.make``, ``core.chunk_args``)."""
    R = importlib.import_module(f"{package}.runner")
    sim, cell = core.make(batch, unc, steps * core.DT, package=package)
    args = core.chunk_args(cell, batch, package=package)
    t0 = time.perf_counter()
    comp = R._chunk_fn(sim, R.local_devices()).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(comp(*args))
    return comp, args, compile_s, int((np.asarray(out[0]["status"]) == 0).sum())


def pair(packages: dict, unc: str, batch: int, steps: int, rounds: int) -> dict:
    progs = {k: program(p, unc, batch, steps) for k, p in packages.items()}
    walls = {k: [] for k in progs}
    for _ in range(rounds):
        for k, (comp, args, _, _) in progs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(comp(*args))
            walls[k].append(time.perf_counter() - t0)
    n = batch * steps
    rec = dict(uncertainties=unc, batch=batch, steps=steps, rounds=rounds,
               ratios=[b / a for a, b in zip(walls["after"], walls["before"])])
    for k, (_, _, compile_s, ok) in progs.items():
        w = np.asarray(walls[k])
        rec[k] = dict(best=n / w.min(), median=n / float(np.median(w)), compile_s=compile_s, n_ok=ok)
    return rec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", required=True, help="git revision to compare this checkout with")
    ap.add_argument("--uncertainties", default="none,all")
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=700)
    ap.add_argument("--rounds", type=int, default=16)
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    recs = []
    with tempfile.TemporaryDirectory() as tmp:
        packages = dict(after="omnijax", before=extract(a.before, Path(tmp)))
        for unc in a.uncertainties.split(","):
            r = pair(packages, unc, a.batch, a.steps, a.rounds)
            recs.append(dict(r, before_rev=a.before))
            print(f"{unc}: after best {r['after']['best']:.3e} (median {r['after']['median']:.3e}), before best "
                  f"{r['before']['best']:.3e} (median {r['before']['median']:.3e}) draw-steps/s; compile "
                  f"{r['after']['compile_s']:.1f} / {r['before']['compile_s']:.1f} s; ok {r['after']['n_ok']} / "
                  f"{r['before']['n_ok']}; ratio per round (median {np.median(r['ratios']):.3f}): "
                  + " ".join(f"{x:.3f}" for x in r["ratios"]), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(recs, indent=1))


if __name__ == "__main__":
    main()
