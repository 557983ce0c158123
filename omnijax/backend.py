"""What only one compiler needs, chosen per target platform while the program is traced.

Two devices of the hot path were shaped around XLA:CPU and are measured to win only there:

- fusion barriers (``omnijax.fusion.kept``): a conditional per kept value, so that XLA:CPU's
  single-output loop fusions do not each recompute a shared producer (the step's sines: 104
  instead of 12; benchmarks/README.md). XLA:GPU runs each conditional as a control-flow region
  of its own, which splits the step's kernels; it has multi-output fusion instead.
- polynomial sin, cos and atan2 (``omnijax.elementary``, float32): XLA:CPU calls a scalar library
  function per element (1.9-10 ns); XLA:GPU lowers ``jnp``'s to vectorized device intrinsics.
- compaction of a batch's undecided draws (``rollout.compaction_windows``): on XLA:CPU a lane
  costs its arithmetic, so flying only the undecided ones pays (benchmarks/README.md, the
  compaction benchmark). On a GPU a lane that flies idle costs little while the lanes fit the
  device, and each phase is one more copy of the block loop to compile plus a gather and a
  scatter of the carry: off there until measured (benchmarks/compaction.py runs on one).

``choices()`` gives them for the platform being traced for: the one set by ``target(platform)``
around the trace (``compiled.jit`` enters it for the platform a rollout is compiled for; so does
``traced_for``, for a ``jax.export`` to another platform), else jax's default backend. Rows do
not depend on the choice beyond round-off (tests/test_backend.py).
"""
from __future__ import annotations

import contextlib
import contextvars
import functools
from collections.abc import Callable
from typing import NamedTuple


class Choices(NamedTuple):
    """The platform-specific devices of a trace."""

    barriers: bool  # fusion.kept places its values behind conditionals (fusion barriers)
    polynomials: bool  # elementary's float32 sin, cos, atan2 are its polynomials (else jnp's own)
    compaction: bool  # rollout_batch gathers the undecided draws into smaller batches


CHOICES = {"cpu": Choices(barriers=True, polynomials=True, compaction=True)}  # measured (benchmarks/README.md)
OTHER = Choices(barriers=False, polynomials=False, compaction=False)  # XLA:GPU, TPU: none is needed there
_ALIASES = {"cuda": "gpu", "rocm": "gpu"}  # jax.export's platform names -> Device.platform's
_TARGET: contextvars.ContextVar = contextvars.ContextVar("omnijax_target_platform", default=None)


def platform_name(platform: str) -> str:
    """'cpu', 'gpu', 'tpu', ... from a ``Device.platform`` or a ``jax.export`` platform name ('cuda')."""
    if not isinstance(platform, str) or not platform:
        raise ValueError(f"platform must be a non-empty string such as 'cpu', 'gpu' or 'cuda', got {platform!r}")
    p = platform.lower()
    return _ALIASES.get(p, p)


@contextlib.contextmanager
def target(platform: str):
    """While tracing inside this block, ``choices()`` are those of ``platform``."""
    token = _TARGET.set(platform_name(platform))
    try:
        yield
    finally:
        _TARGET.reset(token)


def traced_for(platform: str, fn: Callable) -> Callable:
    """``fn`` that traces with ``platform``'s choices (``jax.jit(traced_for('cuda', f))``)."""

    @functools.wraps(fn)
    def traced(*args, **kwargs):
        with target(platform):
            return fn(*args, **kwargs)

    return traced


def current() -> str:
    """The platform being traced for: ``target``'s, else jax's default backend."""
    platform = _TARGET.get()
    if platform is None:
        import jax

        platform = platform_name(jax.default_backend())
    return platform


def choices(platform: str | None = None) -> Choices:
    """The choices of ``platform`` (None: ``current()``)."""
    return CHOICES.get(current() if platform is None else platform_name(platform), OTHER)
