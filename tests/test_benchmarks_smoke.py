"""Smoke tests of benchmarks/: the NumPy reference closed loop and the crazyflow peer bench."""
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from paper_matrices import paper_Gb

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
CF_PYTHON = BENCH / ".venv-crazyflow" / "bin" / "python"


sys.path.insert(0, str(BENCH))
import numpy_reference as ref  # noqa: E402


def test_reference_gb_matches_paper_hedral_matrix():
    printed = paper_Gb("hedral", ref.K_F, ref.K_M, ref.L_ARM, ref.ECC)
    np.testing.assert_allclose(ref.hedral_gb(), printed, rtol=0, atol=1e-15)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_reference_tracks_maneuver3(dtype):
    out = ref.simulate(0.05, dtype=dtype)
    x, u = out["x"], out["u"]
    assert x.shape == (51, 12) and u.shape == (50, 8) and x.dtype == dtype
    assert np.isfinite(x).all() and np.isfinite(u).all()
    pos_ref = np.stack([ref.maneuver3(t)[0][:3] for t in out["t"].astype(float)])
    # starts at rest while the reference moves at 0.4 m/s: error stays below 0.4 m/s * 0.05 s
    assert np.abs(x[:, :3] - pos_ref).max() < 0.02
    assert ((u[:, :4] >= 0) & (u[:, :4] <= ref.OMEGA_MAX)).all()
    # about hover speed, a little more to catch up with the moving reference
    assert 1.0 < u[:, :4].mean() / np.sqrt(9.81 / (4 * ref.K_F)) < 1.25


@pytest.mark.skipif(not CF_PYTHON.exists(),
                    reason="crazyflow peer benchmark is opt-in: bash benchmarks/setup_crazyflow.sh builds its venv")
def test_crazyflow_bench_tiny(tmp_path):
    out = tmp_path / "cf.json"
    subprocess.run([str(CF_PYTHON), str(BENCH / "crazyflow_bench.py"), "--batches", "2",
                    "--steps", "10", "--min-time", "0", "--json", str(out)],
                   check=True, cwd=tmp_path, timeout=600, capture_output=True)
    (rec,) = json.loads(out.read_text())
    assert rec["batch"] == 2 and rec["finite"] and rec["steps_per_s"] > 0
    assert {"compile_s", "devices", "note", "crazyflow_version"} <= rec.keys()


def _load(name):
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_core_bench_tiny(tmp_path):
    """core.py end to end at batch 8, a few steps: timing records, cost analysis, peak. (Batch 8 and
    5 steps are the GPU script's smoke workload: its core stages load this program from the suite's cache.)"""
    out = tmp_path / "core.json"
    subprocess.run([sys.executable, str(BENCH / "core.py"), "--batches", "8", "--uncertainties", "none,all",
                    "--duration", "0.005", "--min-time", "0", "--repeats", "1", "--cost-batch", "2",
                    "--peak-n", "128", "--json", str(out)], check=True, cwd=tmp_path, timeout=600,
                   capture_output=True)
    recs = json.loads(out.read_text())
    runs = [r for r in recs if "draw_steps_per_s" in r]
    assert [(r["batch"], r["uncertainties"]) for r in runs] == [(8, "none"), (8, "all")]
    for r in runs:
        assert r["n_steps"] == 5 and r["draw_steps_per_s"] > 0 and r["compile_s"] > 0
        assert isinstance(r["compile_from_cache"], bool)  # the suite gives jax a cache folder: a load is said so
        assert r["devices"] and r["n_devices"] in (1, 2) and r["n_ok"] == 8
    costs = [r for r in recs if "flops_per_draw_step" in r]
    assert [r["uncertainties"] for r in costs] == ["none", "all"]
    for c in costs:
        # one step: 4 RK4 stages with trig, the SMC, the inverse map: hundreds of flops at least
        assert 500 < c["flops_per_draw_step"] < 1e5 and 10 < c["transcendentals_per_draw_step"] < 1e4
        assert c["matmul_peak_flops"] > 0


