"""The GPU benchmark in one run: draw-steps/s per batch, compile time and peak device memory on the
GPU, the ``paper_uif`` sweep on the GPU, and the same on that node's CPU for the ratio.

    python3 benchmarks/gpu.py OUTDIR [--smoke] [--budget-s 450] [--stages A,B] [--cache DIR]
                                                                  (benchmarks/gpu.sh sets it up)

Stages, each a subprocess with its share of ``--budget-s`` as its time limit (what it wrote before
it was stopped is kept; a stopped sweep reports the parts it finished):

1. ``probe``: the backend and device jax sees; without ``--smoke`` it must be a GPU.
2. ``device_core``: ``core.py`` on the GPU, one process per batch (so that the allocator's peak
   is that batch's), float32, no uncertainty and every kind on: draw-steps/s (median and best),
   compile time, XLA's buffer plan and the device's peak bytes in use. 2^20 first (the goal's
   batch), then 2^12, 2^16, 2^14, 2^18 (each batch is two compilations: what the budget leaves).
3. ``device_sweep``: ``omnijax sweep sweeps/paper_uif.yaml`` on the GPU, timed.
4. ``cpu_core`` and ``cpu_sweep``: the same on the node's CPU (``JAX_PLATFORMS=cpu``, every core):
   core.py at 16384 draws (1024 per device on 16 cores, CPU's measured best per device).

OUTDIR gets one JSON per stage, a log per stage, and ``gpu.json``: the stages, the figures and
the goals (issue 37: >= 1e9 draw-steps/s with no uncertainty and >= 5e8 with every kind on at
2^20 draws, float32, RK4 at 1 kHz; ``paper_uif`` <= 30 s). ``--smoke`` shrinks every stage (batch
8, 5 steps, no uncertainty only, one deterministic cell of the sweep) so that it runs end to end on any CPU in a minute
or two, its "device" the default backend; the device and CPU stages then share jax's persistent
compilation cache (the same programs). ``--cache DIR``: jax's persistent compilation cache there
(default OUTDIR/jax_cache), so that a second run on the same node and jax (``--stages
device_sweep``, say) compiles nothing it compiled before.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SWEEP = ROOT / "sweeps" / "paper_uif.yaml"
GOALS = dict(none=1e9, all=5e8, batch=1 << 20, uif_s=30.0)  # issue 37
SHARES = dict(probe=0.05, device_core=0.40, device_sweep=0.20, cpu_core=0.15, cpu_sweep=0.20)  # of --budget-s
STAGES = ("device_core", "device_sweep", "cpu_core", "cpu_sweep")  # in this order
FULL = dict(device_batches=(1 << 20, 1 << 12, 1 << 16, 1 << 14, 1 << 18), cpu_batches=(1 << 14,), duration=0.5,
            min_time=1.0, repeats=3, uncertainties="none,all", sweep_sets=())
SMOKE = dict(device_batches=(8,), cpu_batches=(8,), duration=0.005, min_time=0.0, repeats=1, uncertainties="none",
             sweep_sets=("grid.config=[hedral]", "grid.perturbations=[[mass]]", "draws=2", "chunk=2",
                         "sim.duration=0.05", "sim.eval_start=0.01", "bisect.scan_points=2", "bisect.iterations=1",
                         "bisect.criterion_draws=0", "bisect.holdout=false"))
PROBE = ("import json, jax; d = jax.devices()[0]; print(json.dumps(dict(backend=jax.default_backend(), "
         "device_kind=d.device_kind, devices=[str(x) for x in jax.devices()], jax_version=jax.__version__)))")
CLI = "import sys; from omnijax.cli import main; sys.exit(main(sys.argv[1:]))"


def run(name: str, cmd: list, env: dict, timeout: float, out: Path) -> dict:
    """Run one stage's command (its own process group, killed whole at ``timeout`` s); its output
    goes to OUTDIR/name.log. Returns {stage, rc, timed_out, wall_s, timeout_s, stdout}."""
    t0 = time.monotonic()
    with open(out / f"{name}.log", "ab") as log:
        log.write(f"$ {' '.join(map(str, cmd))}\n".encode())
        log.flush()
        p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=log, start_new_session=True, cwd=ROOT)
        try:
            stdout, _ = p.communicate(timeout=max(1.0, timeout))
            rc, timed_out = p.returncode, False
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            stdout, _ = p.communicate()
            rc, timed_out = None, True
        log.write(stdout)
    return dict(stage=name, rc=rc, timed_out=timed_out, wall_s=round(time.monotonic() - t0, 3),
                timeout_s=round(timeout, 1), stdout=stdout.decode(errors="replace"))


def environment(cpu: bool, cache: Path) -> dict:
    """The stages' environment: omnijax from the working tree, jax's persistent compilation cache in
    ``cache``; ``cpu``: jax on the CPU only."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env["PYTHONUNBUFFERED"] = "1"
    if cpu:
        env["JAX_PLATFORMS"] = "cpu"
    env["JAX_COMPILATION_CACHE_DIR"] = str(cache)
    return env


