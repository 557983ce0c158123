"""jax.random's draws for many keys at once, bit for bit, in few hashes.

Every ``jax.random`` call (``fold_in``, ``split``, ``uniform``, ...) is one threefry-2x32 hash in
the compiled program, and XLA:CPU compiles each into a loop of its own: about a tenth of a second
of compile time per call. The hash is elementwise in its keys and counters, so the calls of one
level of a key derivation (all the ``fold_in`` of a draw's kinds, then all their ``split``, then
all their random bits) can be one hash over the concatenated keys and counters
(``jax.extend.random.threefry2x32_p``), with the values the separate calls give. Those are the
calls' definitions in jax's partitionable threefry (its default, ``jax_threefry_partitionable``):

- ``fold_in(key, d)``: hash(key, counter (0, d));
- ``split(key, n)[j]``: hash(key, counter (0, j));
- ``random_bits(key, 32, (n,))[j]``: xor of hash(key, (0, j))'s two words; 64 bits: the two words;
- ``uniform`` from those bits as ``jax.random.uniform`` makes it (mantissa bits under the exponent
  of 1.0, minus 1, scaled to [lo, hi)).

A hash is given as (keys (..., 2), counters (...)) pairs: ``hash_many`` hashes several at once.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.random import threefry2x32_p


def hash_many(*pairs) -> list:
    """[(bits1, bits2)] of each (keys (..., 2) uint32, counters (...) uint32 or int) pair: the
    threefry-2x32 hash of key with counter (0, c), all pairs in one hash."""
    shapes = [np.broadcast_shapes(k.shape[:-1], np.shape(c)) for k, c in pairs]
    flat = [(jnp.broadcast_to(k, s + (2,)).reshape(-1, 2), jnp.broadcast_to(jnp.asarray(c, jnp.uint32), s).reshape(-1))
            for (k, c), s in zip(pairs, shapes)]
    keys = jnp.concatenate([k for k, _ in flat])
    lo = jnp.concatenate([c for _, c in flat])
    b1, b2 = threefry2x32_p.bind(keys[:, 0], keys[:, 1], jnp.zeros_like(lo), lo)
    out, start = [], 0
    for s in shapes:
        n = math.prod(s)
        out.append((b1[start:start + n].reshape(s), b2[start:start + n].reshape(s)))
        start += n
    return out


def as_key(bits) -> jnp.ndarray:
    """A key (..., 2) from a hash's two words (bits1, bits2): ``fold_in`` and ``split`` give keys."""
    return jnp.stack(bits, axis=-1)


def uniform(bits, dtype, lo=0.0, hi=1.0) -> jnp.ndarray:
    """``jax.random.uniform`` in [lo, hi) from a random-bits hash (bits1, bits2) of its key and counters."""
    dtype = jnp.dtype(dtype)
    finfo = jnp.finfo(dtype)
    if finfo.bits == 64:
        u = jnp.uint64
        raw = (bits[0].astype(u) << u(32)) | bits[1].astype(u)
    elif finfo.bits == 32:
        u = jnp.uint32
        raw = bits[0] ^ bits[1]
    else:
        raise TypeError(f"threefry.uniform: a 32- or 64-bit float, got {dtype}")
    one = np.array(1.0, dtype).view(np.dtype(u))
    floats = jax.lax.bitcast_convert_type((raw >> u(finfo.bits - finfo.nmant)) | u(one), dtype) - jnp.array(1.0, dtype)
    lo, hi = jnp.asarray(lo, dtype), jnp.asarray(hi, dtype)
    return jnp.maximum(lo, floats * (hi - lo) + lo)


def normal(bits, dtype) -> jnp.ndarray:
    """``jax.random.normal`` from a random-bits hash of its key and counters: sqrt(2) erfinv(u),
    u uniform in (-1, 1)."""
    dtype = jnp.dtype(dtype)
    lo = np.nextafter(np.array(-1.0, dtype), np.array(0.0, dtype), dtype=dtype)
    return jnp.array(np.sqrt(2), dtype) * jax.lax.erf_inv(uniform(bits, dtype, lo, 1.0))
