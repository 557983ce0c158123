"""Robust gains (mode tune): the SMC's translational and rotational gain scales [kappa_t, kappa_r]
(k = diag(kappa_t I_3, kappa_r I_3) k_base, ``rollout.gain_scale``) of least NPCF (eq. NPCF) subject
to a pass fraction >= 1 - epsilon on a training batch, certified on a held-out batch.

Every candidate flies the same training draws 0..train-1 (common random numbers: candidates are
compared on the same plants), judged against mode bisect's baseline, the nominal plant flown at
kappa_o (the designed gain): the pass criterion is the UIF's. A candidate is feasible when at most
floor(epsilon train) of its training draws keep less than ``margin`` of their margin
(``bisect.PassCriterion.margin``); its violation is ``margin`` minus that order statistic.

1. The scalar gain (the UIF's reading, kappa_t = kappa_r = s): the smallest feasible s in
   [kappa_o, kappa_hi], by a scan of ``population`` geometric points and then scans inside the
   bracket below the first feasible point (the smallest feasible point found, as bisect keeps the
   non-monotone cases). With epsilon = margin = 0 it is the largest per-draw kappa* of the training
   batch: the paper's UIF, max(k_n) / k_o, at the scan's resolution.
2. CMA-ES (``falsify.minimise``) over (log kappa_t, log kappa_r) in the box [kappa_o, kappa_hi]^2,
   started at the scalar gain, one runner call of ``population`` candidates per generation; the
   fitness is the candidate's NPCF change per plant against the scalar gain (``cost``: the median
   over the training draws of npcf / npcf_scalar - 1) where feasible and, where not, above every
   feasible value by the violation (Deb's rule: CMA-ES reads only ranks). A scan that ends early
   leaves its calls to it. Per plant, not the median over plants: the plants' NPCF spreads by a few
   per cent and the gains move it by 1e-5 to 1e-3, so which plant is the median would decide.
3. The tuned gains are the feasible candidate of least change among all flown, the scalar gain
   (change 0) included and preferred among equals (float32 NPCF moves in steps of 1e-7); the
   tuned and the scalar gains fly the held-out draws train..train+holdout-1, and each gets the
   one-sided Clopper-Pearson lower bound at ``confidence`` of its pass fraction.

Derivative-free on purpose: the margin jumps where the settling term does (docs/searches.md) and the
constraint is an order statistic of it, so forward-mode derivatives through the rollout would not
see where it binds. Every call flies population x train draws; rows are every call's draws in
order, then the held-out draws (``phase``); each replays with ``omnijax simulate --from``.
"""
from __future__ import annotations

import math
import textwrap

import numpy as np
import pandas as pd

from . import runner
from .falsify import minimise
from .stats import clopper_pearson


def lower_bound(k: int, n: int, confidence: float) -> float:
    """One-sided Clopper-Pearson lower bound at ``confidence`` of a pass fraction k / n."""
    return clopper_pearson(k, n, level=2.0 * confidence - 1.0)[0]


def judge(margins: np.ndarray, epsilon: float, margin: float):
    """(feasible, violation) per candidate from its training draws' margins (candidates, train):
    violation = margin - the (floor(epsilon train) + 1)-th smallest margin, feasible where <= 0."""
    k = int(math.floor(epsilon * margins.shape[1]))
    violation = margin - np.sort(np.nan_to_num(margins, nan=-np.inf), axis=1)[:, k]
    return violation <= 0, violation


