"""omnijax: batched simulation, control and robustness analysis of omniorientational drones.

    import omnijax
    df = omnijax.run("sweeps/quick.yaml")         # rows in memory (a pandas DataFrame)
    omnijax.run("sweeps/quick.yaml", out="results/quick")   # the same rows, written as parquet
    df = omnijax.load("results/quick")
    omnijax.validate("sweeps/quick.yaml", draws=16)
    omnijax.labels(df)                            # the columns that identify a cell

Importing omnijax before jax lets it give XLA one CPU device per usable core (the flag must
be set before jax starts); ``omnijax.run`` warns when jax was started first with fewer.
"""
__version__ = "0.1.0"

from .sweep.executors import host_device_flags as _host_device_flags

_host_device_flags()  # before anything imports jax

from .api import labels as labels, load as load, run as run, validate as validate  # noqa: E402, I001
from .sweep.schema import SweepError as SweepError  # noqa: E402

__all__ = ["SweepError", "__version__", "labels", "load", "run", "validate"]
