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
import numpy as np
from jax.sharding import Mesh, PartitionSpec as P

from . import cache, chunks, compiled, control, defaults as D, executables, metrics, perturbations
from .configs import Configuration
from .metrics import DECIDABLE
from .rollout import CellInputs, Sim, compaction_windows, rollout_batch, span, structure


@compiled.cached
def _program(sim: Sim, devices: tuple) -> Callable:
    """jit(shard_map(vmap(rollout))) for one static Sim (``rollout.structure``) over ``devices``:
    (cell, kappas (n,) or (n, 2), draw indices (n,), seed, quantiles (n, K), bounds (n, len(DECIDABLE)))."""
    cache.ensure()

    def per_device(cell, kappas, idx, seed, quantiles, bounds):
        keys = jax.vmap(lambda i: perturbations.draw_key(seed, i))(idx)
        return rollout_batch(sim, cell, kappas, keys, quantiles, bounds)

    mesh = Mesh(np.array(devices), ("d",))
    fn = jax.shard_map(per_device, mesh=mesh, in_specs=(P(), P("d"), P("d"), P(), P("d"), P("d")), out_specs=P("d"),
                       check_vma=False)
    return kept(fn, sim, devices)


def kept(fn: Callable, sim: Sim, devices: tuple, what: str = "chunk") -> executables.Program:
    """``compiled.jit(fn)`` for ``devices``, its executables kept on disk (``omnijax.executables``)
    under ``what``, ``sim`` (static), the devices and the compile options."""
    platform = devices[0].platform
    static = repr((what, sim, [(d.platform, d.id, d.device_kind) for d in devices], compiled.options(platform)))
    own = own_code if type(sim.cfg) is Configuration else lambda: False  # a subclass may bring methods
    return executables.Program(compiled.jit(fn, platform), static, devices, own)


def own_code() -> bool:
    """Whether a rollout runs omnijax's code alone: no registered metric, perturbation kind or
    controller from elsewhere (``executables``: the key covers omnijax's source only)."""
    return (not metrics.EXTRA and perturbations.NAMES == perturbations.BUILT_IN
            and control.CONTROLLERS == control.BUILT_IN)


def _chunk_fn(sim: Sim, devices: tuple) -> Callable:
    """The chunk function of ``sim`` over ``devices``: the program of its structure
    (``rollout.structure``), so that Sims that differ only in their numbers share it. The cell
    passed must carry the Sim's numbers (``with_span``)."""
    return _program(structure(sim), tuple(devices))


def program(sim: Sim, devices=None) -> Callable:
    """The program that ``run_draws(sim, ..., devices=devices)`` flies (``_chunk_fn``; None: every local device)."""
    return _chunk_fn(sim, local_devices() if devices is None else tuple(devices))


def with_span(sim: Sim, cell: CellInputs) -> CellInputs:
    """The cell with ``sim``'s numbers as its traced span (``rollout.Span``)."""
    return cell._replace(span=span(sim, cell.nominal.m.dtype))


_chunk_fn.cache_clear = _program.cache_clear


def batch_size(devices=None, sim: Sim | None = None, cell: CellInputs | None = None) -> int:
    """Draws per runner call on these devices' backend for this cell (``chunks.draws_per_call``)."""
    devices = local_devices() if devices is None else tuple(devices)
    return chunks.draws_per_call(devices, sim, cell)


def free_lanes(chunk: int, devices=None) -> int:
    """Draws a call of ``chunk`` draws flies at the cost of one: its smallest compaction window over
    the devices (``rollout.compaction_windows``: fewer undecided draws than that still fly that many
    lanes), or the whole chunk where it does not compact."""
    nd = len(local_devices() if devices is None else devices)
    per = -(-chunk // nd)
    return nd * min(compaction_windows(per) or (per,))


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
    ``chunk`` is rounded up to a multiple of the device count, and every call flies a whole chunk
    (fewer draws are padded with rows that stop before their first block), so that one program
    serves every call of a structure; ``on_chunk(done, total)`` is called after each chunk (progress)."""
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
    size = -(-chunk // nd) * nd
    fn = _chunk_fn(sim, devices)
    cell = with_span(sim, cell)
    f = cell.nominal.m.dtype
    order = _spread(size, nd)
    back = np.argsort(order)
    parts = []
    for start in range(0, n, size):
        pad = size - len(draws[start:start + size])
        idx, kap, qs = (_padded(a, start, size)[order] for a in (draws, kappas, quantiles))
        bs = _padded(bounds, start, size, fill=STOP)[order]  # padding rows stop before their first block
        # host arrays: jit deals their rows to the devices directly (a device array is sliced by a program of its own)
        h = np.dtype(f)
        out = fn(cell, np.asarray(kap, h), np.asarray(idx, np.uint32), np.uint32(seed), np.asarray(qs, h),
                 np.asarray(bs, h))
        out = jax.tree.map(lambda a, n=size - pad: np.asarray(a)[back][:n], out)
        parts.append(out)
        if on_chunk is not None:
            on_chunk(min(start + size, n), n)
    metrics = {k: np.concatenate([p[0][k] for p in parts]) for k in parts[0][0]}
    sampled = {k: np.concatenate([p[1][k] for p in parts]) for k in parts[0][1]}
    return {"draw": draws, **metrics, **sampled}


def warm(sim: Sim, cell: CellInputs, chunk: int, devices=None, vector: bool = False) -> None:
    """Compile (or load from the persistent cache) the program that ``run_draws(sim, cell, ...,
    chunk=chunk, devices=devices)`` flies, through jit's own cache, without flying: one call on
    placeholder draws whose ``Span`` says 0 steps, so that the draws are prepared and no block
    runs. The sweep runner calls it ahead, on spare threads, while other parts fly.
    ``vector``: the calls' kappa is [kappa_t, kappa_r]."""
    devices = local_devices() if devices is None else tuple(devices)
    size = -(-chunk // len(devices)) * len(devices)
    f = np.dtype(cell.nominal.m.dtype)
    C, K = len(DECIDABLE), len(perturbations.NAMES)
    kap = np.ones((size, 2) if vector else size, f)
    jax.block_until_ready(_chunk_fn(sim, devices)(with_span(sim._replace(n_steps=0), cell), kap,
                                                  np.zeros(size, np.uint32), np.uint32(0),
                                                  np.full((size, K), np.nan, f), np.full((size, C), np.inf, f)))
