"""Markdown tables from DataFrames without an extra dependency."""
import math

import pandas as pd


def _fmt(v, floatfmt):
    if isinstance(v, float):
        return "nan" if math.isnan(v) else format(v, floatfmt)
    return str(v)


def table(df: pd.DataFrame, floatfmt: str = ".4g", index: bool = True) -> str:
    """A GitHub-flavoured markdown table of ``df``."""
    d = df.reset_index() if index and not isinstance(df.index, pd.RangeIndex) else df
    cols = [str(c) for c in d.columns]
    rows = [[_fmt(v, floatfmt) for v in r] for r in d.itertuples(index=False)]
    out = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)
