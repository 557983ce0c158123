"""Global sensitivity: which uncertainty drives the response when they all act at once.

Every kind of a cell's perturbation set is one factor: the quantile q in (0, 1) at which its
magnitude is drawn from its range (``runner.run_draws(quantiles=...)``). Signs and the
per-actuator structure come from one fixed draw's key, so each response is a deterministic
function of the factors. Saltelli sampling (SALib's scrambled Sobol' sequence, N (D + 2) rows
for D factors, no second-order terms) and Sobol' first-order (S1) and total (ST) indices with
bootstrap intervals (SALib ``sobol.analyze``). Outputs: rms_pos, rms_att_deg, npcf, and the
pass indicator at the designed gain kappa_o (``bisect.PassCriterion`` against the baseline).
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd

from . import defaults as D

OUTPUTS = ("rms_pos", "rms_att_deg", "npcf", "pass")
Q_EDGE = 1e-6  # quantiles are kept inside (0, 1): the inverse CDF of a normal magnitude is infinite at 0 and 1
Q_PREFIX = "q_"


def factors(specs) -> list[str]:
    """Factor names: the kinds of a perturbation set, in its order."""
    from . import perturbations

    return [s["kind"] for s in perturbations.normalize(specs)]


def problem(names) -> dict:
    return {"num_vars": len(names), "names": list(names), "bounds": [[0.0, 1.0]] * len(names)}


def n_samples(n_factors: int, samples: int) -> int:
    """Rows of the Saltelli design (first and total indices only): N (D + 2)."""
    return int(samples) * (int(n_factors) + 2)


def saltelli(names, samples: int = D.SENSITIVITY["samples"], seed: int = 0) -> np.ndarray:
    """The Saltelli design in quantile space, (N (D + 2), D), reproducible from ``seed``."""
    from SALib.sample import sobol

    if samples < 2 or samples & (samples - 1):
        raise ValueError(f"sensitivity.samples must be a power of 2 (Sobol' sequence), got {samples}")
    X = sobol.sample(problem(names), int(samples), calc_second_order=False, scramble=True, seed=int(seed))
    return np.clip(X, Q_EDGE, 1.0 - Q_EDGE)


def quantile_matrix(X, names) -> np.ndarray:
    """(n, K) quantiles for the runner, K = len(perturbations.NAMES); NaN (random) for kinds not in ``names``."""
    from . import perturbations

    q = np.full((len(X), len(perturbations.NAMES)), np.nan)
    for j, name in enumerate(names):
        q[:, perturbations.INDEX[name]] = X[:, j]
    return q


def analyze(Y, names, bootstrap: int = D.SENSITIVITY["bootstrap"], confidence: float = D.SENSITIVITY["confidence"],
            seed: int = 0) -> pd.DataFrame:
    """Sobol' S1 and ST of output ``Y`` (rows in Saltelli order) with their bootstrap half-widths.
    A constant output has no variance to apportion: its indices are NaN."""
    from SALib.analyze import sobol

    Y = np.asarray(Y, float)
    nan = pd.DataFrame({"factor": list(names), "S1": math.nan, "S1_conf": math.nan, "ST": math.nan,
                        "ST_conf": math.nan})
    if not np.all(np.isfinite(Y)) or np.ptp(Y) == 0:
        return nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        r = sobol.analyze(problem(names), Y, calc_second_order=False, num_resamples=int(bootstrap),
                          conf_level=float(confidence), print_to_console=False, seed=int(seed))
    return pd.DataFrame({"factor": list(names), "S1": r["S1"], "S1_conf": r["S1_conf"], "ST": r["ST"],
                         "ST_conf": r["ST_conf"]})


def responses(h: pd.DataFrame, diverge_pos=D.DIVERGE_POS, diverge_att_deg=D.DIVERGE_ATT_DEG) -> tuple[dict, int]:
    """The outputs of one cell's rows in Saltelli order, and the number of failed samples. A failed
    sample (status not ok) has no whole-flight metric: its rms_pos and rms_att_deg are censored at
    the failure thresholds (criteria.diverge_pos, diverge_att_deg), its npcf at the largest of
    the cell's ok samples; with any failure, the indicator ``stable`` is an output too."""
    from .metrics import OK

    ok = h["status"].to_numpy() == OK
    out = {}
    for name in OUTPUTS:
        y = h[name].to_numpy(float)
        if name == "pass":
            out[name] = y
            continue
        fill = {"rms_pos": diverge_pos, "rms_att_deg": diverge_att_deg}.get(name)
        if fill is None:
            fill = np.nanmax(np.where(ok, y, np.nan)) if ok.any() else math.nan
        out[name] = np.where(ok & np.isfinite(y), y, fill)
    failed = int((~ok).sum())
    if failed:
        out["stable"] = ok.astype(float)
    return out, failed


