"""The worst case inside the uncertainty ranges: falsification of the pass criterion (mode falsify).

Monte Carlo draws each kind's magnitude at random, so a failing corner of probability 1e-4 shows in
4096 draws only a third of the time; a falsifier searches for it (S-TaLiRo, Breach, the ARCH-COMP
falsification track). The decision variables are the quantiles q in [0, 1]^D of the cell's D kinds:
each kind's magnitude at that quantile of its declared range (``runner.run_draws(quantiles=...)``,
as in sensitivity mode). Each candidate flies with a draw index of its own, whose key fixes the
signs and the random kinds' sequences, so the search also samples those. CMA-ES (Hansen's ``cma``)
proposes one population per generation, flown as one runner call; the objective is the signed
margin of the pass criterion (``bisect.PassCriterion.margin``) at the cell's kappa, minimised; a
failed flight (margin -inf) is the worst there is. The budget counts flown draws.

Rows (``run_rows``): draws 0..M-1 are plain Monte Carlo draws (every magnitude random; M =
``falsify.monte_carlo``), the distribution the search is compared with (``monte_carlo``); draws
M..M+budget-1 are the search's evaluations in order (``generation``, ``q_<kind>``, ``key_draw``); ``worst`` marks
the search's draw of least margin. Every row replays with ``omnijax simulate --from``.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from . import runner
from .sensitivity import Q_PREFIX, factors, quantile_matrix


def minimise(objective, dims: int, budget: int, population: int, sigma0: float, seed: int, x0=0.5):
    """CMA-ES on [0, 1]^dims from ``x0`` (the centre): ``objective(X (pop, dims), start) -> (pop,)`` values
    for the candidates numbered start.. (their draw indices); returns (X (evals, dims), values,
    generation (evals,)) for every evaluation, at most ``budget``. A 1-D problem carries a
    dummy second coordinate (cma needs two); +-inf values are passed to cma as +-1e300."""
    import cma

    n = max(dims, 2)
    es = cma.CMAEvolutionStrategy(np.resize(np.asarray(x0, float), n), sigma0, {
        "bounds": [0.0, 1.0], "popsize": population, "seed": int(seed) + 1, "verbose": -9,
        "tolfun": 0.0, "tolx": 0.0, "tolstagnation": 10 ** 9, "tolflatfitness": 10 ** 9})
    xs, fs, gens = [], [], []
    g = 0
    while len(fs) + population <= budget:
        cand = np.clip(np.asarray(es.ask(), float), 0.0, 1.0)
        val = np.asarray(objective(cand[:, :dims], len(fs)), float)
        es.tell(list(cand), list(np.clip(np.nan_to_num(val, nan=1e300), -1e300, 1e300)))
        xs.append(cand[:, :dims])
        fs.extend(val)
        gens.extend([g] * len(val))
        g += 1
    return np.concatenate(xs), np.asarray(fs), np.asarray(gens)


def chunk(opts) -> int:
    """Draws per runner call of a falsify cell (``opts``: its ``falsify`` settings): one population,
    the Monte Carlo draws' calls and the baseline's too."""
    return int(opts.population)


def run_rows(cell, sim, inputs, seed: int, draws, crit, batch: int, devices=None) -> dict:
    """Rows ``draws`` (all M + budget of them) of a falsify cell: the Monte Carlo draws, then the
    search's evaluations (module docstring), each flown at the cell's kappa against the baseline
    (the nominal plant at that kappa). Called by ``engine.run_chunk``."""
    from . import bisect

    opts = cell.falsify
    budget, pop, n_mc = int(opts.budget), chunk(opts), int(opts.monte_carlo)
    if budget % pop:
        raise ValueError(f"falsify.budget ({budget}) must be a multiple of falsify.population ({pop})")
    draws = np.asarray(draws)
    total = n_mc + budget
    if not np.array_equal(draws, np.arange(total)):
        raise ValueError(f"falsify: a cell's rows are its {total} draws in one part (got {len(draws)})")
    names = factors(list(cell.perturbations))
    kappa = float(cell.kappa)
    base = bisect.baseline(sim, inputs, seed, kappa, "scalar", pop, devices)

    def fly(keys, q):
        res = runner.run_draws(sim, inputs, seed, keys, kappa=kappa, chunk=pop, devices=devices,
                               quantiles=None if q is None else quantile_matrix(q, names))
        res["margin"] = crit.margin(res, base)
        return res

    mc = fly(np.arange(n_mc), None) if n_mc else None
    flown = []

    def objective(X, start):
        res = fly(n_mc + start + np.arange(len(X)), X)
        flown.append(res)
        return res["margin"]

    X, _, gen = minimise(objective, len(names), budget, pop, float(opts.sigma0), seed)
    found = {k: np.concatenate([r[k] for r in flown]) for k in flown[0]}
    rows = {k: np.concatenate([np.asarray(mc[k]), np.asarray(v)]) if mc else np.asarray(v)
            for k, v in found.items() if mc is None or k in mc}
    rows["draw"] = rows["key_draw"] = np.arange(total)
    rows["monte_carlo"] = np.arange(total) < n_mc
    rows["generation"] = np.concatenate([np.full(n_mc, -1), gen])
    for j, name in enumerate(names):
        rows[f"{Q_PREFIX}{name}"] = np.concatenate([np.full(n_mc, np.nan), X[:, j]])
    worst = np.zeros(total, bool)
    worst[n_mc + int(np.argmin(found["margin"]))] = True
    rows["worst"] = worst
    rows["kappa"] = np.full(total, kappa)
    rows.update({f"baseline_{k}": np.repeat(np.asarray(base[k])[:1], total)
                 for k in (*bisect.BASELINE_COLUMNS, "status")})
    return rows


def falsify_table(df: pd.DataFrame) -> tuple[pd.DataFrame, str]:
    """Per cell: the least margin Monte Carlo found and the search found at the same budget, the
    failures each found, and the worst draw (its draw, generation and quantiles)."""
    labels = [c for c in (df.attrs.get("labels") or ["cell_id"]) if c in df.columns]
    rows = []
    for _, h in df.groupby(labels or ["cell_id"], sort=False, dropna=False, observed=True):
        mc, fs = h[h["monte_carlo"]], h[~h["monte_carlo"]].sort_values("draw")
        failing = np.nonzero(fs["margin"].to_numpy(float) < 0)[0]
        w = fs[fs["worst"]].iloc[0]
        row = {c: h.iloc[0][c] for c in labels}
        row.update(budget=len(fs), mc_min_margin=float(mc["margin"].min()), mc_failures=int((mc["margin"] < 0).sum()),
                   search_min_margin=float(fs["margin"].min()), search_failures=int((fs["margin"] < 0).sum()),
                   first_failure=int(failing[0]) + 1 if len(failing) else math.nan,
                   worst_draw=int(w["draw"]), worst_generation=int(w["generation"]))
        row.update({c: float(w[c]) for c in h.columns if c.startswith(Q_PREFIX)})
        rows.append(row)
    table = pd.DataFrame(rows)
    text = "\n".join(
        f"- {', '.join(str(r[c]) for c in labels if c != 'cell_id')}: " + (
            f"the search found a failing draw at evaluation {int(r['first_failure'])} of {r['budget']} "
            f"(Monte Carlo: {r['mc_failures']} failing of as many)"
            if r["search_failures"] else f"no failing draw in {r['budget']} evaluations; the least margin "
                                         f"{r['search_min_margin']:.4g} (Monte Carlo: {r['mc_min_margin']:.4g})")
        for _, r in table.iterrows())
    return table, text


def falsify_figure(df: pd.DataFrame, path) -> None:
    """Per cell: the search's least margin so far per generation, beside the least margin of as many
    Monte Carlo draws (its running minimum) and their spread; margin < 0 fails."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [c for c in (df.attrs.get("labels") or ["cell_id"]) if c in df.columns]
    groups = list(df.groupby(labels or ["cell_id"], sort=False, dropna=False, observed=True))
    fig, axes = plt.subplots(1, len(groups), figsize=(5.5 * len(groups), 3.8), squeeze=False)
    for ax, (key, h) in zip(axes[0], groups):
        mc = h[h["monte_carlo"]]["margin"].to_numpy(float)
        fs = h[~h["monte_carlo"]]
        per_gen = fs.groupby("generation")["margin"].min()
        pop = len(fs) / max(len(per_gen), 1)
        evals = (per_gen.index.to_numpy() + 1) * pop
        ax.plot(evals, np.minimum.accumulate(per_gen.to_numpy(float)), "o-", ms=3, label="CMA-ES: least margin so far")
        ax.plot(np.arange(1, len(mc) + 1), np.minimum.accumulate(mc), lw=1.2,
                label="Monte Carlo: least margin so far")
        for q, ls in ((0.5, "--"), (0.01, ":")):
            ax.axhline(np.quantile(mc[np.isfinite(mc)], q), color="gray", ls=ls, lw=0.8,
                       label=f"Monte Carlo margin, {'median' if q == 0.5 else '1st percentile'}")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=1e-2)  # a margin near 0 and a failed settling (-duration) both show
        ax.set_xlabel("draws flown")
        ax.set_ylabel("margin (< 0 fails)")
        key = key if isinstance(key, tuple) else (key,)
        ax.set_title(", ".join(str(k) for k, c in zip(key, labels) if c != "cell_id"), fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

