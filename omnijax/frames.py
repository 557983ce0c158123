"""Rotation matrices (passive, as in the paper) and Z-Y-X Euler kinematics.

``R_O = Rx(phi) Ry(theta) Rz(psi)`` maps an inertial vector into body coordinates (eq. R0).
``omega_B = W(o) o_dot`` (eq. omegaxyz); ``W`` is singular at theta = +-90 deg.
All functions are closed form: no matrix inverse.
"""
import jax.numpy as jnp


def Rx(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[o, z, z], [z, c, s], [z, -s, c]])


def Ry(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[c, z, -s], [z, o, z], [s, z, c]])


def Rz(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[c, s, z], [-s, c, z], [z, z, o]])


def R_O(o):
    """Inertial-to-body rotation, eq. (R0): Rx(phi) Ry(theta) Rz(psi), in closed form."""
    cf, sf = jnp.cos(o[0]), jnp.sin(o[0])
    ct, st = jnp.cos(o[1]), jnp.sin(o[1])
    cp, sp = jnp.cos(o[2]), jnp.sin(o[2])
    return jnp.array(
        [
            [ct * cp, ct * sp, -st],
            [sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct],
            [cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct],
        ]
    )


def W(o):
    """Euler-rate to body-rate map, omega_B = W o_dot, columns [Rx e1 | Rx Ry e2 | R_O e3]."""
    cf, sf = jnp.cos(o[0]), jnp.sin(o[0])
    ct, st = jnp.cos(o[1]), jnp.sin(o[1])
    z, one = jnp.zeros_like(cf), jnp.ones_like(cf)
    return jnp.array([[one, z, -st], [z, cf, sf * ct], [z, -sf, cf * ct]])


def W_inv(o):
    """Closed-form inverse of W (det W = cos theta)."""
    cf, sf = jnp.cos(o[0]), jnp.sin(o[0])
    ct, st = jnp.cos(o[1]), jnp.sin(o[1])
    z, one = jnp.zeros_like(cf), jnp.ones_like(cf)
    return jnp.array([[one, sf * st / ct, cf * st / ct], [z, cf, -sf], [z, sf / ct, cf / ct]])


def W_dot_odot(o, od):
    """dW/dt o_dot: the velocity-product term of alpha_B = W o_ddot + W_dot o_dot (eq. alpha)."""
    cf, sf = jnp.cos(o[0]), jnp.sin(o[0])
    ct, st = jnp.cos(o[1]), jnp.sin(o[1])
    fd, td, pd = od[0], od[1], od[2]
    return jnp.array(
        [
            -ct * td * pd,
            -sf * fd * td + (cf * ct * fd - sf * st * td) * pd,
            -cf * fd * td + (-sf * ct * fd - cf * st * td) * pd,
        ]
    )


def cross(a, b):
    return jnp.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
