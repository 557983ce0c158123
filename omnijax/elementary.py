"""sin, cos and atan2 for the hot path, in closed form that vectorizes.

XLA:CPU lowers ``jnp.sin``, ``jnp.cos`` and ``jnp.arctan2`` to one scalar library call per element;
on a 2-core AVX2 EPYC (``docs/performance.md``, "Scalar library calls and YNNPACK") a float32
sine costs 1.9 ns, a cosine 2.1 ns and an atan2 10 ns per element, against 0.075 ns for a
multiply-add, and the step evaluates ~45 sines, ~45 cosines and 4 atan2 per draw. In float32 the functions here are
Cody-Waite reduction and Cephes' minimax polynomials (``sinf``, ``cosf``, ``atanf``; Moshier,
*Methods and Programs for Mathematical Functions*, 1989), written with ``jnp`` arithmetic and
selects so XLA vectorizes them: a sine and its cosine together cost 0.8 ns per element.
Error (``tests/test_elementary.py``, against float64 NumPy): sin and cos within 1.2e-7 for
|x| <= 8192 rad (one ulp of 1), atan2 within 3 ulp of the result (measured: 9.2e-8, 2.9 ulp).

In float64 they are ``jnp``'s own, as the 1e-12 agreement with ``benchmarks/numpy_reference.py``
was measured with, and so they are on every platform but XLA:CPU (``omnijax.backend``: XLA:GPU
has vectorized intrinsics); the choice is made when tracing, from the dtype and the platform.
"""
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import backend

# pi/2 = DP1 + DP2 + DP3, DP1 and DP2 with few significant bits, so j * DP1 and j * DP2 are exact
# for |j| < 2^13 (Cephes' sinf reduction, doubled).
_DP1, _DP2, _DP3 = np.float32(1.5703125), np.float32(4.837512969970703125e-4), np.float32(7.54978995489188216e-8)
_TWO_OVER_PI = np.float32(2.0 / np.pi)
_S1, _S2, _S3 = np.float32(-1.6666654611e-1), np.float32(8.3321608736e-3), np.float32(-1.9515295891e-4)
_C1, _C2, _C3 = np.float32(4.166664568298827e-2), np.float32(-1.388731625493765e-3), np.float32(2.443315711809948e-5)
_A1, _A2, _A3, _A4 = (np.float32(8.05374449538e-2), np.float32(-1.38776856032e-1), np.float32(1.99777106478e-1),
                      np.float32(-3.33329491539e-1))
_TAN_PI_8 = np.float32(0.4142135623730950)
_PI, _PI_2, _PI_4 = np.float32(np.pi), np.float32(np.pi / 2), np.float32(np.pi / 4)
_ONE, _HALF = np.float32(1.0), np.float32(0.5)


def _fast(x) -> bool:
    return jnp.result_type(x) == jnp.float32 and backend.choices().polynomials


def sincos(x):
    """(sin x, cos x). float32: x = j pi/2 + r with |r| <= pi/4, one sine and one cosine
    polynomial in r, the quadrant j mod 4 choosing and signing them. Written in ``lax`` (the
    operands are float32 arrays here): the same program as ``jnp``'s operators, each of which is
    a small jitted function to trace, 1,825 of a rollout's 4,824 (docs/performance.md, "Tracing")."""
    x = jnp.asarray(x)
    if not _fast(x):
        return jnp.sin(x), jnp.cos(x)
    mul, add, sub, sel = lax.mul, lax.add, lax.sub, lax.select
    j = lax.round(mul(x, _TWO_OVER_PI), lax.RoundingMethod.TO_NEAREST_EVEN)
    r = sub(sub(sub(x, mul(j, _DP1)), mul(j, _DP2)), mul(j, _DP3))
    z = mul(r, r)
    s = add(r, mul(mul(r, z), add(_S1, mul(z, add(_S2, mul(z, _S3))))))
    c = add(sub(_ONE, mul(_HALF, z)), mul(mul(z, z), add(_C1, mul(z, add(_C2, mul(z, _C3))))))
    q = lax.bitwise_and(lax.convert_element_type(j, np.int32), np.int32(3))  # -1 & 3 = 3: the quadrant of x
    swap = lax.eq(lax.bitwise_and(q, np.int32(1)), np.int32(1))
    sin, cos = sel(swap, c, s), sel(swap, s, c)
    sin = sel(lax.ge(q, np.int32(2)), lax.neg(sin), sin)
    cos = sel(lax.bitwise_or(lax.eq(q, np.int32(1)), lax.eq(q, np.int32(2))), lax.neg(cos), cos)
    return sin, cos


def expi(x):
    """e^{ix} = cos x + i sin x (``sincos``) as one complex value: what a ``fusion.kept`` region
    returns for an angle whose sine and cosine are both read, so that XLA's one fusion per kept
    value evaluates the polynomials once for both (``frames.trig``, ``plant.servo_trig``)."""
    s, c = sincos(x)
    return pair(c, s)


def pair(a, b):
    """a + i b: two real values of one shape as one complex value, so that a ``fusion.kept``
    region computes them in one fusion (``expi``; ``actuators.stages``)."""
    return jax.lax.complex(a, b)


def parts(z):
    """(a, b) of z = ``pair(a, b)``; (cos x, sin x) of z = ``expi(x)``."""
    return jnp.real(z), jnp.imag(z)


def sin(x):
    """sin x (``sincos``)."""
    return sincos(x)[0]


def cos(x):
    """cos x (``sincos``)."""
    return sincos(x)[1]


def atan2(y, x):
    """The angle of (x, y) in [-pi, pi], as ``jnp.arctan2``. float32: t = min(|x|, |y|) /
    max(|x|, |y|) in [0, 1], reduced to |t'| <= tan(pi/8) about pi/4, Cephes' atanf polynomial,
    then the octant and the signs restored; atan2(0, 0) = 0 and atan2(+-0, -x) = +-pi as NumPy."""
    y, x = jnp.asarray(y), jnp.asarray(x)
    if not (_fast(y) and _fast(x)):
        return jnp.arctan2(y, x)
    ax, ay = jnp.abs(x), jnp.abs(y)
    lo, hi = jnp.minimum(ax, ay), jnp.maximum(ax, ay)
    t = lo / jnp.where(hi > 0, hi, 1.0)
    big = t > _TAN_PI_8
    t = jnp.where(big, (t - 1.0) / (t + 1.0), t)
    z = t * t
    a = t + t * z * (_A4 + z * (_A3 + z * (_A2 + z * _A1)))
    a = jnp.where(big, a + _PI_4, a)
    a = jnp.where(ay > ax, _PI_2 - a, a)
    a = jnp.where(jnp.signbit(x), _PI - a, a)
    return jnp.where(jnp.signbit(y), -a, a)
