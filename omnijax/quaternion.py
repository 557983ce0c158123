"""Unit quaternions for the full-orientation attitude option (``attitude: so3``, issue 16).

q = [q_w, q_x, q_y, q_z] rotates body vectors into inertial ones: R(q) = R_O^T (eq. R0 is
passive, inertial to body). With the paper's Z-Y-X angles, q = q_z(psi) q_y(theta) q_x(phi)
(Hamilton products of the elementary rotations), so R(q(o)) = R_O(o)^T at every angle.
Kinematics: q' = q (x) [0, omega_B] / 2, with omega_B the body rate: no singularity anywhere.
"""
from typing import NamedTuple

import jax.numpy as jnp

from . import frames


def multiply(a, b):
    """The Hamilton product a (x) b."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return jnp.stack([aw * bw - ax * bx - ay * by - az * bz,
                      aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw])


def conjugate(q):
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def from_euler(o):
    """q of the Z-Y-X angles o = (phi, theta, psi): R(q) = R_O(o)^T."""
    h = 0.5 * o
    cf, sf = jnp.cos(h[0]), jnp.sin(h[0])
    ct, st = jnp.cos(h[1]), jnp.sin(h[1])
    cp, sp = jnp.cos(h[2]), jnp.sin(h[2])
    return jnp.stack([cp * ct * cf + sp * st * sf,
                      cp * ct * sf - sp * st * cf,
                      cp * st * cf + sp * ct * sf,
                      sp * ct * cf - cp * st * sf])


def to_euler(q):
    """(phi, theta, psi) of q, each in (-pi, pi] (theta in [-pi/2, pi/2]); only for output: at
    theta = +-90 deg phi and psi are not separately defined."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    phi = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    psi = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jnp.stack([phi, theta, psi])


def R_O(q):
    """Inertial-to-body rotation R(q)^T (the paper's R_O), in closed form."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)],
        [2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)],
        [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)],
    ])


def rate(q, omega_B):
    """q' = q (x) [0, omega_B] / 2."""
    return 0.5 * multiply(q, jnp.concatenate([jnp.zeros(1, q.dtype), omega_B]))


def normalize(q):
    return q / jnp.sqrt(jnp.sum(q * q))


def angle(q, q_d):
    """The rotation angle between two attitudes (rad, in [0, pi]): 2 atan2(|v|, |w|) of
    q_d^* (x) q, accurate near zero (where arccos of the trace is not)."""
    e = multiply(conjugate(q_d), q)
    return 2.0 * jnp.arctan2(jnp.sqrt(jnp.sum(e[1:] * e[1:])), jnp.abs(e[0]))


def desired(o_d, o_d_dot, o_d_ddot):
    """The reference attitude as (R_O(o_d), omega_d, omega_d'): the paper's Z-Y-X reference
    angles give a smooth body-frame reference at every angle, omega_d = W(o_d) o_d' and
    omega_d' = W(o_d) o_d'' + W'(o_d) o_d' (eq. alpha); only W^{-1} is singular, and it is not used."""
    o_d = frames.trig(o_d)
    Wd = frames.W(o_d)
    return frames.R_O(o_d), Wd @ o_d_dot, Wd @ o_d_ddot + frames.W_dot_odot(o_d, o_d_dot)


class RotationError(NamedTuple):
    """The attitude tracking error on SO(3) (Lee, Leok and McClamroch 2010, eqs. 10-11; docs/SO3.md)."""

    E: jnp.ndarray  # (3, 3) R^T R_d, the reference attitude seen from the body
    e_R: jnp.ndarray  # (3,) rotation error vector (R_d^T R - R^T R_d)^v / 2
    e_w: jnp.ndarray  # (3,) rad/s, body-rate error omega_B - E omega_d
    w_r: jnp.ndarray  # (3,) rad/s, E omega_d: the reference rate in body axes
    w_r_dot: jnp.ndarray  # (3,) rad/s^2, d/dt (E omega_d) = -omega_B x E omega_d + E omega_d'
    C: jnp.ndarray  # (3, 3) (tr(E) I - E) / 2, so that e_R' = C e_w


def rotation_error(q, omega_B, o_d, o_d_dot, o_d_ddot) -> RotationError:
    """The rotation error of attitude q at body rate omega_B against the Z-Y-X reference."""
    Rd_O, w_d, w_d_dot = desired(o_d, o_d_dot, o_d_ddot)
    E = R_O(q) @ Rd_O.T
    S = E.T - E
    e_R = 0.5 * jnp.stack([S[2, 1], S[0, 2], S[1, 0]])
    w_r = E @ w_d
    C = 0.5 * (jnp.trace(E) * jnp.eye(3, dtype=q.dtype) - E)
    return RotationError(E, e_R, omega_B - w_r, w_r, E @ w_d_dot - frames.cross(omega_B, w_r), C)