def test_compaction_bench_tiny(tmp_path):
    """lab/compaction.py end to end: one chunk of 256 rows (128 per device: compacted), a short flight."""
    out = tmp_path / "compaction.json"
    subprocess.run([sys.executable, str(BENCH / "lab" / "compaction.py"), "--config", "hedral", "--rows", "256",
                    "--real", "256,4", "--duration", "0.6", "--repeats", "1", "--json", str(out)], check=True,
                   cwd=tmp_path, timeout=600, capture_output=True)
    recs = json.loads(out.read_text())
    assert [(r["rows"], r["real"]) for r in recs] == [(256, 256), (256, 4)]
    assert all(r["wall_s"] > 0 and r["first_call_s"] > 0 for r in recs)


def test_core_targets_lines():
    core = _load("core")
    assert core.rate_prior(1) < core.rate_prior(4096)
    lines = core.targets(None)
    assert lines == []


def test_core_targets_from_records(tmp_path):
    core = _load("core")
    base = dict(batch=4096, compile_s=5.0, n_devices=2)
    (tmp_path / "c.json").write_text(json.dumps([
        dict(base, uncertainties="none", draw_steps_per_s=6e6, draw_steps_per_s_best=6.1e6),
        dict(base, uncertainties="all", draw_steps_per_s=1e6, draw_steps_per_s_best=1.2e6)]))
    (tmp_path / "cf.json").write_text(json.dumps([dict(batch=4096, steps_per_s=1.5e6)]))
    (tmp_path / "r.json").write_text(json.dumps(dict(numpy_steps_per_s=1e4, agreement=dict(
        max_abs_dx=1e-15, steps=10, tol=1e-12, ok=True))))
    text = "\n".join(core.targets(tmp_path / "c.json", tmp_path / "cf.json", tmp_path / "r.json"))
    assert "@4096, none (best)" in text and "PASS" in text and "FAIL" in text  # all: 1.2e6 < 5e6
    assert "per core" in text and "agreement" in text
    per_core = [ln for ln in text.splitlines() if ln.startswith("omnijax per core / crazyflow")]
    assert len(per_core) == 2 and "2.033" in per_core[0] and per_core[1].endswith("FAIL")  # 3.05e6 / 1.5e6


def test_compare_reference_tiny(tmp_path):
    """50 steps of omnijax (float64) against the NumPy reference: round-off agreement."""
    out = tmp_path / "ref.json"
    subprocess.run([sys.executable, str(BENCH / "compare_reference.py"), "--duration", "0.05", "--no-timing",
                    "--json", str(out)], check=True, cwd=tmp_path, timeout=600, capture_output=True)
    ag = json.loads(out.read_text())["agreement"]
    assert ag["ok"] and ag["steps"] == 50 and ag["max_abs_dx"] < 1e-12 and ag["omnijax_status"] == 0
    assert ag["applied_equals_command"] and ag["max_abs_dt"] == 0.0


