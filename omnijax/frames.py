"""Rotation matrices (passive, as in the paper) and Z-Y-X Euler kinematics.

``R_O = Rx(phi) Ry(theta) Rz(psi)`` maps an inertial vector into body coordinates (eq. R0).
``omega_B = W(o) o_dot`` (eq. omegaxyz); ``W`` is singular at theta = +-90 deg.
All functions are closed form: no matrix inverse.
"""
from typing import NamedTuple

import jax.numpy as jnp

from . import elementary, fusion


def Rx(a):
    s, c = elementary.sincos(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[o, z, z], [z, c, s], [z, -s, c]])


def Ry(a):
    s, c = elementary.sincos(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[c, z, -s], [z, o, z], [s, z, c]])


def Rz(a):
    s, c = elementary.sincos(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[c, s, z], [-s, c, z], [z, z, o]])


class Trig(NamedTuple):
    """The sines and cosines of o = (phi, theta, psi), and 1 / cos theta: what R_O, W, W^-1 and
    W_dot o_dot are built from. ``trig(o)`` computes them once for all four."""

    cf: jnp.ndarray
    sf: jnp.ndarray
    ct: jnp.ndarray
    st: jnp.ndarray
    cp: jnp.ndarray
    sp: jnp.ndarray
    sec_t: jnp.ndarray  # 1 / cos theta


def _trig(o):
    s, c = elementary.sincos(o)
    return Trig(c[0], s[0], c[1], s[1], c[2], s[2], 1.0 / c[1])


def trig(o) -> Trig:
    """``Trig`` of the Euler angles o (3,), kept (``fusion.kept``): computed once, however many
    matrices read it. A ``Trig`` is returned as it is."""
    return o if isinstance(o, Trig) else fusion.kept(_trig, o)


def R_O(o):
    """Inertial-to-body rotation, eq. (R0): Rx(phi) Ry(theta) Rz(psi), in closed form; o: the angles
    (3,) or their ``Trig``."""
    cf, sf, ct, st, cp, sp, _ = trig(o)
    return jnp.array(
        [
            [ct * cp, ct * sp, -st],
            [sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct],
            [cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct],
        ]
    )


def W(o):
    """Euler-rate to body-rate map, omega_B = W o_dot, columns [Rx e1 | Rx Ry e2 | R_O e3]."""
    cf, sf, ct, st = trig(o)[:4]
    z, one = jnp.zeros_like(cf), jnp.ones_like(cf)
    return jnp.array([[one, z, -st], [z, cf, sf * ct], [z, -sf, cf * ct]])


def W_inv(o):
    """Closed-form inverse of W (det W = cos theta)."""
    tr = trig(o)
    cf, sf, st, sec = tr.cf, tr.sf, tr.st, tr.sec_t
    z, one = jnp.zeros_like(cf), jnp.ones_like(cf)
    return jnp.array([[one, sf * st * sec, cf * st * sec], [z, cf, -sf], [z, sf * sec, cf * sec]])


def W_dot_odot(o, od):
    """dW/dt o_dot: the velocity-product term of alpha_B = W o_ddot + W_dot o_dot (eq. alpha)."""
    cf, sf, ct, st = trig(o)[:4]
    fd, td, pd = od[0], od[1], od[2]
    return jnp.array(
        [
            -ct * td * pd,
            -sf * fd * td + (cf * ct * fd - sf * st * td) * pd,
            -cf * fd * td + (-sf * ct * fd - cf * st * td) * pd,
        ]
    )


def mv(M, v):
    """M v for a small M (r, c) and v (c,), as sums of columns times components: under vmap one
    loop fusion that computes M's entries in place, where ``@`` is a batched dot reading M from memory."""
    return sum(M[:, j] * v[j] for j in range(v.shape[0]))


def mtv(M, v):
    """M^T v, as ``mv`` (rows of M times components)."""
    return sum(M[i] * v[i] for i in range(v.shape[0]))


def cross(a, b):
    return jnp.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
