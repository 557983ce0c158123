"""Tables and figures of a results folder, rebuilt from its parquet parts alone.

``report(DIR)`` reads every row (``omnijax.sweep.read``), builds the sweep's table
(``TABLES[name](df)``: a DataFrame, or (DataFrame, text)), writes ``DIR/_report.md``,
``DIR/_table.parquet`` and figures under ``DIR/_figures/`` (PNG, matplotlib Agg), and returns
(table, markdown). Nothing is simulated. The label columns that identify a cell are in
``df.attrs["label_columns"]``.
"""
from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

METRICS = ("rms_pos", "rms_att_deg", "npcf")
QUANTILES = (("median", 0.5), ("p5", 0.05), ("p95", 0.95))


def _labels(df) -> list[str]:
    return [c for c in df.attrs.get("label_columns") or ["cell_id"] if c in df.columns]


def metrics_table(df: pd.DataFrame) -> pd.DataFrame:
    """Per cell: draws by status, and median / p5 / p95 of rms_pos, rms_att_deg, npcf over the
    draws with status ok (a failed draw keeps its metrics from before the failure)."""
    from .metrics import STATUS_NAMES

    by = _labels(df)
    groups = df.groupby(by, sort=False, dropna=False)
    out = groups.size().rename("draws").to_frame()
    status = df.groupby(by + ["status_name"], sort=False, dropna=False).size().unstack(fill_value=0)
    for name in STATUS_NAMES.values():
        out[name] = status[name] if name in status else 0
    ok = df[df["status_name"] == "ok"].groupby(by, sort=False, dropna=False)
    for m in METRICS:
        for qname, q in QUANTILES:
            out[f"{m}_{qname}"] = ok[m].quantile(q) if len(ok) else math.nan
    return out.reset_index()


def metrics_figure(df: pd.DataFrame, table: pd.DataFrame, path: Path) -> list[Path]:
    """A box plot of rms_pos per cell (ok draws), one box per cell in table order."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = _labels(df)
    shown = [c for c in by if c != "cell_id" and df[c].nunique() > 1] or ["cell_id"]
    ok = df[df["status_name"] == "ok"]
    data, names = [], []
    for _, row in table.iterrows():
        sel = (ok[by] == row[by]).all(axis=1)
        data.append(ok.loc[sel, "rms_pos"].to_numpy())
        names.append("\n".join(str(row[c]).replace("+", "+\n") for c in shown))
    fig, ax = plt.subplots(figsize=(min(24.0, max(4.0, 0.9 * len(data) + 2)), 4.5))
    ax.boxplot([d if len(d) else [math.nan] for d in data], tick_labels=names)
    ax.tick_params(axis="x", labelsize=8, labelrotation=90 if len(data) > 12 else 0)
    ax.set_ylabel("rms position error [m]")
    ax.set_title("rms_pos per cell (ok draws)")
    positive = [v for d in data for v in d if v > 0]
    if positive and max(positive) > 20 * min(positive):
        ax.set_yscale("log")
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    out = Path(path) / "rms_pos.png"
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return [out]


def _npcf(df):
    from .power import npcf_table

    return npcf_table(df)


def _uif(df):
    from .bisect import uif_table

    return uif_table(df)


def _uif_figure(df, table, path):
    from .bisect import uif_figure

    out = Path(path) / "uif.png"
    uif_figure(table, out)
    return [out]


def _npcf_figure(df, table, path):
    from . import power

    if not hasattr(power, "npcf_figure"):
        return []
    out = Path(path) / "npcf.png"
    power.npcf_figure(table, out)
    return [out]


TABLES = {"metrics": metrics_table, "npcf": _npcf, "uif": _uif}
FIGURES = {"metrics": metrics_figure, "npcf": _npcf_figure, "uif": _uif_figure}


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
    if name == "uif" and sweep.get("mode") != "bisect":
        raise SweepError(f"{folder}: the uif table needs a sweep of mode bisect (this one is "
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
        (folder / io.FIGURES).mkdir(exist_ok=True)
        written = FIGURES[name](df, tab, folder / io.FIGURES)
        if written:
            md += "\n" + "\n".join(f"![{p.stem}]({io.FIGURES}/{p.name})" for p in written) + "\n"
    io.atomic_write(folder / io.REPORT, lambda tmp: Path(tmp).write_text(md))
    io.write_table(folder / io.TABLE, tab, {"table": name, "sweep_hash": man.get("hash")})
    return tab, md
