"""Batched gain bisection and the Uncertainty Impact Factor (section "Fabrication Considerations").

The SMC robust gain is scaled as k = kappa k_base. For every draw, kappa* is the smallest
kappa whose run passes an explicit criterion (NOTES point 6), found by geometric bisection
with a static number of iterations; all draws advance together, one vmapped rollout per
iteration. UIF = max(k_n) / max(k_o) = kappa*_n / kappa*_o, both from this same search.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from . import runner


@dataclass(frozen=True)
class PassCriterion:
    """A run passes when all of these hold (None: not checked).

    Defaults express "closely matches the original behaviour in stability, settling time and
    tracking error": no failure status; settled into the settling band (sim criteria:
    1 cm and 0.5 deg by default) by ``settle_by``; RMS errors over the evaluation window
    below 1 cm (1 % of maneuver 3's 1 m amplitude) and 0.5 deg (2.5 % of its 20 deg)."""

    rms_pos: float | None = 0.01  # m
    rms_att_deg: float | None = 0.5  # deg
    settle_by: float | None = 5.0  # s
    max_pos: float | None = None  # m
    max_att_deg: float | None = None
    max_chatter_omega: float | None = None  # rad/s per s (total variation)
    max_chatter_beta: float | None = None  # deg per s
    max_sat_omega_frac: float | None = None
    max_sat_angle_frac: float | None = None

    @classmethod
    def from_dict(cls, d: dict | None) -> "PassCriterion":
        d = dict(d or {})
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"pass: unknown key(s) {sorted(unknown)}; expected some of "
                             f"{sorted(cls.__dataclass_fields__)}")
        for k, v in d.items():
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0):
                raise ValueError(f"pass.{k}: expected a non-negative number or null, got {v!r}")
        return cls(**d)

    def passes(self, res: dict) -> np.ndarray:
        ok = np.asarray(res["status"]) == 0
        bounds = dict(rms_pos="rms_pos", rms_att_deg="rms_att_deg", max_pos="max_pos", max_att_deg="max_att_deg",
                      max_chatter_omega="chatter_omega", max_chatter_beta="chatter_beta",
                      max_sat_omega_frac="sat_omega_frac", max_sat_angle_frac="sat_angle_frac")
        for field, col in bounds.items():
            lim = getattr(self, field)
            if lim is not None:
                ok &= np.asarray(res[col]) <= lim
        if self.settle_by is not None:
            ok &= np.asarray(res["settling_time"]) <= self.settle_by
        return ok

    def as_dict(self):
        return asdict(self)


def search(sim, cell, seed, draws, criterion: PassCriterion, kappa_lo=0.01, kappa_hi=100.0, iterations=8,
           scan_points=5, chunk=1024, devices=None, passes=None) -> dict:
    """kappa* per draw: {draw, kappa_star, unreachable, at_lower_bound, resolution, + metrics at kappa*}.

    Bracket first: every draw is run on ``scan_points`` geometric points from kappa_lo to
    kappa_hi (the bracket's ends included). A draw passing at kappa_lo gets kappa_lo; one
    passing at none of them is unreachable (kappa_star = NaN), never a made-up number;
    otherwise its bracket is [last failing point, first passing point]. The scan matters
    because the pass region is not monotone: with actuator lags a high gain destabilises the
    loop (the paper's "delay of servo motors ... leads to instability"), so kappa_hi alone
    would call a reachable draw unreachable. Then ``iterations`` geometric bisection steps keep
    [lo fails, hi passes]; kappa* = hi, within a factor ``resolution`` of the threshold.
    ``passes(kappas, draws)`` may replace the rollout (tests with a known threshold)."""
    if not (0 < kappa_lo < kappa_hi and math.isfinite(kappa_hi)):
        raise ValueError(f"bisect: need 0 < kappa_lo < kappa_hi, got kappa_lo={kappa_lo}, kappa_hi={kappa_hi}")
    for name, v, least in (("iterations", iterations, 1), ("scan_points", scan_points, 2)):
        if isinstance(v, bool) or int(v) != v or v < least:
            raise ValueError(f"bisect.{name} must be an integer >= {least}, got {v!r}")
    draws = np.asarray(draws)
    n = len(draws)

    def evaluate(kappas):
        if passes is not None:
            return np.asarray(passes(kappas, draws)), None
        res = runner.run_draws(sim, cell, seed, draws, kappa=kappas, chunk=chunk, devices=devices)
        return criterion.passes(res), res

    grid = np.geomspace(kappa_lo, kappa_hi, int(scan_points))
    scans = [evaluate(np.full(n, k)) for k in grid]
    passed = np.stack([p for p, _ in scans])  # (points, n)
    any_pass = passed.any(axis=0)
    first = np.where(any_pass, passed.argmax(axis=0), len(grid) - 1)
    at_lo = passed[0]
    lo = np.log(grid[np.maximum(first - 1, 0)])
    hi = np.log(grid[first])
    best = None if scans[0][1] is None else {k: np.stack([r[k] for _, r in scans])[first, np.arange(n)]
                                             for k in scans[0][1]}
    for _ in range(int(iterations)):
        mid = 0.5 * (lo + hi)
        p_mid, res = evaluate(np.exp(mid))
        p_mid &= any_pass & ~at_lo
        hi = np.where(p_mid, mid, hi)
        lo = np.where(p_mid, lo, mid)
        if res is not None:
            best = {k: np.where(p_mid, res[k], best[k]) for k in best}
    kappa_star = np.where(at_lo, kappa_lo, np.where(any_pass, np.exp(hi), np.nan))
    out = {} if best is None else {k: v for k, v in best.items() if k not in ("kappa", "draw")}
    resolution = (grid[1] / grid[0]) ** (1.0 / 2 ** int(iterations))
    return {"draw": draws, "kappa_star": kappa_star, "unreachable": ~any_pass, "at_lower_bound": at_lo,
            "kappa_lo": np.full(n, kappa_lo), "kappa_hi": np.full(n, kappa_hi),
            "resolution": np.full(n, resolution), **out}


