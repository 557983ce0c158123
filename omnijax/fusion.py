"""Fusion barriers: a value the step computes once and keeps, instead of every fusion that reads
it computing it again.

XLA:CPU compiles a step into single-output loop fusions and copies a producer into each fusion
that reads it. In the Euler plant's RK4 step (4 stages, 3 sines and 3 cosines each), the
optimized HLO held 104 sines and 108 cosines instead of 12 and 12, and the step cost about three
times its arithmetic. XLA:CPU drops ``lax.optimization_barrier`` before fusion; a conditional on
a traced predicate is a boundary it keeps (its operands and results are buffers). ``kept(fn,
*args)`` evaluates ``fn(*args)`` as such a conditional, with ``fn`` in both branches, so the
predicate's value never changes a result: it only has to be traced and unbatched (the rollout's
``CellInputs.barrier``). Outside ``barrier(pred)`` (one draw evaluated eagerly, a test of one
function), ``kept`` is a plain call.
"""
from __future__ import annotations

import contextlib
import contextvars

import jax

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
    nothing from the enclosing trace is closed over (``lax.cond`` caches its branches' traces)."""
    pred = _PRED.get()
    if pred is None:
        return fn(*args)

    def branch(p, *a):
        with barrier(p):
            return fn(*a)

    return jax.lax.cond(pred, branch, branch, pred, *args)
