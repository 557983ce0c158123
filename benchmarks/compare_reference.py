"""omnijax against the plain NumPy reference (``numpy_reference.py``): same trajectory, and speed.

    python benchmarks/compare_reference.py [--duration 2] [--tol 1e-9] [--core-json FILE] [--json FILE]

1. Agreement, float64: one omnijax draw with no uncertainties (``record=True``, x64 on,
   ``setup.make_inputs(dtype=float64)``) against ``numpy_reference.simulate``, same workload: Hedral,
   SMC (lambda, k, sigma of ``omnijax.control.smc.DEFAULT_GAINS``, asserted equal to the
   reference's), maneuver 3, RK4 dt = control dt = 1 ms, start at the reference pose at t = 0 at
   rest. omnijax's series gives x at the START of control step k (t = k dt) and the command
   computed from it, so ``x_omni[k]`` is compared with ``x_ref[k]`` for k < N and
   ``u_cmd[k]`` with ``u_ref[k]``. The omnijax actuators start at the hover command and, with
   no uncertainties, pass the command through (tau = 0, gain 1), clamped to omega in
   [0, 1500] rad/s and |beta| <= 90 deg (the reference clamps omega only; the check reports
   whether any beta came near the clamp). A float32 omnijax run is compared too (information).
2. Speed: the NumPy reference on one core (``taskset -c 0``, BLAS threads 1, best of
   ``--numpy-repeats`` runs of ``--duration`` s) against omnijax at batch 4096 divided by its
   number of devices (cores), taken from ``--core-json`` (records of ``core.py``) or measured
   by running ``core.py --batches 4096 --uncertainties none``.
"""
from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")

import argparse  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from omnijax import perturbations, rollout as R, setup  # noqa: E402
from omnijax.control import smc  # noqa: E402

STATE = ("X", "Y", "Z", "phi", "theta", "psi", "Xd", "Yd", "Zd", "phid", "thetad", "psid")


sys.path.insert(0, str(HERE))
import numpy_reference as ref  # noqa: E402


def check_settings() -> None:
    """The reference's constants are the omnijax defaults (gains, parameters, clamp)."""
    from omnijax.params import PAPER

    g = smc.DEFAULT_GAINS
    for name, mine in (("lam", ref.LAMBDA), ("k", ref.K_GAIN), ("sigma", ref.SIGMA)):
        if not np.allclose(np.broadcast_to(g[name], (6,)), mine):
            raise AssertionError(f"SMC gain {name}: omnijax {g[name]} != reference {mine}")
    for name, mine in (("g", ref.G_ACC), ("m", ref.MASS), ("l", ref.L_ARM), ("e", ref.ECC), ("J", ref.J_DIAG),
                       ("k_f", ref.K_F), ("k_m", ref.K_M)):
        if not np.allclose(PAPER[name], mine):
            raise AssertionError(f"parameter {name}: omnijax {PAPER[name]} != reference {mine}")


def omnijax_series(duration: float, dtype=jnp.float64):
    """(t, x, u_cmd, u_applied) of one omnijax draw with no uncertainties."""
    sim = setup.make_sim("hedral", "smc", duration=duration, dt=1e-3, control_dt=1e-3, eval_start=0.0,
                     max_delay=0, record=True, initial="rest")  # the reference starts at rest
    cell = setup.make_inputs(sim, "m3", perturbations_spec=[], dtype=dtype)
    fn = jax.jit(lambda k, key: R.rollout(sim, cell, k, key))
    metrics, _, (t, x, xref, u_cmd, u_app) = fn(jnp.asarray(1.0, dtype), perturbations.draw_key(0, 0))
    return dict(t=np.asarray(t), x=np.asarray(x), u=np.asarray(u_cmd), u_applied=np.asarray(u_app),
                status=int(metrics["status"]))


