"""The chunked, vmapped runner: thousands of draws of one cell, on every local device.

Chunks have a fixed shape (the last one padded with rows that stop before their first block),
so one compilation serves a whole cell, and every cell that shares its static ``Sim``. A chunk's
rows are dealt to the devices in turn, so each device gets its share of the real rows. Draw
``i`` always uses the key ``fold_in(PRNGKey(seed), i)``, so rows do not depend on chunk size or
device count, to round-off: each batch shape and device count is its own XLA program, and the
chattering metrics amplify a last-bit difference (docs/montecarlo.md, "The Monte Carlo engine").
"""
from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec as P

from . import compiled, defaults as D, perturbations
from .metrics import DECIDABLE
from .rollout import CellInputs, Sim, rollout_batch


@compiled.cached
def _chunk_fn(sim: Sim, devices: tuple) -> Callable:
    """jit(shard_map(vmap(rollout))) for one static Sim over ``devices``: (cell, kappas (n,) or
    (n, 2), draw indices (n,), seed, quantiles (n, K), bounds (n, len(DECIDABLE)))."""

    def per_device(cell, kappas, idx, seed, quantiles, bounds):
        keys = jax.vmap(lambda i: perturbations.draw_key(seed, i))(idx)
        return rollout_batch(sim, cell, kappas, keys, quantiles, bounds)

    mesh = Mesh(np.array(devices), ("d",))
    fn = jax.shard_map(per_device, mesh=mesh, in_specs=(P(), P("d"), P("d"), P(), P("d"), P("d")), out_specs=P("d"),
                       check_vma=False)
    return compiled.jit(fn, devices[0].platform)


# Draws per runner call, per backend. CPU: a draw-step costs 3-7 % more at 4096 draws per device
# than at 1024, and batch 1024 beats 4096 in core.py (docs/performance.md, "Draws per call":
# measured); a larger call also holds more memory and compacts later. Other backends (GPU) get the whole part in
# one call: an accelerator's throughput keeps rising with the lanes far past a CPU's, and a part
# fits its memory (the chunk program's buffers grow by about 650 bytes per draw). Not yet
# measured on a GPU.
BATCH = {"cpu": 1024}


def batch_size(devices=None) -> int | None:
    """Draws per runner call on these devices' backend (``BATCH``); None: no cap (the whole part)."""
    devices = local_devices() if devices is None else tuple(devices)
    return BATCH.get(devices[0].platform)


STOP = -1e30  # the early-stopping bound of a padding row: every lower bound exceeds it


def _padded(a, start: int, size: int, fill=None) -> np.ndarray:
    """Rows start..start+size of a, the last chunk padded (fixed shape) with copies of its last row,
    or with ``fill``."""
    part = a[start:start + size]
    pad = np.repeat(part[-1:], size - len(part), axis=0)
    return np.concatenate([part, pad if fill is None else np.full_like(pad, fill)])


def _spread(size: int, nd: int) -> np.ndarray:
    """The order of a chunk's rows that deals them to the devices in turn (device d gets rows d,
    d + nd, ...): real rows and padding are shared evenly, so no device waits on a fuller one."""
    return np.arange(size).reshape(size // nd, nd).T.reshape(-1)


def local_devices(n: int | None = None) -> tuple:
    devs = jax.local_devices()
    return tuple(devs if n is None else devs[:n])


def run_draws(sim: Sim, cell: CellInputs, seed: int, draws, kappa=D.KAPPA, chunk: int = 1024, devices=None,
              on_chunk: Callable | None = None, quantiles=None, bounds=None) -> dict:
    """Run draws (global indices) of one cell; returns {column: np.ndarray} with one entry per draw.

    ``kappa`` is a scalar, one value per draw (n,), or [kappa_t, kappa_r] per draw (n, 2);
    ``quantiles`` (n, K) fixes each kind's magnitude at that quantile (NaN: random; K =
    len(perturbations.NAMES)); ``bounds`` (C,) or (n, C), C = len(DECIDABLE), are upper
    bounds on those columns past which a draw stops early (its other columns then unfinished: for
    pass/fail probes; None: inf, a draw stops only when it has failed, which changes nothing);
    ``chunk`` is rounded up to a multiple of the device count;
    ``on_chunk(done, total)`` is called after each chunk (progress)."""
    devices = local_devices() if devices is None else tuple(devices)
    draws = np.asarray(draws, dtype=np.int64)
    n = len(draws)
    if n == 0:
        raise ValueError("no draws to run")
    kappa = np.asarray(kappa, dtype=np.float64)
    kappas = np.broadcast_to(kappa, (n, 2) if kappa.ndim == 2 else (n,))
    K = len(perturbations.NAMES)
    quantiles = np.full((n, K), np.nan) if quantiles is None else np.broadcast_to(np.asarray(quantiles, float), (n, K))
    C = len(DECIDABLE)
    bounds = np.full((n, C), np.inf) if bounds is None else np.broadcast_to(np.asarray(bounds, float), (n, C))
    nd = len(devices)
    size = -(-min(chunk, n) // nd) * nd
    fn = _chunk_fn(sim, devices)
    f = cell.nominal.m.dtype
    order = _spread(size, nd)
    back = np.argsort(order)
    parts = []
    for start in range(0, n, size):
        pad = size - len(draws[start:start + size])
        idx, kap, qs = (_padded(a, start, size)[order] for a in (draws, kappas, quantiles))
        bs = _padded(bounds, start, size, fill=STOP)[order]  # padding rows stop before their first block
        out = fn(cell, jnp.asarray(kap, f), jnp.asarray(idx, jnp.uint32), jnp.uint32(seed), jnp.asarray(qs, f),
                 jnp.asarray(bs, f))
        out = jax.tree.map(lambda a, n=size - pad: np.asarray(a)[back][:n], out)
        parts.append(out)
        if on_chunk is not None:
            on_chunk(min(start + size, n), n)
    metrics = {k: np.concatenate([p[0][k] for p in parts]) for k in parts[0][0]}
    sampled = {k: np.concatenate([p[1][k] for p in parts]) for k in parts[0][1]}
    return {"draw": draws, **metrics, **sampled}
