"""One configuration x controller x maneuver, with its time series (``omnijax simulate``)."""
from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from . import metrics, perturbations, rollout, runner


class Result(NamedTuple):
    t: np.ndarray  # (N,) s, start of each control step
    x: np.ndarray  # (N, 12) state at t
    x_ref: np.ndarray  # (N, 6) reference pose at t
    u: np.ndarray  # (N, nu) command computed at t
    u_applied: np.ndarray  # (N, nu) actuator output at the end of the step
    metrics: dict
    sampled: dict
    input_names: tuple


def simulate(config="hedral", controller="smc", maneuver="m3", duration=20.0, dt=1e-3, control_dt=None,
             eval_start=5.0, params=None, gains=None, perturbations_spec=None, robust=True, kappa=1.0, seed=0,
             draw=0, omega_max=1500.0, angle_max_deg=90.0, dtype=jnp.float32) -> Result:
    """Run one draw and return its time series and metrics."""
    specs = perturbations.normalize(perturbations_spec or [])
    sim = rollout.make_sim(config, controller, duration, dt, control_dt, min(eval_start, duration / 2),
                           max_delay=perturbations.max_delay_steps(specs, dt), record=True)
    cell = runner.make_cell(sim, maneuver, params, gains, specs, omega_max, angle_max_deg, dtype=dtype)
    if not robust and sim.controller == "smc":
        cell = cell._replace(gains=cell.gains._replace(k=jnp.zeros_like(cell.gains.k)))
    fn = jax.jit(rollout.rollout, static_argnums=0)
    out, sampled, (t, x, xr, u, ua) = fn(sim, cell, jnp.asarray(kappa, dtype), perturbations.draw_key(seed, draw))
    conv = lambda d: {k: np.asarray(v).item() for k, v in d.items()}  # noqa: E731
    return Result(np.asarray(t), np.asarray(x), np.asarray(xr), np.asarray(u), np.asarray(ua), conv(out),
                  conv(sampled), sim.cfg.input_names)


def to_frame(res: Result) -> pd.DataFrame:
    names = ["X", "Y", "Z", "phi", "theta", "psi"]
    cols = {"t": res.t}
    cols.update({n: res.x[:, i] for i, n in enumerate(names)})
    cols.update({f"{n}_dot": res.x[:, 6 + i] for i, n in enumerate(names)})
    cols.update({f"{n}_ref": res.x_ref[:, i] for i, n in enumerate(names)})
    cols.update({n: res.u[:, i] for i, n in enumerate(res.input_names)})
    cols.update({f"{n}_applied": res.u_applied[:, i] for i, n in enumerate(res.input_names)})
    return pd.DataFrame(cols)


def figures(res: Result, out: Path, title: str) -> list:
    """PNG figures in the manner of the paper's: tracking (position, orientation) and inputs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, axes = plt.subplots(2, 3, figsize=(12, 6), sharex=True)
    names = ["X (m)", "Y (m)", "Z (m)", "phi (deg)", "theta (deg)", "psi (deg)"]
    for i, ax in enumerate(axes.flat):
        s = 1.0 if i < 3 else 180 / math.pi
        ax.plot(res.t, res.x_ref[:, i] * s, "k--", lw=1, label="desired")
        ax.plot(res.t, res.x[:, i] * s, lw=1.2, label="actual")
        ax.set_ylabel(names[i])
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{title}: position and orientation tracking")
    fig.tight_layout()
    paths.append(out / "tracking.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    groups = [("omega", "rad/s", 1.0), ("beta", "deg", 180 / math.pi), ("gamma", "deg", 180 / math.pi)]
    groups = [g for g in groups if any(n.startswith(g[0]) for n in res.input_names)]
    fig, axes = plt.subplots(len(groups), 1, figsize=(10, 2.6 * len(groups)), sharex=True)
    for ax, (g, unit, s) in zip(np.atleast_1d(axes), groups):
        for i, n in enumerate(res.input_names):
            if n.startswith(g):
                ax.plot(res.t, res.u_applied[:, i] * s, lw=1, label=n)
        ax.set_ylabel(f"{g} ({unit})")
        ax.legend(fontsize=7, ncol=4)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[-1].set_xlabel("t (s)")
    fig.suptitle(f"{title}: control inputs")
    fig.tight_layout()
    paths.append(out / "inputs.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def summary(m: dict) -> str:
    return "\n".join([
        f"status          {metrics.STATUS_NAMES[int(m['status'])]}",
        f"RMS position    {m['rms_pos'] * 1e3:.4f} mm   (max {m['max_pos'] * 1e3:.4f} mm)",
        f"RMS attitude    {m['rms_att_deg']:.5f} deg  (max {m['max_att_deg']:.5f} deg)",
        f"settling time   {m['settling_time']:.3f} s",
        f"PCF             {m['pcf']:.1f} rad^2/s^2",
        f"NPCF            {m['npcf']:.5f}",
        f"chattering      omega {m['chatter_omega']:.3f} rad/s^2, beta {m['chatter_beta']:.4f} deg/s",
        f"saturation      omega {m['sat_omega_frac']:.3%}, angle {m['sat_angle_frac']:.3%}",
    ])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="omnijax simulate", description=__doc__)
    ap.add_argument("--config", default="hedral")
    ap.add_argument("--controller", default="smc")
    ap.add_argument("--maneuver", default="m3")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--dt", type=float, default=1e-3, help="plant (RK4) step, s")
    ap.add_argument("--control-dt", type=float, default=None, help="control period, s (multiple of dt)")
    ap.add_argument("--eval-start", type=float, default=5.0)
    ap.add_argument("--perturbation", action="append", default=[], help="perturbation kind (repeatable)")
    ap.add_argument("--kappa", type=float, default=1.0, help="SMC robust-gain scale")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--float64", action="store_true")
    ap.add_argument("--out", default=None, help="output folder (default results/simulate/CONFIG-CONTROLLER-MANEUVER)")
    a = ap.parse_args(argv)
    if a.float64:
        jax.config.update("jax_enable_x64", True)
    res = simulate(a.config, a.controller, a.maneuver, a.duration, a.dt, a.control_dt, a.eval_start,
                   perturbations_spec=a.perturbation, kappa=a.kappa, seed=a.seed,
                   dtype=jnp.float64 if a.float64 else jnp.float32)
    out = Path(a.out or f"results/simulate/{a.config}-{a.controller}-{a.maneuver}").resolve()
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / ".timeseries.parquet.tmp"
    to_frame(res).to_parquet(tmp)
    tmp.replace(out / "timeseries.parquet")
    paths = figures(res, out, f"{a.config}, {a.controller}, {a.maneuver}")
    print(f"{a.config} / {a.controller} / {a.maneuver}, {a.duration:g} s")
    print(summary(res.metrics))
    print(f"wrote {out / 'timeseries.parquet'}, " + ", ".join(str(p) for p in paths))
    return 0