def core_stage(name: str, batches, cfg: dict, env: dict, budget: float, out: Path) -> tuple[dict, list]:
    """core.py at each batch in its own process, within ``budget`` s together: (stage, records)."""
    t0, recs, runs = time.monotonic(), [], []
    for b in batches:
        left = budget - (time.monotonic() - t0)
        if left < 5:
            runs.append(dict(batch=b, skipped="no time left in the stage's budget"))
            continue
        path = out / f"{name}_{b}.json"
        cmd = [sys.executable, str(HERE / "core.py"), "--batches", str(b), "--uncertainties", cfg["uncertainties"],
               "--duration", str(cfg["duration"]), "--min-time", str(cfg["min_time"]), "--repeats",
               str(cfg["repeats"]), "--no-cost", "--json", str(path)]
        r = run(name, cmd, env, left, out)
        got = json.loads(path.read_text()) if path.exists() else []
        recs += got
        runs.append({k: r[k] for k in ("rc", "timed_out", "wall_s", "timeout_s")} | dict(batch=b, records=len(got)))
    (out / f"{name}.json").write_text(json.dumps(recs, indent=1))
    ok = all(r.get("rc") == 0 for r in runs)
    return dict(stage=name, ok=ok, wall_s=round(time.monotonic() - t0, 3), runs=runs), recs


def sweep_stage(name: str, cfg: dict, env: dict, budget: float, out: Path) -> dict:
    """``omnijax sweep sweeps/paper_uif.yaml`` into OUTDIR/name, timed; stopped at ``budget``: the
    parts it wrote by then."""
    folder = out / name
    sets = [a for s in cfg["sweep_sets"] for a in ("--set", s)]
    cmd = [sys.executable, "-c", CLI, "sweep", str(SWEEP), "--out", str(folder), "--force", "--quiet", "--json", *sets]
    r = run(name, cmd, env, budget, out)
    rec = {k: r[k] for k in ("stage", "rc", "timed_out", "wall_s", "timeout_s")}
    try:
        info = json.loads(r["stdout"].strip().splitlines()[-1])
        rec.update({k: info.get(k) for k in ("complete", "rows", "cells", "parts_total", "parts_run")},
                   sweep_wall_s=info.get("wall_s"))
    except (ValueError, IndexError):
        rec.update(complete=False, parts_written=len(list((folder / "parts").glob("*.parquet"))))
    (out / f"{name}.json").write_text(json.dumps(rec, indent=1))
    return rec


def best(recs: list) -> dict:
    """{uncertainties: {batch: record}} of core.py's records."""
    out: dict = {}
    for r in recs:
        if "draw_steps_per_s_best" in r:
            out.setdefault(r["uncertainties"], {})[r["batch"]] = {k: r.get(k) for k in (
                "draw_steps_per_s", "draw_steps_per_s_best", "compile_s", "buffer_bytes", "temp_bytes",
                "device_peak_bytes", "device_bytes_limit", "n_ok", "n_steps", "device_kind", "n_devices")}
    return out


