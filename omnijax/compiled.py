"""A bounded cache of compiled rollouts, one per static ``Sim``.

Why bounded: each XLA:CPU executable of a rollout holds ~1400 memory mappings of JIT code, and
Linux caps a process at ``vm.max_map_count`` (65530 by default). An unbounded cache (a plain
``lru_cache``, or ``jax.jit`` of a module-level function with a static argument) aborts the
process after ~45 distinct Sims, inside LLVM, with no Python error. Evicting an entry drops the
last reference to its jitted function, which unmaps its code (tests/test_foundation.py).

``options(platform)``: the XLA options every rollout is compiled with (``jax.jit(...,
compiler_options=...)``, so nothing else in the process is affected).
"""
from __future__ import annotations

import functools
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable

SIZE = 6  # compiled functions kept per cache: ~8.4k memory maps of rollouts, an eighth of the default cap

# XLA:CPU hands the step's small batched matvecs and 3-term sums to YNNPACK (``ynn_fusion``), one
# library call each per step; its own loop emitters do them ~10 % faster for the whole step (no lag)
# and ~13 % with every kind on (docs/performance.md, "Scalar library calls and YNNPACK"). An empty list turns them off.
CPU_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}
# A rollout kept as an executable compiles with this too (``omnijax.executables``): XLA's default,
# named, so that jax's cache keys it apart from plain jit calls, which leave that key empty.
APART = {"xla_cpu_enable_fast_math": False}

_caches: list[OrderedDict] = []


def cached(build: Callable) -> Callable:
    """Decorator: ``build(*static_args)`` -> a jitted function, memoised on the (hashable)
    arguments, keeping the ``SIZE`` most recently used."""
    store: OrderedDict = OrderedDict()
    _caches.append(store)

    @functools.wraps(build)
    def get(*key: Hashable):
        if key in store:
            store.move_to_end(key)
            return store[key]
        fn = store[key] = build(*key)
        while len(store) > SIZE:
            store.popitem(last=False)
        return fn

    get.cache_clear = store.clear
    return get


def options(platform: str) -> dict:
    """XLA compiler options of a rollout compiled for ``platform`` ('cpu', 'gpu', ...): none
    where this jax or its XLA does not know them (checked once, on a one-op program)."""
    if platform != "cpu":
        return {}
    _known(tuple(CPU_OPTIONS.items()) + tuple(APART.items()))  # one probe for both, where both are known
    return dict(CPU_OPTIONS) if _known(tuple(CPU_OPTIONS.items())) else {}


def known(opts: dict) -> bool:
    """Whether this jax and its XLA compile with these options (checked once, on a one-op program)."""
    return _known(tuple(opts.items()))


_KNOWN: dict = {}  # (option, value) -> whether XLA compiles with it
_PROBING = threading.Lock()  # the compile threads ask at once: one probe, not one per thread


def _known(items: tuple) -> bool:
    """Whether XLA compiles with every (option, value) of ``items``: those not yet probed, in one
    one-op compile; one at a time where that fails."""
    with _PROBING:
        todo = tuple(i for i in items if i not in _KNOWN)
        if todo and len(todo) > 1 and _compiles(todo):
            _KNOWN.update(dict.fromkeys(todo, True))
        for i in todo:
            if i not in _KNOWN:
                _KNOWN[i] = _compiles((i,))
        return all(_KNOWN[i] for i in items)


def _compiles(items: tuple) -> bool:
    import jax
    import numpy as np

    try:
        jax.jit(lambda x: x + 1, compiler_options=dict(items)).lower(np.float32(0)).compile()
    except Exception:  # noqa: BLE001  (an older jax without compiler_options, or an unknown option)
        return False
    return True


def jit(fn: Callable, platform: str) -> Callable:
    """``jax.jit(fn)`` with ``options(platform)`` (only where there are any), traced with
    ``platform``'s choices (``backend.traced_for``)."""
    import jax

    from . import backend

    fn, opts = backend.traced_for(platform, fn), options(platform)
    return jax.jit(fn, compiler_options=opts) if opts else jax.jit(fn)


def clear() -> None:
    """Drop every compiled rollout (and jax's own caches), releasing their code."""
    import jax

    for store in _caches:
        store.clear()
    jax.clear_caches()
