"""Sweeps: a validated YAML file -> cells -> parts of rows on local devices or Dask -> parquet.

    sweep = load("sweeps/quick.yaml")          # schema: sweeps/README.md
    cs = cells(sweep)                          # cell dicts of omnijax.engine
    folder = run(sweep, "sweeps/quick.yaml")   # results/quick/parts/*.parquet
    df = read(folder)                          # all rows
    df = collect(sweep)                        # the same rows, in memory

The friendlier front door is ``omnijax.run`` / ``omnijax.load`` (``omnijax.api``).
"""
from .executors import DaskExecutor as DaskExecutor, LocalExecutor as LocalExecutor, run_part as run_part
from .expand import cells as cells, check_cells as check_cells, label_columns as label_columns, summary as summary
from .io import read as read, sweep_hash as sweep_hash
from .run import collect as collect, run as run
from .schema import SweepError as SweepError, check as check, load as load

__all__ = ["DaskExecutor", "LocalExecutor", "SweepError", "cells", "check", "check_cells", "collect", "label_columns",
           "load", "read", "run", "run_part", "summary", "sweep_hash"]
