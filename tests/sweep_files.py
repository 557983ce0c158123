"""A tiny sweep file shared by the sweep, CLI and Dask tests: two cells, five draws, 0.5 s."""
import textwrap
from pathlib import Path

import pandas as pd

from omnijax.sweep.executors import LocalExecutor

ROOT = Path(__file__).resolve().parents[1]
TINY = """\
name: tiny
draws: 5
chunk: 2
sim: {duration: 0.5, dt: 2.0e-3, eval_start: 0.0}
grid:
  config: [hedral]
  perturbations: [[], [{kind: mass, magnitude: {uniform: [-0.1, 0.1]}}]]
"""


def write(tmp_path, text=TINY, name="tiny.yaml") -> str:
    path = Path(tmp_path) / name
    path.write_text(textwrap.dedent(text))
    return str(path)


def rows(folder) -> pd.DataFrame:
    """All rows of a results folder, in a stable order."""
    return pd.read_parquet(Path(folder) / "parts").sort_values(["cell_id", "draw"]).reset_index(drop=True)


class Counting(LocalExecutor):
    """The local executor, recording the names of the parts it ran."""

    def __init__(self):
        super().__init__()
        self.names = []

    def map(self, parts, status=None):
        for p, df in super().map(parts, status):
            self.names.append(p.name)
            yield p, df
