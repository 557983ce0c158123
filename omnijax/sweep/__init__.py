"""Sweeps: a validated YAML file -> cells -> parts of rows on local devices or Dask -> parquet.

    sweep = load("sweeps/quick.yaml")          # schema: sweeps/README.md
    cs = cells(sweep)                          # cell dicts of omnijax.engine
    folder = run(sweep, "sweeps/quick.yaml")   # results/quick/parts/*.parquet
    df = read(folder)                          # all rows
"""
from .executors import DaskExecutor as DaskExecutor, LocalExecutor as LocalExecutor, run_part as run_part
from .expand import cells as cells, check_cells as check_cells, summary as summary
from .io import read as read, sweep_hash as sweep_hash
from .run import run as run
from .schema import SweepError as SweepError, check as check, load as load

__all__ = ["DaskExecutor", "LocalExecutor", "SweepError", "cells", "check", "check_cells", "load", "read", "run",
           "run_part", "summary", "sweep_hash"]
