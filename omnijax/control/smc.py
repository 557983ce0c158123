"""Sliding-mode controller (section "Sliding Mode Controller").

s = e_dot + lambda e;  w = x_d'' + lambda (x_d' - x') - b - k tanh(sigma s)  (eq. main-control-eq);
v = G^T (G G^T)^{-1} w. Since G = T G_b with T invertible, that min-norm v equals
G_b^+ T^{-1} w (NOTES point 3), and T^{-1}(w) is the closed-form inverse dynamics, so the
per-step allocation is one (nv, 6) matvec with G_b^+ computed once per draw.
"""
from typing import NamedTuple

import jax.numpy as jnp

from .. import plant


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
