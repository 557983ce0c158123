"""A bounded cache of compiled rollouts, one per static ``Sim``.

Why bounded: each XLA:CPU executable of a rollout holds ~1400 memory mappings of JIT code, and
Linux caps a process at ``vm.max_map_count`` (65530 by default). An unbounded cache (a plain
``lru_cache``, or ``jax.jit`` of a module-level function with a static argument) aborts the
process after ~45 distinct Sims, inside LLVM, with no Python error. Evicting an entry drops the
last reference to its jitted function, which unmaps its code (tests/test_foundation.py).
"""
from __future__ import annotations

import functools
from collections import OrderedDict
from collections.abc import Callable, Hashable

SIZE = 6  # compiled functions kept per cache: ~8.4k memory maps of rollouts, an eighth of the default cap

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


def clear() -> None:
    """Drop every compiled rollout (and jax's own caches), releasing their code."""
    import jax

    for store in _caches:
        store.clear()
    jax.clear_caches()