def agreement(duration: float, tol: float) -> dict:
    check_settings()
    o = omnijax_series(duration, jnp.float64)
    r = ref.simulate(duration, dtype=np.float64)
    n = len(o["t"])
    dx = np.abs(o["x"] - r["x"][:n])
    du = np.abs(o["u"] - r["u"][:n])
    dt_ = np.abs(o["t"] - r["t"][:n]).max()
    o32 = omnijax_series(duration, jnp.float32)
    dx32 = np.abs(o32["x"].astype(np.float64) - r["x"][:n])
    per = dx.max(axis=0)
    worst_k = int(dx.max(axis=1).argmax())
    out = dict(duration_s=duration, steps=n, tol=tol, max_abs_dx=float(dx.max()),
               max_abs_dx_per_state={s: float(v) for s, v in zip(STATE, per)},
               worst_step=worst_k, max_abs_du_omega=float(du[:, :4].max()), max_abs_du_beta=float(du[:, 4:].max()),
               max_rel_du_omega=float((du[:, :4] / np.abs(r["u"][:n, :4])).max()),
               max_abs_dt=float(dt_), max_abs_beta_deg=float(np.degrees(np.abs(r["u"][:, 4:]).max())),
               applied_equals_command=bool(np.array_equal(o["u"], o["u_applied"])),
               omnijax_status=o["status"], float32_max_abs_dx=float(dx32.max()),
               float32_max_abs_dx_pos=float(dx32[:, :3].max()),
               float32_max_abs_dx_att_deg=float(np.degrees(dx32[:, 3:6].max())))
    out["ok"] = bool(out["max_abs_dx"] <= tol and o["status"] == 0)
    return out


def time_numpy(duration: float, repeats: int) -> list:
    """steps/s of numpy_reference.py in a one-core subprocess, each run a fresh process."""
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    prefix = ["taskset", "-c", "0"] if shutil.which("taskset") else []
    rates = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            out = Path(tmp) / f"np{i}.json"
            subprocess.run(prefix + [sys.executable, str(HERE / "numpy_reference.py"), "--duration", str(duration),
                                     "--json", str(out)], check=True, env=env, capture_output=True)
            rates.append(json.loads(out.read_text())["steps_per_s"])
    return rates


def omnijax_4096(core_json: str | None) -> dict:
    if core_json is None or not Path(core_json).exists():
        tmp = tempfile.NamedTemporaryFile(suffix=".json", delete=False).name
        subprocess.run([sys.executable, str(HERE / "core.py"), "--batches", "4096", "--uncertainties", "none",
                        "--no-cost", "--json", tmp], check=True)
        core_json = tmp
    recs = json.loads(Path(core_json).read_text())
    (r,) = [r for r in recs if r.get("batch") == 4096 and r.get("uncertainties") == "none"]
    return r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=2.0, help="simulated seconds (agreement and NumPy timing)")
    ap.add_argument("--tol", type=float, default=1e-12,
                    help="max |x_omnijax - x_numpy| allowed, float64 (round-off level)")
    ap.add_argument("--numpy-repeats", type=int, default=3)
    ap.add_argument("--core-json", help="core.py records with batch 4096 / none (else measured)")
    ap.add_argument("--no-timing", action="store_true", help="agreement only")
    ap.add_argument("--json", help="write the record to this file")
    a = ap.parse_args(argv)
    rec = dict(impl="compare_reference", agreement=agreement(a.duration, a.tol))
    ag = rec["agreement"]
    print(f"agreement over {ag['steps']} steps ({a.duration} s), float64: max|dx| = {ag['max_abs_dx']:.3g} "
          f"(tol {a.tol:.1g}) at step {ag['worst_step']}, max|du_omega| = {ag['max_abs_du_omega']:.3g} rad/s, "
          f"max|du_beta| = {ag['max_abs_du_beta']:.3g} rad -> {'OK' if ag['ok'] else 'MISMATCH'}")
    print("  per state: " + ", ".join(f"{k} {v:.2g}" for k, v in ag["max_abs_dx_per_state"].items()))
    print(f"  omnijax float32 vs reference float64: max|dx| = {ag['float32_max_abs_dx']:.3g} "
          f"(position {ag['float32_max_abs_dx_pos']:.3g} m, attitude {ag['float32_max_abs_dx_att_deg']:.3g} deg)")
    if not a.no_timing:
        rates = time_numpy(a.duration, a.numpy_repeats)
        o = omnijax_4096(a.core_json)
        best = o.get("draw_steps_per_s_best", o["draw_steps_per_s"])
        per_core = best / o["n_devices"]
        rec.update(numpy_steps_per_s=max(rates), numpy_runs=rates, numpy_dtype="float64", numpy_cores=1,
                   omnijax_4096_draw_steps_per_s=best, omnijax_devices=o["n_devices"],
                   omnijax_per_core=per_core, ratio_per_core=per_core / max(rates))
        print(f"NumPy reference, 1 core: {max(rates):.4g} steps/s (best of {rates}); omnijax @4096: {best:.4g} "
              f"on {o['n_devices']} cores = {per_core:.4g} per core -> {rec['ratio_per_core']:.0f} x per core")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(rec, indent=1))
    return 0 if ag["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
