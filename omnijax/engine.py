"""From a ``Cell`` to rows: where the boundary (``omnijax.cell``) hands a cell to the core.

``build(cell)`` gives the static Sim and the traced CellInputs; ``run_chunk(cell, draws)``
returns one row per draw: the labels, draw, seed, every sampled perturbation value, every
metric and the status. Both take a ``Cell`` or its dict form (``Cell.from_dict`` at the door).
A float64 cell runs inside ``precision.x64()``: jax's global configuration is left as it was.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from . import metrics, perturbations, plugins, precision, runner, setup
from .params import PAPER
from .settings import Cell


def build_sim(cell: Cell | dict):
    """(Sim, normalized perturbation specs, dtype) of a cell, its plug-ins imported first (a Dask
    worker's process too): the static half of ``build``, no arrays made. Raises ValueError with
    what is wrong."""
    cell = Cell.from_dict(cell)
    plugins.load_installed()
    plugins.load(list(cell.plugins))
    sim_opts = cell.sim.model_dump()
    dtype = setup.DTYPES.get(sim_opts.pop("dtype"))
    if dtype is None:
        raise ValueError(f"sim.dtype must be one of {list(setup.DTYPES)}")
    specs = perturbations.normalize(list(cell.perturbations), "perturbations", cell.params.get("e", PAPER["e"]))
    sim = setup.make_sim(cell.config, cell.controller, max_delay=perturbations.max_delay_steps(specs, cell.sim.dt),
                         actuator_dynamics=perturbations.actuator_dynamics(specs),
                         sequences=perturbations.has_sequences(specs), **sim_opts)
    return sim, specs, dtype


def build(cell: Cell | dict):
    """(Sim, CellInputs) of a cell (``build_sim``, then its traced inputs); raises ValueError with
    what is wrong. A float64 cell must be built inside ``precision.x64()`` (``run_chunk`` does)."""
    cell = Cell.from_dict(cell)
    sim, specs, dtype = build_sim(cell)
    inputs = setup.make_inputs(sim, cell.maneuver, cell.params, cell.gains, specs, cell.limits.omega_max,
                               cell.limits.angle_max_deg, cell.criteria.model_dump(), dtype)
    return sim, inputs


def rows(cell: Cell | dict, result: dict) -> pd.DataFrame:
    """A DataFrame of one row per draw: labels, seed, results, status name (categorical).

    kappa and the other gain scales are float64 (the cell's own kappa, not its float32 image,
    so ``df.kappa == 0.3`` holds); a fail_time of inf ("did not fail") becomes NaN (null)."""
    cell = Cell.from_dict(cell)
    df = pd.DataFrame({k: np.asarray(v) for k, v in result.items()})
    df.insert(1, "seed", int(cell.seed))
    for i, (k, v) in enumerate(cell.labels.items()):
        df.insert(i, k, v)
    for col in df.columns:
        if col == "kappa" or col.startswith("kappa_"):
            if pd.api.types.is_float_dtype(df[col]):
                df[col] = df[col].astype(np.float64)
    if "kappa" in df.columns and cell.mode == "simulate":
        df["kappa"] = np.float64(cell.kappa)
    if "fail_time" in df.columns:
        df["fail_time"] = df["fail_time"].where(np.isfinite(df["fail_time"]))
    df["status_name"] = pd.Categorical(df["status"].map(metrics.STATUS_NAMES),
                                       categories=list(metrics.STATUS_NAMES.values()))
    return df


def batch(chunk: int, devices=None, sim=None, inputs=None) -> int:
    """Draws per runner call of a part of ``chunk`` draws: the chunk, capped per backend
    (``runner.batch_size``). Every call of the cell's part flies this shape (``runner.run_draws``)."""
    return min(chunk, runner.batch_size(devices, sim, inputs))


def calls(cell: Cell, size: int) -> tuple[int, bool]:
    """(draws per runner call, whether each call's kappa is [kappa_t, kappa_r]) of the calls
    ``run_chunk`` makes for a cell whose part flies ``size`` draws per call: a falsify cell flies
    one population per call (``falsify.chunk``), a tune cell one population's training draws at
    gain pairs (``tune.chunk``), the other modes ``size``."""
    if cell.mode == "falsify":
        from . import falsify

        return falsify.chunk(cell.falsify), False
    if cell.mode == "tune":
        from . import tune

        return tune.chunk(cell.tune), True
    return size, cell.mode == "bisect" and cell.bisect.reading == "vector"


def warm(cell: Cell | dict, chunk: int, devices=None) -> None:
    """Compile (or load) the program that ``run_chunk(cell, draws of a part of chunk, devices)``
    flies (``runner.warm``, in the shape of ``calls``), without flying: the sweep runner's compile-ahead."""
    cell = Cell.from_dict(cell)
    with precision.scope(cell.sim.dtype):
        sim, inputs = build(cell)
        size, vector = calls(cell, batch(chunk, devices, sim, inputs))
        runner.warm(sim, inputs, size, devices, vector)


def run_chunk(cell: Cell | dict, draws, devices=None, chunk: int | None = None) -> pd.DataFrame:
    """Rows of ``draws`` (global draw indices) of one cell.

    simulate: one run per draw at ``kappa``. bisect: kappa*_n per draw against the baseline (the
    nominal plant at kappa_o, run once here), the certificate and its held-out batch, and the
    criterion-sensitivity searches; ``draws`` must be all the cell's draws (the certificate is a
    statement about them). falsify: the Monte Carlo draws and the CMA-ES search's (``falsify``).
    tune: every candidate gain's training draws and the held-out ones (``tune``).
    sensitivity: ``draws`` index rows of the cell's Saltelli design; each row
    is flown at kappa_o with the magnitudes at the design's quantiles and the signs of one fixed draw."""
    cell = Cell.from_dict(cell)
    with precision.scope(cell.sim.dtype):
        return _run_chunk(cell, np.asarray(draws), devices, len(draws) if chunk is None else chunk)


_last_run: dict = {}  # the last deterministic cell's run, by (repr(cell), devices, draws per call, its program)


def _run_chunk(cell: Cell, draws: np.ndarray, devices, chunk: int) -> pd.DataFrame:
    sim, inputs = build(cell)
    size = batch(chunk, devices, sim, inputs)  # draws per runner call on this backend
    seed, mode, specs = int(cell.seed), cell.mode, list(cell.perturbations)
    # Without random perturbations every draw is the same run: run one, repeat its row.
    same = perturbations.is_deterministic(specs)
    todo = draws[:1] if same else draws

    def repeat(res: dict) -> dict:  # the one row of a deterministic cell, for every draw
        res = {k: np.repeat(np.asarray(v)[:1], len(draws), axis=0) for k, v in res.items()}
        return {**res, "draw": draws}

    if mode == "simulate":
        # A deterministic cell's later parts repeat its first part's run (the same program, the same inputs).
        key = (repr(cell), devices, size, runner.program(sim, devices)) if same else None
        res = _last_run.get(key) if same else None
        if res is None:
            res = runner.run_draws(sim, inputs, seed, todo, kappa=float(cell.kappa), chunk=size, devices=devices)
        if same:
            _last_run.clear()
            _last_run[key] = res
        return rows(cell, repeat(res) if same else res)
    from . import bisect  # the searches (and scipy.stats, seconds to import) only where a cell searches

    bisect.require_robust_gain(cell.controller)
    crit = bisect.PassCriterion.from_dict(cell.pass_criterion)
    if mode == "sensitivity":
        from . import sensitivity

        return rows(cell, sensitivity.run_rows(cell, sim, inputs, seed, draws, crit, size, devices))
    if mode == "falsify":
        from . import falsify

        return rows(cell, falsify.run_rows(cell, sim, inputs, seed, draws, crit, size, devices))
    if mode == "tune":
        from . import tune

        return rows(cell, tune.run_rows(cell, sim, inputs, seed, draws, crit, size, devices))
    opts = cell.bisect.model_dump()
    kappa_o, reading = float(opts["kappa_o"]), opts["reading"]
    search_opts = {k: opts[k] for k in ("kappa_o", "kappa_hi", "iterations", "scan_points", "reading")}
    base = bisect.baseline(sim, inputs, seed, kappa_o, reading, size, devices)
    hold = int(draws.max()) + 1 + np.arange(len(draws))  # held-out draws: disjoint from the search's
    m = int(opts["criterion_draws"])
    extra = {} if m == 0 else {name: (crit.scaled(f), m) for name, f in (("half", 0.5), ("double", 2.0))}
    if not specs:  # the nominal cell: UIF = 1 by definition, no search
        res = bisect.nominal(base, len(todo), search_opts, extra)
    else:
        res = bisect.search(sim, inputs, seed, todo, crit, base, **search_opts, extra=extra, chunk=size,
                            devices=devices)
        scalar = res.get("kappa_scalar_star", res["kappa_star"])
        res.update(bisect.certify(sim, inputs, seed, todo, crit, base, scalar, res["at_lower_bound"], kappa_o,
                                  reading, holdout=bool(opts["holdout"]), holdout_draws=hold[:len(todo)],
                                  chunk=size, devices=devices))
    if same:
        res = repeat(res)
        for name in extra:  # the criterion subset is the first m of the cell's draws, as for random cells
            sub = np.arange(len(draws)) < m
            res[f"criterion_subset_{name}"] = sub
            res[f"kappa_star_{name}"] = np.where(sub, res[f"kappa_star_{name}"], np.nan)
            res[f"unreachable_{name}"] = res[f"unreachable_{name}"] & sub
    res["margin"] = crit.margin(res, base)  # at kappa* (at the scan's last point where unreachable)
    res["holdout_draw"] = hold
    res["deterministic"] = np.full(len(draws), same)
    res.update({f"baseline_{k}": np.repeat(np.asarray(base[k])[:1], len(draws))
                for k in (*bisect.BASELINE_COLUMNS, "status")})
    return rows(cell, res)
