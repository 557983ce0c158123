"""Where the parts of a sweep run: local devices (the default) or a Dask cluster.

An executor's ``map(parts)`` yields ``(part, DataFrame)`` as parts finish, in any order; the
driver (``sweep.run``) writes each one. Both call ``run_part`` on the same (cell, draws), so
they give the same rows. Dask is imported only by ``DaskExecutor``.
"""
from __future__ import annotations

import os
import sys
import uuid
from typing import NamedTuple

import numpy as np

from .schema import SweepError


class Part(NamedTuple):
    """Draws [start, stop) of one cell, run as one batch of ``batch`` (padded) draws."""

    cell: dict
    k: int  # chunk index within the cell
    start: int
    stop: int
    batch: int
    name: str  # file name under DIR/parts


def host_device_flags() -> None:
    """One XLA host device per CPU core, if jax is not imported yet and nothing else is set."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "jax" not in sys.modules and "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={os.cpu_count() or 1}".strip()


def run_part(cell: dict, start: int, stop: int, batch: int, devices=None):
    """Rows of draws [start, stop) of ``cell``. The draws are padded to ``batch`` (repeating
    the last), so every part of a sweep has one shape and one compilation."""
    host_device_flags()
    from .. import engine

    draws = np.arange(start, stop, dtype=np.int64)
    n = len(draws)
    padded = np.concatenate([draws, np.repeat(draws[-1:], max(batch - n, 0))])
    return engine.run_chunk(cell, padded, devices=devices, chunk=len(padded)).iloc[:n].reset_index(drop=True)


class LocalExecutor:
    """Parts one after the other, each sharded over this process's devices."""

    name = "local"

    def __init__(self, devices=None):
        self.devices = devices

    def map(self, parts):
        for p in parts:
            yield p, run_part(p.cell, p.start, p.stop, p.batch, self.devices)

    def close(self):
        pass


class DaskExecutor:
    """Parts as tasks on a Dask distributed cluster; each worker runs ``run_part`` on its own
    devices. ``address`` is a scheduler address (``tcp://host:8786``) or a ``Client``."""

    name = "dask"

    def __init__(self, address, timeout: float = 30):
        try:
            from distributed import Client
        except ImportError:
            raise SweepError("running on a Dask cluster needs dask.distributed: pip install 'omnijax[dask]'") from None
        if isinstance(address, Client):
            self.client, self._own = address, False
        else:
            try:
                self.client, self._own = Client(address, timeout=timeout), True
            except (OSError, TimeoutError, ValueError) as err:
                raise SweepError(f"cannot reach the Dask scheduler at {address!r}: {err}") from None

    def map(self, parts):
        from distributed import as_completed

        tag = uuid.uuid4().hex[:8]
        futures = {self.client.submit(run_part, p.cell, p.start, p.stop, p.batch, pure=False,
                                      key=f"omnijax-{p.name[:-8]}-{tag}"): p for p in parts}
        try:
            for fut in as_completed(futures):
                yield futures[fut], fut.result()
        finally:
            for fut in futures:
                fut.cancel()

    def close(self):
        if self._own:
            self.client.close()


def make_executor(scheduler=None, devices=None):
    """A DaskExecutor for a scheduler address, else a LocalExecutor."""
    return DaskExecutor(scheduler) if scheduler else LocalExecutor(devices)
