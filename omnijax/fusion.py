"""Fusion barriers: a value the step computes once and keeps, instead of every fusion that reads
it computing it again.

XLA:CPU compiles a step into single-output loop fusions and copies a producer into each fusion
that reads it. In the Euler plant's RK4 step (4 stages, 3 sines and 3 cosines each), the
optimized HLO held 104 sines and 108 cosines instead of 12 and 12, and the step cost about three
times its arithmetic. XLA:CPU drops ``lax.optimization_barrier`` before fusion; a conditional on
a traced predicate is a boundary it keeps (its operands and results are buffers). ``kept(fn,
*args)`` evaluates ``fn(*args)`` as the true branch of such a conditional; the predicate has
to be traced, unbatched and true (the rollout's ``CellInputs.barrier``): a false one gives
NaN (``poison``). Outside ``barrier(pred)`` (one draw evaluated eagerly, a test of one
function), ``kept`` is a plain call; so it is where the platform being traced for needs no barriers
(``omnijax.backend``: XLA:CPU only).
"""
from __future__ import annotations

import contextlib
import contextvars

import jax
import jax.numpy as jnp

from . import backend

_PRED: contextvars.ContextVar = contextvars.ContextVar("omnijax_fusion_barrier", default=None)


@contextlib.contextmanager
def barrier(pred):
    """While tracing inside this block, ``kept`` places its values behind conditionals on ``pred``
    (a traced, unbatched bool; None: no barriers)."""
    token = _PRED.set(pred)
    try:
        yield
    finally:
        _PRED.reset(token)


def kept(fn, *args):
    """fn(*args), computed once and kept for every reader (module docstring). The predicate enters
    the conditional as an operand, so a ``kept`` inside ``fn`` uses the branch's own copy of it:
    nothing from the enclosing trace is closed over (``lax.cond`` caches its branches' traces).
    Only the true branch computes ``fn``; the false one returns ``poison`` of its shapes, so the
    program holds one copy of each kept region, not two (and four of a region kept inside
    another): core.py's chunk program lowers to 0.91 MB of StableHLO instead of 1.33, and XLA
    compiles it in ~1.4 s less (docs/performance.md, "Fusion barriers")."""
    pred = _PRED.get()
    if pred is None or not backend.choices().barriers:
        return fn(*args)

    def branch(p, *a):
        with barrier(p):
            return fn(*a)

    def unused(p, *a):
        with barrier(None):  # fn's shapes only: its own kept regions need no conditionals here
            return jax.tree.map(poison, jax.eval_shape(fn, *a))

    return jax.lax.cond(pred, branch, unused, pred, *args)


def poison(v: jax.ShapeDtypeStruct):
    """What a barrier with a false predicate gives for a value of v's shape: NaN (0 for integers and
    booleans; NaN in both parts of a complex pair), so that a rollout run with one fails loudly
    (its draws end non-finite) instead of flying on plausible numbers. The rollout's predicate is always
    true (``rollout.CellInputs.barrier``)."""
    nan = complex(jnp.nan, jnp.nan) if jnp.issubdtype(v.dtype, jnp.complexfloating) else jnp.nan
    fill = nan if jnp.issubdtype(v.dtype, jnp.inexact) else 0
    return jnp.full(v.shape, fill, v.dtype)
