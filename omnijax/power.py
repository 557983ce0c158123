"""The paper's power table: NPCF per controller x CoG eccentricity x configuration, and the
comparison factors (CF, eq. CF) that the paper draws from it (section "Energy Considerations")."""
from __future__ import annotations

import itertools

import pandas as pd

from . import markdown
from .metrics import cf


def npcf_table(df: pd.DataFrame):
    """(table, text): NPCF with rows (controller, e) and columns config, then the CF comparisons."""
    need = {"config", "controller", "e", "npcf"}
    missing = need - set(df.columns)
    if missing:
        raise ValueError(f"the power table needs columns {sorted(need)}; missing {sorted(missing)}")
    agg = df.groupby(["controller", "e", "config"], sort=False)["npcf"].median()
    table = agg.unstack("config")
    paper = [c for c in ("hedral", "tilt", "tilt_hedral") if c in table.columns]  # the paper's order first
    configs = paper + [c for c in table.columns if c not in paper]
    table = table[configs]
    lines = ["NPCF, maneuver 3:", markdown.table(table, ".5f"), ""]

    lines.append("CF, CoG eccentricity (e = 0 vs the largest e), %:")
    es = sorted(df["e"].unique())
    for ctrl in table.index.get_level_values(0).unique():
        if len(es) > 1:
            vals = ", ".join(f"{c} {cf(agg[(ctrl, es[0], c)], agg[(ctrl, es[-1], c)]):.2f}" for c in configs)
            lines.append(f"  {ctrl}: {vals}")
    lines.append("CF between configurations, %:")
    for (ctrl, e) in table.index:
        pairs = ", ".join(f"{a} vs {b} {cf(agg[(ctrl, e, a)], agg[(ctrl, e, b)]):.2f}"
                          for a, b in itertools.combinations(configs, 2))
        lines.append(f"  {ctrl}, e = {e:g}: {pairs}")
    ctrls = list(table.index.get_level_values(0).unique())
    if len(ctrls) > 1:
        lines.append(f"CF, {ctrls[0]} vs {ctrls[1]}, %:")
        for e in es:
            vals = ", ".join(f"{c} {cf(agg[(ctrls[0], e, c)], agg[(ctrls[1], e, c)]):.3f}" for c in configs)
            lines.append(f"  e = {e:g}: {vals}")
    flat = agg.reset_index()
    return flat, "\n".join(lines)