def uif_table(df: pd.DataFrame, by=("config",), perturbation="perturbation", nominal="none") -> pd.DataFrame:
    """UIF per (config, perturbation): kappa*_n / kappa*_o with kappa*_o the median over the
    nominal cell's draws; median, p5, p95 and max over draws, and the count of unreachable draws."""
    by = [c for c in by if c in df.columns]
    rows = []
    for key, g in df.groupby(by, sort=False) if by else [((), df)]:
        key = key if isinstance(key, tuple) else (key,)
        nom = g[(g[perturbation] == nominal) & ~g["unreachable"]]["kappa_star"]
        k_o = float(nom.median()) if len(nom) else math.nan
        for pert, h in g.groupby(perturbation, sort=False):
            ok = h[~h["unreachable"]]
            uif = ok["kappa_star"].to_numpy() / k_o
            q = (lambda p: float(np.quantile(uif, p))) if len(uif) else (lambda p: math.nan)
            rows.append({**dict(zip(by, key)), "perturbation": pert, "kappa_o": k_o,
                         "kappa_median": float(ok["kappa_star"].median()) if len(ok) else math.nan,
                         "uif_median": q(0.5), "uif_p5": q(0.05), "uif_p95": q(0.95),
                         "uif_max": float(uif.max()) if len(uif) else math.nan,
                         "unreachable": int(h["unreachable"].sum()), "draws": int(len(h)),
                         "resolution": float(h["resolution"].iloc[0])})
    return pd.DataFrame(rows)


def uif_figure(table: pd.DataFrame, path) -> None:
    """Bar chart of the median UIF with p5-p95 error bars, per perturbation and configuration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    perts = list(dict.fromkeys(table["perturbation"]))
    configs = list(dict.fromkeys(table["config"])) if "config" in table else [None]
    width = 0.8 / len(configs)
    fig, ax = plt.subplots(figsize=(max(8, len(perts) * 0.9), 4.5))
    for j, c in enumerate(configs):
        t = table if c is None else table[table["config"] == c]
        t = t.set_index("perturbation").reindex(perts)
        x = np.arange(len(perts)) + (j - (len(configs) - 1) / 2) * width
        med = t["uif_median"].to_numpy()
        err = np.vstack([med - t["uif_p5"].to_numpy(), t["uif_p95"].to_numpy() - med])
        ax.bar(x, med, width, yerr=np.nan_to_num(err), capsize=2, label=c)
        for xi, (m, u) in enumerate(zip(med, t["unreachable"].to_numpy())):
            if u:
                ax.annotate(f"{u} unreach.", (x[xi], np.nan_to_num(m, nan=1.0)), fontsize=6, rotation=90,
                            ha="center", va="bottom")
    ax.set_yscale("log")
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_xticks(np.arange(len(perts)), perts, rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("UIF = kappa*_n / kappa*_o (median, p5-p95)")
    ax.set_title("Uncertainty Impact Factor, SMC")
    if configs[0] is not None:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
