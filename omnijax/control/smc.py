"""Sliding-mode controller (section "Sliding Mode Controller").

s = e_dot + lambda e;  w = x_d'' + lambda (x_d' - x') - b - k tanh(sigma s)  (eq. main-control-eq);
v = G^T (G G^T)^{-1} w. Since G = T G_b with T invertible, that min-norm v equals
G_b^+ T^{-1} w (NOTES point 3), and T^{-1}(w) is the closed-form inverse dynamics, so the
per-step allocation is one (nv, 6) matvec with G_b^+ computed once per draw.

On SO(3) (``attitude: so3``, ``wrench_so3``) the rotational surface is geometric:
s_R = e_w + lambda e_R on the rotation error vector (docs/SO3.md), the translational one unchanged.
"""
from typing import NamedTuple

import jax.numpy as jnp

from .. import frames, plant, quaternion


class SMCGains(NamedTuple):
    lam: jnp.ndarray  # (6,) 1/s, sliding-surface slopes lambda
    k: jnp.ndarray  # (6,) m/s^2 and rad/s^2, robust gains
    sigma: jnp.ndarray  # (6,) boundary-layer sharpness, s/m and s/rad


Gains = SMCGains
ROBUST_GAIN = "k"  # bisection scales k by kappa: the UIF is a ratio of k (NOTES 6)
DEFAULT_GAINS = dict(lam=(2.0, 2.0, 2.0, 4.0, 4.0, 4.0), k=(1.0, 1.0, 1.0, 2.0, 2.0, 2.0), sigma=(10.0,) * 6)
POSITIVE = ("lam", "sigma")


def commanded_acceleration(g: SMCGains, x, ref):
    """x_ddot demanded by eq. (pre-main-control-eq)."""
    xd, xd_dot, xd_ddot = ref
    e = x[0:6] - xd
    s = (x[6:12] - xd_dot) + g.lam * e
    return xd_ddot + g.lam * (xd_dot - x[6:12]) - g.k * jnp.tanh(g.sigma * s)


def wrench(model, cstate, x, ref, dt_c, saturated=False):
    """Body wrench demanded by the SMC, T^{-1}(w)."""
    return cstate, plant.inverse_dynamics(model.nominal, x, commanded_acceleration(model.gains, x, ref))


def init(model):
    return jnp.zeros(0, dtype=model.nominal.m.dtype)


def wrench_so3(model, cstate, x, ref, dt_c, saturated=False):
    """Body wrench of the SMC on x = [p, q, p', omega_B] (docs/SO3.md): force m R_O (a + g e_z)
    with a from eq. (pre-main-control-eq) on the position; moment J alpha + omega x J omega with
    alpha = w_r' - lambda C e_w - k tanh(sigma s_R), s_R = e_w + lambda e_R, so s_R' = -k tanh(sigma s_R)."""
    g, p = model.gains, model.nominal
    xd, xd_dot, xd_ddot = ref
    q, v, w = x[3:7], x[7:10], x[10:13]
    s_p = (v - xd_dot[0:3]) + g.lam[0:3] * (x[0:3] - xd[0:3])
    a = xd_ddot[0:3] + g.lam[0:3] * (xd_dot[0:3] - v) - g.k[0:3] * jnp.tanh(g.sigma[0:3] * s_p)
    r = quaternion.rotation_error(q, w, xd[3:6], xd_dot[3:6], xd_ddot[3:6])
    s_R = r.e_w + g.lam[3:6] * r.e_R
    alpha = r.w_r_dot - g.lam[3:6] * (r.C @ r.e_w) - g.k[3:6] * jnp.tanh(g.sigma[3:6] * s_R)
    force = p.m * (quaternion.R_O(q) @ (a + jnp.array([0.0, 0.0, 1.0], dtype=x.dtype) * p.g))
    return cstate, jnp.concatenate([force, p.J * alpha + frames.cross(w, p.J * w)])
