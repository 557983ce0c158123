"""Tables and figures of a results folder, rebuilt from its parquet parts alone.

``report(DIR)`` reads every row (``omnijax.sweep.read``), builds the sweep's table
(``TABLES[name](df)``: a DataFrame, or (DataFrame, text)), writes ``DIR/_report.md``,
``DIR/_table.parquet`` and figures under ``DIR/_figures/`` (PNG, matplotlib Agg), and returns
(table, markdown). Nothing is simulated. The label columns that identify a cell are in
``df.attrs["labels"]`` (also ``"label_columns"``). The metrics report's figures count every
draw, failed ones included: ``failure_rate.png`` (per cell, by status) and
``rms_pos_ecdf.png`` (per cell, an ECDF over all draws that a failed draw never reaches).
"""
from __future__ import annotations

import importlib
import math
import threading
from pathlib import Path

import pandas as pd

METRICS = ("rms_pos", "rms_att_deg", "npcf")
_preloading: list = []  # the thread of ``preload``, joined before a figure is drawn
QUANTILES = (("median", 0.5), ("p5", 0.05), ("p95", 0.95))


def _labels(df) -> list[str]:
    got = df.attrs.get("labels") or df.attrs.get("label_columns") or ["cell_id"]
    return [c for c in got if c in df.columns]


def metrics_table(df: pd.DataFrame) -> pd.DataFrame:
    """Per cell: draws by status, the failure fraction, and median / p5 / p95 of rms_pos,
    rms_att_deg, npcf over the draws with status ok (a failed draw did not fly the whole
    flight: its whole-flight metrics are null)."""
    from .metrics import STATUS_NAMES

    by = _labels(df)
    groups = df.groupby(by, sort=False, dropna=False, observed=True)
    out = groups.size().rename("draws").to_frame()
    status = df.groupby(by + ["status_name"], sort=False, dropna=False, observed=True).size().unstack(fill_value=0)
    for name in STATUS_NAMES.values():
        out[name] = status[name].reindex(out.index, fill_value=0) if name in status else 0
    out["failed_frac"] = 1.0 - out["ok"] / out["draws"]
    ok = df[df["status_name"] == "ok"].groupby(by, sort=False, dropna=False, observed=True)
    for m in METRICS:
        for qname, q in QUANTILES:
            out[f"{m}_{qname}"] = ok[m].quantile(q).reindex(out.index) if len(ok) else math.nan
    return out.reset_index()


def _cell_names(df, table) -> list[str]:
    by = _labels(df)
    shown = [c for c in by if c != "cell_id" and df[c].nunique() > 1] or ["cell_id"]
    return [", ".join(f"{c}={row[c]}" if c == "kappa" else str(row[c]) for c in shown)
            for _, row in table.iterrows()]


