"""jax's float64 mode, scoped: no library call changes jax's global configuration.

A float64 cell (``sim.dtype: float64``), the feasibility maps and the MuJoCo checks run inside
``x64()``, which switches jax's x64 mode on for the current thread and restores it on exit.
``array(value, dtype)`` makes a cell's arrays of its dtype on the host.
"""
from __future__ import annotations

import contextlib
import functools

import jax
import jax.numpy as jnp
import numpy as np


def x64(on: bool = True):
    """A context manager: jax's x64 mode ``on`` in this thread, restored on exit
    (``jax.enable_x64``; ``jax.experimental.enable_x64`` before it existed, e.g. jax 0.6)."""
    scope = getattr(jax, "enable_x64", None)
    if scope is None:
        from jax.experimental import enable_x64 as scope
    return scope(on)


def scope(dtype: str):
    """The context of a cell of ``dtype`` ('float32' | 'float64'): x64 on for float64, else
    jax's mode as the caller has it (float32 arrays are float32 either way)."""
    return x64(True) if dtype == "float64" else contextlib.nullcontext()


def require_x64(what: str) -> None:
    """Raise when float64 arrays would silently become float32 (x64 mode off here)."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError(f"{what} needs jax's float64 mode: call it inside `with omnijax.precision.x64():` "
                           "(engine.run_chunk and omnijax simulate do), or enable it for the whole program "
                           "with jax.config.update('jax_enable_x64', True)")


def float64(fn):
    """Decorator: ``fn`` runs inside ``x64()`` (a float64 tool's entry point)."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with x64():
            return fn(*args, **kwargs)

    return wrapped


def array(value, dtype):
    """``value`` (a number, a list or an array) as a jax array of ``dtype``, converted on the host:
    numpy rounds as XLA's conversion does, and no conversion program is compiled (``jnp.asarray``
    of a Python number compiles one per shape and dtype: 10-140 ms each on the 2-core EPYC, every process)."""
    return jnp.asarray(np.asarray(value, dtype=np.dtype(dtype)), dtype)