def cost(npcf: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """Per candidate, from its training draws' NPCF (candidates, train): the median NPCF, or with
    ``ref`` (train,), the scalar gain's NPCF of the same draws, the median over the draws of the
    relative change npcf / ref - 1 (the same plant at both gains); inf where no draw is finite."""
    rel = npcf if ref is None else npcf / ref - 1.0
    return np.array([np.median(r[np.isfinite(r)]) if np.isfinite(r).any() else np.inf for r in rel])


def fitness(feasible, violation, value) -> np.ndarray:
    """The value CMA-ES minimises (module docstring, 2): ``value`` (a ``cost``) where feasible, else
    1e6 + violation."""
    return np.where(feasible, value, 1e6 + np.minimum(violation, 1e6))


def scan_points(lo: float, hi: float, n: int, first: bool) -> np.ndarray:
    """n geometric points of [lo, hi] (the first scan: both ends included), or strictly inside it."""
    if first:
        return np.geomspace(lo, hi, n)
    return lo * (hi / lo) ** (np.arange(1, n + 1) / (n + 1))


def chunk(opts) -> int:
    """Draws per runner call of a tune cell (``opts``: its ``tune`` settings): one population's
    training draws, at gain pairs [kappa_t, kappa_r]; the baseline's and the held-out calls too."""
    return int(opts.population) * int(opts.train)


def run_rows(cell, sim, inputs, seed: int, draws, crit, batch: int, devices=None) -> dict:
    """Rows ``draws`` (all ``cell.tune.rows()`` of them) of a tune cell (module docstring). Called
    by ``engine.run_chunk``."""
    from . import bisect

    o = cell.tune
    pop, n_train, n_hold = int(o.population), int(o.train), int(o.holdout)
    lo, hi = float(o.kappa_o), float(o.kappa_hi)
    calls = int(o.scan_rounds) + int(o.generations)
    total = o.rows()
    draws = np.asarray(draws)
    if not np.array_equal(draws, np.arange(total)):
        raise ValueError(f"tune: a cell's rows are its {total} draws in one part (got {len(draws)})")
    size = chunk(o)
    base = bisect.baseline(sim, inputs, seed, lo, "vector", size, devices)
    flown = []  # one dict per call: its rows
    cands = []  # (kappa_t, kappa_r, feasible, violation) of every candidate flown
    npcfs = []  # (train,) NPCF of every candidate's training draws
    ref = None  # the scalar gain's, once the scan has found it

    def fly(kappas: np.ndarray, phase: str, generation: int) -> np.ndarray:
        """Fly the training draws at each of kappas (m, 2); returns the candidates' fitness."""
        m = len(kappas)
        kap = np.repeat(kappas, n_train, axis=0)
        res = runner.run_draws(sim, inputs, seed, np.tile(np.arange(n_train), m), kappa=kap, chunk=size,
                               devices=devices)
        res["margin"] = crit.margin(res, base)
        feas, viol = judge(res["margin"].reshape(m, n_train), float(o.epsilon), float(o.margin))
        npcf = np.asarray(res["npcf"], float).reshape(m, n_train)
        first = len(cands)
        cands.extend(zip(kappas[:, 0], kappas[:, 1], feas, viol))
        npcfs.extend(npcf)
        res.update(key_draw=res.pop("draw"), phase=np.full(m * n_train, phase),
                   generation=np.full(m * n_train, generation),
                   candidate=np.repeat(first + np.arange(m), n_train),
                   feasible=np.repeat(feas, n_train), violation=np.repeat(viol, n_train),
                   median_npcf=np.repeat(cost(npcf), n_train))
        flown.append(res)
        return fitness(feas, viol, cost(npcf, ref))

    # 1. the scalar gain: scans of the diagonal, each inside the bracket the last one left
    scalar, a, b, used = None, lo, hi, 0
    while used < int(o.scan_rounds):
        pts = scan_points(a, b, pop, used == 0)
        fly(np.stack([pts, pts], axis=1), "scalar", used)
        feas = np.array([c[2] for c in cands[-pop:]])
        used += 1
        if used == 1 and not feas.any():
            break  # unreachable on the diagonal
        j = int(np.argmax(feas)) if feas.any() else pop
        if j < pop:
            scalar, ref = float(pts[j]), npcfs[len(npcfs) - pop + j]
        if used == 1 and j == 0:
            break  # kappa_o itself passes: nothing below it to resolve
        a = float(pts[j - 1]) if j > 0 else a
        b = scalar
    # 2. CMA-ES over the box's log coordinates, from the scalar gain, with the calls left
    width = math.log(hi / lo)
    to_kappa = lambda u: lo * np.exp(np.asarray(u) * width)  # noqa: E731
    x0 = 0.5 if scalar is None else math.log(scalar / lo) / width
    gens = calls - used
    if gens:
        counter = iter(range(gens))
        minimise(lambda U, start: fly(to_kappa(U), "search", next(counter)), 2, gens * pop, pop, float(o.sigma0),
                 seed, x0=x0)
    # 3. the tuned gains, and both gains on the held-out draws
    kt, kr, feas, viol = (np.array(c) for c in zip(*cands))
    change = cost(np.array(npcfs), ref)  # per plant against the scalar gain (without one: the median)
    is_scalar = (kt == kr) & (kt == (np.nan if scalar is None else scalar))
    best = int(np.lexsort((~is_scalar, fitness(feas, viol, change)))[0])  # of equals, the scalar gain
    tuned = (float(kt[best]), float(kr[best]))
    pair = (scalar, scalar) if scalar is not None else (hi, hi)
    hold = n_train + np.arange(n_hold)
    res = runner.run_draws(sim, inputs, seed, np.concatenate([hold, hold]),
                           kappa=np.repeat(np.array([tuned, pair]), n_hold, axis=0), chunk=size, devices=devices)
    res["margin"] = crit.margin(res, base)
    res.update(key_draw=res.pop("draw"), phase=np.full(2 * n_hold, "holdout"), generation=np.full(2 * n_hold, -1),
               candidate=np.full(2 * n_hold, -1), feasible=np.repeat([bool(feas[best]), scalar is not None], n_hold),
               violation=np.full(2 * n_hold, np.nan), median_npcf=np.full(2 * n_hold, np.nan))
    flown.append(res)
    rows = {k: np.concatenate([np.asarray(r[k]) for r in flown]) for k in flown[0]}
    rows["npcf_change"] = np.concatenate([np.repeat(change if ref is not None else np.full(len(cands), np.nan),
                                                    n_train), np.full(2 * n_hold, np.nan)])
    choice = np.full(total, "", dtype=object)
    choice[np.nonzero(rows["candidate"] == best)[0]] = "tuned"
    if scalar is not None:
        first = int(np.nonzero(is_scalar)[0][0])
        choice[np.nonzero(rows["candidate"] == first)[0]] = "scalar" if first != best else "tuned"
    choice[total - 2 * n_hold:] = np.repeat(["tuned", "scalar"], n_hold)
    rows["choice"] = choice.astype(str)
    rows["draw"] = np.arange(total)
    rows["confidence"] = np.full(total, float(o.confidence))
    rows.update({f"baseline_{k}": np.repeat(np.asarray(base[k])[:1], total)
                 for k in (*bisect.BASELINE_COLUMNS, "status")})
    return rows


def tune_table(df: pd.DataFrame) -> tuple[pd.DataFrame, str]:
    """Per cell: the tuned [kappa_t, kappa_r] and the scalar gain, their median NPCF and pass counts
    on the held-out draws with the certified (lower-bound) pass fractions, the least kappa_t and
    kappa_r of a feasible candidate (which gain binds), the ratio of the medians,
    and ``npcf_change``, the median over the held-out draws of the tuned gains' relative NPCF change
    (``cost``: both fly the same plants, so this change is the gains' alone)."""
    labels = [c for c in (df.attrs.get("labels") or ["cell_id"]) if c in df.columns]
    out = []
    for _, h in df.groupby(labels or ["cell_id"], sort=False, dropna=False, observed=True):
        row = {c: h.iloc[0][c] for c in labels}
        conf = row["confidence"] = float(h["confidence"].iloc[0])
        hold = h[h["phase"] == "holdout"]
        train = h[h["phase"] != "holdout"]
        for name in ("tuned", "scalar"):
            g = hold[hold["choice"] == name]
            k, n = int((g["margin"] >= 0).sum()), len(g)
            row.update({f"kappa_t_{name}": float(g["kappa_t"].iloc[0]), f"kappa_r_{name}": float(g["kappa_r"].iloc[0]),
                        f"feasible_{name}": bool(g["feasible"].iloc[0]), f"npcf_{name}": float(g["npcf"].median()),
                        f"pass_{name}": k, f"certified_{name}": lower_bound(k, n, conf)})
        pair = [hold[hold["choice"] == name].sort_values("key_draw")["npcf"].to_numpy(float)
                for name in ("tuned", "scalar")]
        row["npcf_change"] = float(cost(pair[0][None], pair[1])[0])
        c = train.groupby("candidate").first()
        ok = c[c["feasible"]]
        row.update(holdout=len(hold) // 2, candidates=len(c), feasible_candidates=len(ok),
                   kappa_t_least=float(ok["kappa_t"].min()) if len(ok) else math.nan,  # the least of each that passed
                   kappa_r_least=float(ok["kappa_r"].min()) if len(ok) else math.nan,
                   npcf_ratio=row["npcf_tuned"] / row["npcf_scalar"])
        out.append(row)
    table = pd.DataFrame(out)
    text = "\n".join(
        f"- {', '.join(str(r[c]) for c in labels if c != 'cell_id')}: tuned kappa_t = {r['kappa_t_tuned']:.4g}, "
        f"kappa_r = {r['kappa_r_tuned']:.4g}: median NPCF {r['npcf_tuned']:.7g}, {r['pass_tuned']}/{r['holdout']} "
        f"held-out draws pass (certified >= {r['certified_tuned']:.4f} at {r['confidence']:.0%}); the scalar gain "
        f"kappa = {r['kappa_t_scalar']:.4g}" + ("" if r["feasible_scalar"] else " (none feasible: the box's top)")
        + f": NPCF {r['npcf_scalar']:.7g}, {r['pass_scalar']}/{r['holdout']} (>= {r['certified_scalar']:.4f}); the "
        f"least gains of a feasible candidate: kappa_t {r['kappa_t_least']:.4g}, kappa_r {r['kappa_r_least']:.4g}; "
        f"the tuned gains' median NPCF {100 * (r['npcf_ratio'] - 1):+.4f} % of the scalar's, per plant "
        f"{100 * r['npcf_change']:+.4f} % (median)"
        for _, r in table.iterrows())
    return table, text


def tune_figure(df: pd.DataFrame, path) -> None:
    """Per cell: every candidate in the (kappa_t, kappa_r) plane, coloured by its training median
    NPCF (crosses: infeasible), the diagonal of the scalar gains, the scalar and the tuned gains."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [c for c in (df.attrs.get("labels") or ["cell_id"]) if c in df.columns]
    groups = list(df.groupby(labels or ["cell_id"], sort=False, dropna=False, observed=True))
    fig, axes = plt.subplots(1, len(groups), figsize=(5.2 * len(groups), 4.4), squeeze=False)
    for ax, (key, h) in zip(axes[0], groups):
        train = h[h["phase"] != "holdout"]
        c = train.groupby("candidate").first()
        ok = c["feasible"].to_numpy(bool)
        ax.scatter(c["kappa_t"][~ok], c["kappa_r"][~ok], marker="x", c="0.6", s=18, label="infeasible")
        sc = ax.scatter(c["kappa_t"][ok], c["kappa_r"][ok], c=100 * c["npcf_change"][ok], cmap="viridis", s=22,
                        label="feasible (colour: NPCF change)")
        if ok.any():
            fig.colorbar(sc, ax=ax, label="NPCF change per training plant vs the scalar gain, median, %")
        hold = h[h["phase"] == "holdout"]
        for name, marker in (("scalar", "D"), ("tuned", "*")):
            g = hold[hold["choice"] == name]
            ax.scatter(g["kappa_t"].iloc[:1], g["kappa_r"].iloc[:1], marker=marker, s=160, facecolor="none",
                       edgecolor="r" if name == "tuned" else "k", lw=1.5,
                       label=f"{name}: held-out NPCF {g['npcf'].median():.6g}, "
                             f"{int((g['margin'] >= 0).sum())}/{len(g)} pass")
        lim = [min(c["kappa_t"].min(), c["kappa_r"].min()), max(c["kappa_t"].max(), c["kappa_r"].max())]
        ax.plot(lim, lim, "k:", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("kappa_t (translational gain scale)")
        ax.set_ylabel("kappa_r (rotational gain scale)")
        key = key if isinstance(key, tuple) else (key,)
        ax.set_title(textwrap.fill(", ".join(str(k) for k, col in zip(key, labels) if col != "cell_id"), 70),
                     fontsize=8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
