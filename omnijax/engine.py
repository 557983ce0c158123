"""From a sweep cell (a JSON-able dict) to rows: the boundary between sweeps and the core.

A cell dict has the keys
  config, controller, maneuver (name or dict), params (overrides), gains (overrides),
  perturbations (list), limits {omega_max, angle_max_deg}, sim {duration, dt, control_dt,
  eval_start, disturbance_rate_hz, dtype}, criteria {settle_pos, settle_att_deg, diverge_pos,
  diverge_att_deg}, mode ('simulate' | 'bisect'), kappa (simulate), bisect {kappa_lo,
  kappa_hi, iterations}, pass {...} (see ``bisect.PassCriterion``), seed, labels {column: value}.
``run_chunk(cell, draws)`` returns one row per draw: the labels, draw, seed, every sampled
perturbation value, every metric and the status.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pandas as pd

from . import metrics, perturbations, rollout, runner

SIM_DEFAULTS = dict(duration=20.0, dt=1e-3, control_dt=1e-3, eval_start=5.0, disturbance_rate_hz=100.0,
                    dtype="float32")
LIMIT_DEFAULTS = dict(omega_max=1500.0, angle_max_deg=90.0)


def build(cell: dict):
    """(Sim, CellInputs) of a cell; raises ValueError with what is wrong."""
    sim_opts = {**SIM_DEFAULTS, **(cell.get("sim") or {})}
    dtype = {"float32": jnp.float32, "float64": jnp.float64}.get(sim_opts.pop("dtype"))
    if dtype is None:
        raise ValueError("sim.dtype must be 'float32' or 'float64'")
    if dtype == jnp.float64:
        import jax

        jax.config.update("jax_enable_x64", True)
    specs = perturbations.normalize(cell.get("perturbations") or [], "perturbations",
                                    (cell.get("params") or {}).get("e", 0.05))
    sim = rollout.make_sim(cell["config"], cell["controller"], max_delay=perturbations.max_delay_steps(
        specs, sim_opts["dt"]), **sim_opts)
    lim = {**LIMIT_DEFAULTS, **(cell.get("limits") or {})}
    inputs = runner.make_cell(sim, cell.get("maneuver", "m3"), cell.get("params"), cell.get("gains"), specs,
                              lim["omega_max"], lim["angle_max_deg"], cell.get("criteria"), dtype)
    return sim, inputs


def rows(cell: dict, result: dict) -> pd.DataFrame:
    """A DataFrame of one row per draw: labels, seed, results, status name."""
    df = pd.DataFrame({k: np.asarray(v) for k, v in result.items()})
    df.insert(1, "seed", int(cell.get("seed", 0)))
    for i, (k, v) in enumerate((cell.get("labels") or {}).items()):
        df.insert(i, k, v)
    df["status_name"] = df["status"].map(metrics.STATUS_NAMES)
    return df


def run_chunk(cell: dict, draws, devices=None, chunk: int | None = None) -> pd.DataFrame:
    """Rows of ``draws`` (global draw indices) of one cell."""
    from . import bisect

    sim, inputs = build(cell)
    draws = np.asarray(draws)
    chunk = len(draws) if chunk is None else chunk
    seed = int(cell.get("seed", 0))
    # Without random perturbations every draw is the same run: run one, repeat its row.
    same = perturbations.is_deterministic(cell.get("perturbations") or [])
    todo = draws[:1] if same else draws
    if cell.get("mode", "simulate") == "bisect":
        res = bisect.search(sim, inputs, seed, todo, bisect.PassCriterion.from_dict(cell.get("pass")),
                            **(cell.get("bisect") or {}), chunk=chunk, devices=devices)
    else:
        res = runner.run_draws(sim, inputs, seed, todo, kappa=float(cell.get("kappa", 1.0)), chunk=chunk,
                               devices=devices)
    if same:
        res = {k: np.repeat(np.asarray(v)[:1], len(draws), axis=0) for k, v in res.items()}
        res["draw"] = draws
    return rows(cell, res)
