"""Draws per runner call, per backend: CPU's measured 1024; on an accelerator, as many as its
memory holds.

CPU: a draw-step costs 3-7 % more at 4096 draws per device than at 1024, and batch 1024 beats
4096 in core.py (benchmarks/README.md, "Draws per call": measured); a larger call also holds more
memory and compacts later.

An accelerator (GPU): its throughput rises with the lanes far past a CPU's, so a call is as large
as its memory allows: ``MEMORY_FRACTION`` of the device's free memory (``Device.memory_stats()``:
``bytes_limit - bytes_in_use``) over the bytes one draw needs (``bytes_per_draw``), a power of two
per device between ``MIN_PER_DEVICE`` and ``MAX_PER_DEVICE``; ``DEFAULT_PER_DEVICE`` where the
device reports no memory. Not yet measured on a GPU (benchmarks/gpu.sh measures draw-steps/s and
peak memory per batch).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from . import perturbations, rollout

CPU_BATCH = 1024  # draws per call on CPU (module docstring: measured)
MEMORY_FRACTION = 0.5  # of an accelerator's free memory: room for the call's inputs, outputs and a second program
MIN_PER_DEVICE, MAX_PER_DEVICE = 1024, 1 << 20  # draws per device per call on an accelerator
DEFAULT_PER_DEVICE = 1 << 16  # where the device reports no memory (memory_stats() None)
# XLA's buffers of the chunk program per draw, over one draw's live state (its Lane and Carry, from
# their shapes). Measured on XLA:CPU: argument + output + temp bytes of ``memory_analysis()`` of
# runner._chunk_fn compiled for 256 and for 2048 draws on one device, the difference per draw, for
# core.py's "all" workload: 8761 B over 2754 (3.2) flying 0.5 s, 23761 over 4554 (5.2) flying 2 s.
# Each disturbance sample (n_dist of them per draw) costs 100 B there against the 12 B the state
# holds (8.3): 8.5 bounds both, so a long flight's call still fits.
BUFFER_FACTOR = 8.5


def state_bytes(sim, cell) -> int:
    """Bytes of one draw's live state in the time loop: its ``rollout.Lane`` and ``Carry`` (from
    their shapes: nothing is computed)."""
    key = perturbations.draw_key(jnp.uint32(0), jnp.uint32(0))
    lane, carry, _ = jax.eval_shape(lambda c, k: rollout.prepare(sim, c, 1.0, k), cell, key)
    return int(sum(np.prod(a.shape, dtype=int) * a.dtype.itemsize for a in jax.tree.leaves((lane, carry))))


def bytes_per_draw(sim, cell) -> int:
    """Device bytes one draw of this cell needs in a call: ``BUFFER_FACTOR`` x ``state_bytes``."""
    return math.ceil(BUFFER_FACTOR * state_bytes(sim, cell))


def free_bytes(device) -> int | None:
    """The device's free memory (bytes) as its allocator reports it; None where it reports none
    (CPU, or a backend without ``memory_stats``)."""
    try:
        stats = device.memory_stats()
    except Exception:  # noqa: BLE001  (unimplemented on this backend)
        return None
    if not stats or "bytes_limit" not in stats:
        return None
    return max(0, int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0)))


def per_device(free: int | None, per_draw: int) -> int:
    """Draws per device per call on an accelerator with ``free`` bytes, ``per_draw`` bytes a draw
    (module docstring): the largest power of two that fits ``MEMORY_FRACTION`` of ``free``, within
    [MIN_PER_DEVICE, MAX_PER_DEVICE]; ``DEFAULT_PER_DEVICE`` where ``free`` is None."""
    if per_draw <= 0:
        raise ValueError(f"bytes per draw must be positive, got {per_draw}")
    if free is None:
        return DEFAULT_PER_DEVICE
    fit = int(MEMORY_FRACTION * free) // per_draw
    return min(MAX_PER_DEVICE, max(MIN_PER_DEVICE, 1 << max(0, fit.bit_length() - 1)))


def draws_per_call(devices, sim, cell) -> int:
    """Draws per runner call on ``devices`` (one backend) for the cell (``sim``, ``cell``): CPU's
    ``CPU_BATCH``; on an accelerator ``per_device`` of the device with the least free memory, times
    the device count."""
    devices = tuple(devices)
    if not devices:
        raise ValueError("no devices to size a call for")
    if devices[0].platform == "cpu":
        return CPU_BATCH
    if sim is None or cell is None:
        raise ValueError(f"sizing a call on {devices[0].platform} needs the cell's Sim and CellInputs "
                         "(its bytes per draw)")
    free = [free_bytes(d) for d in devices]
    least = None if any(f is None for f in free) else min(free)
    return per_device(least, bytes_per_draw(sim, cell)) * len(devices)
