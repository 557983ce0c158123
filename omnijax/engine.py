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
                    dtype="float32", initial="reference", allocation="min_norm")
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
    """A DataFrame of one row per draw: labels, seed, results, status name (categorical).

    kappa and the other gain scales are float64 (the cell's own kappa, not its float32 image,
    so ``df.kappa == 0.3`` holds); a fail_time of inf ("did not fail") becomes NaN (null)."""
    df = pd.DataFrame({k: np.asarray(v) for k, v in result.items()})
    df.insert(1, "seed", int(cell.get("seed", 0)))
    for i, (k, v) in enumerate((cell.get("labels") or {}).items()):
        df.insert(i, k, v)
    for col in df.columns:
        if col == "kappa" or col.startswith("kappa_"):
            if pd.api.types.is_float_dtype(df[col]):
                df[col] = df[col].astype(np.float64)
    if "kappa" in df.columns and "kappa" in cell and cell.get("mode", "simulate") == "simulate":
        df["kappa"] = np.float64(cell["kappa"])
    if "fail_time" in df.columns:
        df["fail_time"] = df["fail_time"].where(np.isfinite(df["fail_time"]))
    df["status_name"] = pd.Categorical(df["status"].map(metrics.STATUS_NAMES),
                                       categories=list(metrics.STATUS_NAMES.values()))
    return df


def run_chunk(cell: dict, draws, devices=None, chunk: int | None = None) -> pd.DataFrame:
    """Rows of ``draws`` (global draw indices) of one cell.

    simulate: one run per draw at ``kappa``. bisect: kappa*_n per draw against the baseline (the
    nominal plant at kappa_o, run once here), the certificate and its held-out batch, and the
    criterion-sensitivity searches; ``draws`` must be all the cell's draws (the certificate is a
    statement about them). sensitivity: ``draws`` index rows of the cell's Saltelli design; each row
    is flown at kappa_o with the magnitudes at the design's quantiles and the signs of one fixed draw."""
    from . import bisect

    sim, inputs = build(cell)
    draws = np.asarray(draws)
    chunk = len(draws) if chunk is None else chunk
    batch = min(chunk, 1024)  # bounds memory when a whole cell is one part
    seed = int(cell.get("seed", 0))
    mode = cell.get("mode", "simulate")
    specs = cell.get("perturbations") or []
    # Without random perturbations every draw is the same run: run one, repeat its row.
    same = perturbations.is_deterministic(specs)
    todo = draws[:1] if same else draws
    if same and mode == "bisect":
        batch = 1  # one draw per run: the runner's smallest shape, shared with the baseline

    def repeat(res: dict) -> dict:  # the one row of a deterministic cell, for every draw
        res = {k: np.repeat(np.asarray(v)[:1], len(draws), axis=0) for k, v in res.items()}
        return {**res, "draw": draws}

    if mode == "simulate":
        res = runner.run_draws(sim, inputs, seed, todo, kappa=float(cell.get("kappa", 1.0)), chunk=chunk,
                               devices=devices)
        return rows(cell, repeat(res) if same else res)
    bisect.require_robust_gain(cell["controller"])
    crit = bisect.PassCriterion.from_dict(cell.get("pass"))
    if mode == "sensitivity":
        from . import sensitivity

        return rows(cell, sensitivity.run_rows(cell, sim, inputs, seed, draws, crit, batch, devices))
    if mode != "bisect":
        raise ValueError(f"mode: expected 'simulate', 'bisect' or 'sensitivity', got {mode!r}")
    opts = {**bisect.SEARCH_DEFAULTS, **(cell.get("bisect") or {})}
    kappa_o, reading = float(opts["kappa_o"]), opts["reading"]
    search_opts = {k: opts[k] for k in ("kappa_o", "kappa_hi", "iterations", "scan_points", "reading")}
    base = bisect.baseline(sim, inputs, seed, kappa_o, reading, batch, devices)
    hold = int(draws.max()) + 1 + np.arange(len(draws))  # held-out draws: disjoint from the search's
    m = int(opts["criterion_draws"])
    extra = {} if m == 0 else {name: (crit.scaled(f), m) for name, f in (("half", 0.5), ("double", 2.0))}
    if not specs:  # the nominal cell: UIF = 1 by definition, no search
        res = bisect.nominal(base, len(todo), search_opts, extra)
    else:
        res = bisect.search(sim, inputs, seed, todo, crit, base, **search_opts, extra=extra, chunk=batch,
                            devices=devices)
        scalar = res.get("kappa_scalar_star", res["kappa_star"])
        res.update(bisect.certify(sim, inputs, seed, todo, crit, base, scalar, res["at_lower_bound"], kappa_o,
                                  reading, holdout=bool(opts["holdout"]), holdout_draws=hold[:len(todo)],
                                  chunk=batch, devices=devices))
    if same:
        res = repeat(res)
        for name in extra:  # the criterion subset is the first m of the cell's draws, as for random cells
            sub = np.arange(len(draws)) < m
            res[f"criterion_subset_{name}"] = sub
            res[f"kappa_star_{name}"] = np.where(sub, res[f"kappa_star_{name}"], np.nan)
            res[f"unreachable_{name}"] = res[f"unreachable_{name}"] & sub
    res["holdout_draw"] = hold
    res["deterministic"] = np.full(len(draws), same)
    res.update({f"baseline_{k}": np.repeat(np.asarray(base[k])[:1], len(draws))
                for k in (*bisect.BASELINE_COLUMNS, "status")})
    return rows(cell, res)