def goals(device: dict, cpu: dict, sweeps: dict, smoke: bool) -> list:
    """Lines: the goals at 2^20 draws and for the sweep, and the GPU / CPU ratios."""
    lines = []
    for unc in ("none", "all"):
        rec = device.get(unc, {}).get(GOALS["batch"])
        if rec:
            v = rec["draw_steps_per_s_best"]
            verdict = "PASS" if v >= GOALS[unc] else "FAIL"
            lines.append(f"draw-steps/s @2^20, {unc}: {v:.4g} (goal {GOALS[unc]:.0e}): {verdict}")
        elif not smoke:
            lines.append(f"draw-steps/s @2^20, {unc}: not measured")
        top_d = max((r["draw_steps_per_s_best"] for r in device.get(unc, {}).values()), default=None)
        top_c = max((r["draw_steps_per_s_best"] for r in cpu.get(unc, {}).values()), default=None)
        if top_d and top_c:
            lines.append(f"device / CPU, best draw-steps/s, {unc}: {top_d / top_c:.3g} x")
    d, c = sweeps.get("device_sweep"), sweeps.get("cpu_sweep") or {}
    if d is None:
        return lines
    if d.get("complete"):
        lines.append(f"paper_uif on the device: {d['wall_s']:.1f} s (goal <= {GOALS['uif_s']:.0f} s): "
                     f"{'PASS' if d['wall_s'] <= GOALS['uif_s'] else 'FAIL'}")
    else:
        lines.append(f"paper_uif on the device: not finished in {d.get('timeout_s')} s "
                     f"(goal <= {GOALS['uif_s']:.0f} s)")
    if d.get("complete") and c.get("complete"):
        lines.append(f"paper_uif CPU / device wall: {c['wall_s'] / d['wall_s']:.3g} x")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="folder for the JSON and the logs (created)")
    ap.add_argument("--smoke", action="store_true", help="tiny stages on the default backend (a CPU will do)")
    ap.add_argument("--budget-s", type=float, default=450.0, help="seconds for all stages together (default 450)")
    ap.add_argument("--stages", default=",".join(STAGES), help=f"comma-separated subset of {','.join(STAGES)}")
    ap.add_argument("--cache", help="jax's persistent compilation cache (default OUTDIR/jax_cache)")
    a = ap.parse_args(argv)
    if not a.budget_s > 0:
        ap.error(f"--budget-s must be positive, got {a.budget_s}")
    stages = [s for s in a.stages.split(",") if s]
    unknown = [s for s in stages if s not in STAGES]
    if unknown or not stages:
        ap.error(f"--stages {a.stages!r}: expected a comma-separated subset of {','.join(STAGES)}")
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    cfg = SMOKE if a.smoke else FULL
    share = sum(SHARES[s] for s in stages)  # the budget goes to the stages that run
    budget = {k: SHARES[k] / share * (1 - SHARES["probe"]) * a.budget_s for k in stages}
    budget["probe"] = SHARES["probe"] * a.budget_s
    cache = Path(a.cache).resolve() if a.cache else out / "jax_cache"
    dev_env, cpu_env = environment(False, cache), environment(True, cache)
    summary = dict(smoke=a.smoke, budget_s=a.budget_s, sweep=str(SWEEP.relative_to(ROOT)), goals=GOALS, stages=[])

    def dump():
        (out / "gpu.json").write_text(json.dumps(summary, indent=1))

    probe = run("probe", [sys.executable, "-c", PROBE], dev_env, budget["probe"], out)
    try:
        summary["device"] = json.loads(probe["stdout"].strip().splitlines()[-1])
    except (ValueError, IndexError):
        summary["error"] = f"jax did not start (see {out / 'probe.log'})"
        dump()
        print(summary["error"], file=sys.stderr)
        return 1
    if summary["device"]["backend"] != "gpu" and not a.smoke:
        dev = summary["device"]
        summary["error"] = (f"no GPU: jax's backend is {dev['backend']!r} ({dev['devices']}); install jax with "
                            "CUDA (pip install 'jax[cuda12]' or 'jax[cuda13]') and check CUDA_VISIBLE_DEVICES, "
                            "or pass --smoke to try the script on a CPU")
        dump()
        print(summary["error"], file=sys.stderr)
        return 1
    print(f"# device: {summary['device']['device_kind']} ({summary['device']['backend']}), jax "
          f"{summary['device']['jax_version']}", flush=True)
    recs, sweeps = {"device_core": [], "cpu_core": []}, {}
    for name in (s for s in STAGES if s in stages):
        env = cpu_env if name.startswith("cpu") else dev_env
        if name.endswith("core"):
            st, recs[name] = core_stage(name, cfg[f"{name.split('_')[0]}_batches"], cfg, env, budget[name], out)
        else:
            st = sweeps[name] = sweep_stage(name, cfg, env, budget[name], out)
        summary["stages"].append(st)
        dump()
    summary["device_core"], summary["cpu_core"] = best(recs["device_core"]), best(recs["cpu_core"])
    summary["lines"] = goals(summary["device_core"], summary["cpu_core"], sweeps, a.smoke)
    dump()
    print("\n".join(summary["lines"]))
    failed = [s["stage"] for s in summary["stages"] if not (s.get("ok") or s.get("rc") == 0)]
    if failed:
        print(f"stages that failed or ran out of time: {', '.join(failed)} (logs in {out})", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