def metrics_figure(df: pd.DataFrame, table: pd.DataFrame, path: Path) -> list[Path]:
    """Two figures that count every draw, failed ones included: the failure rate per cell
    (stacked by status), and per cell the ECDF of rms_pos in which a failed draw counts as
    never reaching any error (so each curve tops out at the cell's ok fraction)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .metrics import STATUS_NAMES

    names = _cell_names(df, table)
    n = len(table)
    written = []

    fig, ax = plt.subplots(figsize=(10.0, 0.32 * n + 1.8))
    y = np.arange(n)
    left = np.zeros(n)
    colors = {"diverged": "tab:red", "singular_attitude": "tab:purple", "non_finite": "tab:gray"}
    for status in list(STATUS_NAMES.values())[1:]:
        frac = (table[status] / table["draws"]).to_numpy(dtype=float) if status in table else np.zeros(n)
        ax.barh(y, frac, left=left, color=colors.get(status), label=status)
        left += frac
    for i, v in enumerate(left):
        ax.text(min(v, 1.0) + 0.01, i, f"{v:.0%}", va="center", fontsize=8)
    ax.set_yticks(y, names, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(0, 1.12)
    ax.set_xlabel("fraction of draws that failed")
    ax.set_title("failure rate per cell")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    written.append(Path(path) / "failure_rate.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    by = _labels(df)
    fig, ax = plt.subplots(figsize=(11, 5))
    positive = df.loc[(df["status_name"] == "ok") & (df["rms_pos"] > 0), "rms_pos"]
    x_right = float(positive.max()) * 1.5 if len(positive) else 1.0
    for name, (_, row) in zip(names, table.iterrows()):
        sel = (df[by] == row[by]).all(axis=1)
        draws = df.loc[sel]
        vals = np.sort(draws.loc[draws["status_name"] == "ok", "rms_pos"].to_numpy(dtype=float))
        total = len(draws)
        if not total:
            continue
        if len(vals):
            x = np.repeat(vals, 2)[1:]
            yv = np.repeat(np.arange(1, len(vals) + 1) / total, 2)[:-1]
            line, = ax.plot(np.r_[vals[0], x], np.r_[0.0, yv], lw=1.3, label=f"{name} ({len(vals)}/{total} ok)")
            ax.hlines(len(vals) / total, vals[-1], x_right, colors=line.get_color(), lw=0.8, ls=":")  # plateau
        else:
            ax.plot([], [], label=f"{name} (0/{total} ok)")
    if len(positive) and positive.max() > 20 * positive.min():
        ax.set_xscale("log")
    if len(positive):
        ax.set_xlim(float(positive.min()) * 0.8, x_right)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("rms position error [m]")
    ax.set_ylabel("fraction of all draws (failed draws never reach the curve)")
    ax.set_title("ECDF of rms_pos per cell, failures counted")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    written.append(Path(path) / "rms_pos_ecdf.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)
    return written


def preload() -> None:
    """Import matplotlib (Agg backend) and pyplot and build its math-text parser (the log axes' tick
    labels) on a daemon thread: a sweep starts it before its parts fly, so that the report's figures
    do not wait for them afterwards (about 1 s on the 2-core EPYC)."""
    def load():
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot  # noqa: F401
        from matplotlib.mathtext import MathTextParser

        MathTextParser("agg").parse(r"$10^{-3}$")

    if not _preloading:
        _preloading.append(threading.Thread(target=load, name="omnijax-preload", daemon=True))
        _preloading[0].start()


def _lazy_table(module: str, name: str):
    """The table function ``name`` of ``module``, imported when a report asks for it (the modes'
    modules pull in scipy, SALib or cma)."""

    def table(df):
        return getattr(importlib.import_module(f"{__package__}.{module}"), name)(df)

    return table


def _lazy_figure(module: str, name: str, file: str, of_rows: bool = False):
    """The figure function ``name`` of ``module`` drawn into ``file``, from the table (or, ``of_rows``,
    the rows); imported when a report asks for it."""

    def figure(df, table, path):
        out = Path(path) / file
        getattr(importlib.import_module(f"{__package__}.{module}"), name)(df if of_rows else table, out)
        return [out]

    return figure


def _npcf_figure(df, table, path):
    from . import power

    if not hasattr(power, "npcf_figure"):
        return []
    out = Path(path) / "npcf.png"
    power.npcf_figure(table, out)
    return [out]


TABLES = {"metrics": metrics_table, "npcf": _lazy_table("power", "npcf_table"),
          "uif": _lazy_table("bisect", "uif_table"), "sensitivity": _lazy_table("sensitivity", "sensitivity_table"),
          "falsify": _lazy_table("falsify", "falsify_table"), "tune": _lazy_table("tune", "tune_table")}
FIGURES = {"metrics": metrics_figure, "npcf": _npcf_figure, "uif": _lazy_figure("bisect", "uif_figure", "uif.png"),
           "sensitivity": _lazy_figure("sensitivity", "sensitivity_figure", "sobol.png"),
           "falsify": _lazy_figure("falsify", "falsify_figure", "falsify.png", of_rows=True),
           "tune": _lazy_figure("tune", "tune_figure", "tune.png", of_rows=True)}


def _cell(v) -> str:
    if isinstance(v, float):
        return "–" if math.isnan(v) else f"{v:.4g}"
    return str(v).replace("|", "\\|")


def to_markdown(table: pd.DataFrame) -> str:
    """A GitHub markdown table (numbers to 4 significant digits)."""
    cols = [str(c) for c in table.columns]
    num = [pd.api.types.is_numeric_dtype(table[c]) for c in table.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---:" if n else ":---" for n in num) + "|"]
    for row in table.itertuples(index=False):
        lines.append("| " + " | ".join(_cell(v) for v in row) + " |")
    return "\n".join(lines)


def _header(df, man: dict, name: str) -> str:
    sweep = man.get("sweep", {})
    n_parts = df.attrs.get("n_parts")
    lines = [f"# Sweep `{man.get('name', '?')}`: {name} table", ""]
    if sweep.get("description"):
        lines += [sweep["description"].strip(), ""]
    lines.append(f"{len(df)} rows, {df['cell_id'].nunique() if 'cell_id' in df else '?'} cells, mode "
                 f"{sweep.get('mode', '?')}; sweep hash `{man.get('hash', '?')}`, omnijax "
                 f"{man.get('omnijax_version', '?')}, jax {man.get('jax_version', '?')}.")
    if man.get("parts") and n_parts is not None and n_parts < man["parts"]:
        lines.append(f"**Incomplete**: {n_parts} of {man['parts']} parts (continue with `omnijax sweep --resume`).")
    return "\n".join(lines) + "\n"


def report(folder, table: str | None = None, figures: bool = True) -> tuple[pd.DataFrame, str]:
    """Build, write and return (table, markdown) of a results folder; see the module docstring."""
    from .sweep import io
    from .sweep.schema import SweepError

    folder = Path(folder)
    if folder.name == io.PARTS and not (folder / io.MANIFEST).exists():
        folder = folder.parent
    df = io.read(folder)
    df.attrs["n_parts"] = len(io.part_files(folder))
    man = df.attrs.get("manifest") or {}
    sweep = man.get("sweep", {})
    name = table or (sweep.get("report") or {}).get("table") or (
        "uif" if sweep.get("mode") == "bisect" else "metrics")
    if name not in TABLES:
        raise SweepError(f"unknown report table {name!r}; expected one of {sorted(TABLES)}")
    needs = {"uif": "bisect", "sensitivity": "sensitivity", "falsify": "falsify", "tune": "tune"}.get(name)
    if needs and sweep.get("mode") != needs:
        raise SweepError(f"{folder}: the {name} table needs a sweep of mode {needs} (this one is "
                         f"{sweep.get('mode', 'unknown')}); try --table metrics")
    try:
        result = TABLES[name](df)
    except ImportError as err:
        raise SweepError(f"report table {name!r} is not available: {err}") from None
    except (KeyError, ValueError) as err:
        raise SweepError(f"{folder}: cannot build the {name} table from these rows: {err}") from None
    tab, text = result if isinstance(result, tuple) else (result, "")
    md = _header(df, man, name) + "\n" + to_markdown(tab) + "\n" + (f"\n{text.strip()}\n" if text else "")
    written = []
    if figures:
        for thread in _preloading:
            thread.join()
        (folder / io.FIGURES).mkdir(exist_ok=True)
        written = FIGURES[name](df, tab, folder / io.FIGURES)
        if written:
            md += "\n" + "\n".join(f"![{p.stem}]({io.FIGURES}/{p.name})" for p in written) + "\n"
    io.atomic_write(folder / io.REPORT, lambda tmp: Path(tmp).write_text(md))
    io.write_table(folder / io.TABLE, tab, {"table": name, "sweep_hash": man.get("hash")})
    return tab, md