def test_gpu_script_smoke(tmp_path):
    """benchmarks/gpu.sh --smoke end to end on this CPU: every stage runs (core.py at batch 8 on the
    "device", the default backend here, and on the CPU; a one-cell paper_uif sweep on both) and
    gpu.json holds their figures and the ratios. Without --smoke it refuses a machine with no GPU,
    saying so."""
    env = {**os.environ, "PYTHON": sys.executable}
    res = subprocess.run(["bash", str(BENCH / "gpu.sh"), str(tmp_path / "smoke"), "--smoke", "--cache",
                          os.environ["JAX_COMPILATION_CACHE_DIR"]], env=env, timeout=900,
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    s = json.loads((tmp_path / "smoke" / "gpu.json").read_text())
    assert s["smoke"]
    assert [st["stage"] for st in s["stages"]] == ["device_core", "device_sweep", "cpu_core", "cpu_sweep"]
    for side in ("device_core", "cpu_core"):
        rec = s[side]["none"]["8"]
        assert rec["draw_steps_per_s_best"] > 0 and rec["compile_s"] > 0 and rec["n_ok"] == 8 and rec["n_steps"] == 5
        assert rec["buffer_bytes"] > 0
    for st in s["stages"][1::2]:
        assert st["complete"] and st["rows"] == 2 and st["cells"] == 1, st
    assert any("device / CPU" in ln for ln in s["lines"]) and any("paper_uif on the device" in ln for ln in s["lines"])
    import jax

    if jax.default_backend() == "cpu":
        res = subprocess.run(["bash", str(BENCH / "gpu.sh"), str(tmp_path / "full")], env=env, timeout=300,
                             capture_output=True, text=True)
        assert res.returncode == 1 and "no GPU" in res.stderr, res.stderr[-2000:]


def test_run_all_script_parses():
    subprocess.run(["bash", "-n", str(BENCH / "run_all.sh")], check=True)


def test_hlo_profile_counts_what_the_step_runs():
    """hlo_profile.py on core.py's float32 step with every kind on (Hedral, a lag on every channel):
    its total is XLA's flop count of the same step, and each sine-cosine pair is evaluated once
    per angle and use: 3 Euler angles in each of 5 trig evaluations (the controller's inverse
    dynamics, the exchange with the first RK4 stage, three more stages), 4 servo angles in each of
    the 3 actuations (the stage values u_0, u_h, u_1) and at u(0+), cos theta in the failure check.
    One round-to-nearest per evaluation of one lane (``elementary.sincos``: (batch,) arrays; the
    reference's, shared by the batch, has another shape). Before the sines and cosines were packed
    (``elementary.expi``), XLA evaluated each in two fusions: 64."""
    core, prof = _load("core"), _load("hlo_profile")
    batch = 16
    comp = core.compiled_step("all", batch)[0]
    p = prof.profile(comp.as_text(), batch)
    flops = core._cost(comp)["flops"] / batch
    assert abs(p["total"] - flops) < 0.02 * flops, (p["total"], flops)
    mod = prof.Module(comp.as_text())
    rounds = sum(1 for line, op, shape, root in mod.executed()
                 if op == "round-nearest-even" and not root and shape.startswith(f"f32[{batch}]")
                 and prof._where(mod.chain(line), "function") == "elementary.py:sincos")
    assert rounds == 5 * 3 + 3 * 4 + 4 + 1, rounds
    assert p["fusions"] and p["opcodes"]["multiply"] > 1000


def test_trace_profile_attributes_the_measured_time():
    """trace_profile.py on a tiny chunk: every fusion of the trace is found in the compiled module,
    and at least 99 % of the time of the module's operations goes to omnijax functions (the lag's
    among them; 99.99 % measured); self times never exceed the events' durations. What share of
    the total the fusions take is not asserted: it depends on the machine's load (a conditional's
    or the executor's self time includes the time its thread waited for a core; 42-62 % of a
    64-draw chunk's total, shared or idle)."""
    tp = _load("trace_profile")
    events, text, wall = tp.trace("all", 64, 0.02)
    by_function = tp.attribute(events, text, "function")
    assert wall > 0 and by_function["total"] > 0
    t, _ = tp.self_times(events)
    fus = tp.fusions(text)
    missing = [k for k in t if "fusion" in k and not k.startswith("end:") and k not in fus]
    assert not missing, missing[:5]
    named = sum(us for k, us in by_function["time"].items() if ".py:" in k)
    in_module = sum(us for k, us in t.items() if k in fus)
    assert in_module > 0 and named >= 0.99 * in_module, by_function["time"].most_common(5)
    assert any(k.startswith("actuators.py:") for k in by_function["time"])
    by_fusion = tp.attribute(events, text, "fusion")
    assert abs(by_fusion["total"] - by_function["total"]) < 1e-6 * by_function["total"]
    assert min(t.values()) >= -1e-6 * max(t.values())


def test_trace_profile_compile_phases():
    """--by compile: the compilation's trace holds XLA's code generation, and no phase's self time
    exceeds its total or the compilation's wall time."""
    tp = _load("trace_profile")
    total, own, calls, wall = tp.compile_phases("none", 2)
    assert wall > 0 and any("Compile" in k for k in total), total.most_common(5)
    assert all(own[k] <= total[k] + 1e-6 for k in own)
    assert max(total.values()) <= 1.05 * wall * 1e6


@pytest.mark.skipif(not (BENCH.parent / ".git").exists(), reason="pair.py extracts a revision with git archive")
def test_pair_bench_tiny(tmp_path):
    """pair.py end to end: this checkout against HEAD's omnijax/ in one process, 2 draws, 5 steps."""
    out = tmp_path / "pair.json"
    subprocess.run([sys.executable, str(BENCH / "pair.py"), "--before", "HEAD", "--uncertainties", "none",
                    "--batch", "2", "--steps", "5", "--rounds", "2", "--json", str(out)], check=True,
                   cwd=tmp_path, timeout=600, capture_output=True)
    (rec,) = json.loads(out.read_text())
    assert rec["before_rev"] == "HEAD" and len(rec["ratios"]) == 2 and all(r > 0 for r in rec["ratios"])
    for side in ("after", "before"):
        assert rec[side]["best"] >= rec[side]["median"] > 0 and rec[side]["n_ok"] == 2


_SPLITS = """
import os, sys
sys.path.insert(0, sys.argv[2])
import per_core
cores = os.sched_getaffinity(0)
done = per_core.unsplit_client() if sys.argv[1] == "unsplit" else None
import jax, jax.numpy as jnp
def poly(x):  # 40 flops per 8 bytes: a loop fusion XLA's cost model calls compute bound
    y = x
    for k in range(20):
        y = y * x + k
    return y
text = jax.jit(poly).lower(jnp.ones(1 << 16, jnp.float32)).compile().as_text()
print(done, jax.local_device_count(), text.count("outer_dimension_partitions"), os.sched_getaffinity(0) == cores)
"""


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="CPU affinity is Linux's")
def test_unsplit_client_splits_no_fusion_and_gives_the_cores_back():
    """per_core.unsplit_client: one device, no fusion split over threads, where a client made on
    every core splits the same fusion (checked on two cores or more); afterwards the process may
    use all of its cores again."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}

    def run(mode):
        res = subprocess.run([sys.executable, "-c", _SPLITS, mode, str(BENCH)], capture_output=True, text=True,
                             timeout=120, env={**env, "XLA_FLAGS": "--xla_force_host_platform_device_count=1"}
                             if mode == "plain" else env)
        assert res.returncode == 0, res.stderr[-2000:]
        return res.stdout.split()

    assert run("unsplit") == ["True", "1", "0", "True"]
    if len(os.sched_getaffinity(0)) >= 2:
        assert int(run("plain")[2]) >= 1, "the test's fusion is not one XLA splits on this machine"


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="CPU affinity is Linux's")
def test_per_core_bench_tiny():
    """per_core.py end to end on a tiny chunk in two processes: worker 0 compiles, worker 1 loads
    the program from the cache, neither splits a fusion, and together they fly the same draws as
    core.py's batch (the same count stays ok)."""
    pc, core = _load("per_core"), _load("core")
    r = pc.bench(batch=64, unc="all", duration=0.02, min_time=0.2, workers=2)
    assert r["workers"] == 2 and r["splits"] == [0, 0] and r["draw_steps_per_s"] > 0
    assert r["n_ok"] == core.bench(64, "all", duration=0.02, min_time=0.1, repeats=1)["n_ok"]