def sensitivity_table(df: pd.DataFrame) -> tuple[pd.DataFrame, str]:
    """Per cell (every label column kept apart) and factor: S1, ST and their bootstrap intervals
    (half-widths, ``_conf``) for each output, and a text summary ranking the factors by ST."""
    from .bisect import _group_columns

    by = _group_columns(df)
    man = (df.attrs.get("manifest") or {}).get("sweep", {})
    crit = {**D.CRITERIA, **(man.get("criteria") or {})}
    opts = {**D.SENSITIVITY, **(man.get("sensitivity") or {})}
    key = ["cell_id"] if "cell_id" in df.columns else by + ["perturbation"]
    tables, lines = [], []
    for _, h in df.groupby(key, sort=False, dropna=False, observed=True):
        h = h.sort_values("draw")
        names = str(h["factors"].iloc[0]).split("+")
        if len(h) % (len(names) + 2) or h["draw"].to_numpy().tolist() != list(range(len(h))):
            raise ValueError(f"sensitivity rows of cell {h.iloc[0].get('cell_id', '?')}: {len(h)} rows is not "
                             f"N (D + 2) for D = {len(names)} factors (an incomplete run?)")
        ys, failed = responses(h, crit["diverge_pos"], crit["diverge_att_deg"])
        first = h.iloc[0]
        t = pd.DataFrame({"factor": names})
        for out, y in ys.items():
            s = analyze(y, names, opts["bootstrap"], opts["confidence"], int(first.get("seed", D.SEED)))
            for col in ("S1", "S1_conf", "ST", "ST_conf"):
                t[f"{out}_{col}"] = s[col].to_numpy()
        for c in reversed(by + ["perturbation"]):
            if c in h:
                t.insert(0, c, first[c])
        tables.append(t)
        where = ", ".join(f"{c}={first[c]}" for c in by) or "all"
        n = len(h)
        line = (f"- {where}: {n} samples (N = {n // (len(names) + 2)}, D = {len(names)}), pass fraction at "
                f"kappa_o {ys['pass'].mean():.3f}, {failed} failed")
        if not t["pass_ST"].notna().any():
            line += "; the pass indicator is constant (no variance to apportion)"
        for out in ("pass", "stable"):
            if f"{out}_ST" in t and t[f"{out}_ST"].notna().any():
                top = t.sort_values(f"{out}_ST", ascending=False).head(3)
                line += f"; largest total index on {out}: " + ", ".join(
                    f"{f} (ST {st:.2f}, S1 {s1:.2f})" for f, st, s1 in zip(top["factor"], top[f"{out}_ST"],
                                                                          top[f"{out}_S1"]))
        lines.append(line)
    text = ("Sobol' indices (S1 first order, ST total; _conf: bootstrap half-width at "
            f"{opts['confidence']:.0%}):\n" + "\n".join(lines)) if lines else ""
    return (pd.concat(tables, ignore_index=True) if tables else pd.DataFrame()), text


def sensitivity_figure(table: pd.DataFrame, path) -> None:
    """Bar chart: S1 and ST with their bootstrap intervals, per factor, one panel per output (first cell)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if "cell_id" in table:
        table = table[table["cell_id"] == table["cell_id"].iloc[0]]
    outs = [o for o in (*OUTPUTS, "stable") if f"{o}_S1" in table]
    names = table["factor"].tolist()
    fig, axes = plt.subplots(len(outs), 1, figsize=(max(8, 0.7 * len(names)), 2.6 * len(outs)), squeeze=False,
                             sharex=True)
    x = np.arange(len(names))
    for ax, o in zip(axes[:, 0], outs):
        for dx, idx, color in ((-0.2, "S1", "tab:blue"), (0.2, "ST", "tab:orange")):
            v = table[f"{o}_{idx}"].to_numpy(float)
            ax.bar(x + dx, np.nan_to_num(v), 0.4, yerr=np.nan_to_num(table[f"{o}_{idx}_conf"].to_numpy(float)),
                   capsize=2, color=color, label=idx)
        ax.set_ylabel(o, fontsize=8)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylim(-0.1, 1.05)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xticks(x, names, rotation=35, ha="right", fontsize=8)
    axes[0, 0].set_title("Sobol' indices (bootstrap 95 % intervals)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_rows(cell, sim, inputs, seed: int, draws, crit, batch: int = 1024, devices=None) -> dict:
    """Rows ``draws`` of a ``Cell``'s Saltelli design, each flown at kappa_o (the cell's ``kappa``)
    with every factor's magnitude at its design quantile and the signs of draw ``sensitivity.draw``;
    ``pass`` is ``crit`` against the baseline (the nominal plant at kappa_o). Called by
    ``engine.run_chunk``."""
    from . import bisect, runner

    opts = cell.sensitivity
    names = factors(list(cell.perturbations))
    X = saltelli(names, int(opts.samples), seed)
    draws = np.asarray(draws)
    if draws.max() >= len(X):
        raise ValueError(f"sensitivity: row {int(draws.max())} beyond the design's {len(X)} rows")
    kappa_o = float(cell.kappa)
    base = bisect.baseline(sim, inputs, seed, kappa_o, "scalar", batch, devices)
    key = np.full(len(draws), int(opts.draw))
    res = runner.run_draws(sim, inputs, seed, key, kappa=kappa_o, chunk=batch, devices=devices,
                           quantiles=quantile_matrix(X[draws], names))
    res["pass"] = crit.passes(res, base).astype(float)
    res["margin"] = crit.margin(res, base)
    res["draw"], res["key_draw"] = draws, key
    res["factors"] = np.full(len(draws), "+".join(names))
    res.update({f"{Q_PREFIX}{name}": X[draws, j] for j, name in enumerate(names)})
    res.update({f"baseline_{k}": np.repeat(np.asarray(base[k])[:1], len(draws))
                for k in (*bisect.BASELINE_COLUMNS, "status")})
    return res
