"""PID-based controller with gravity compensation (section "PID-Based Controller").

q^I = k_P (x_d - x) + k_D (x_d' - x') + k_I int (x_d - x) dt   (eq. pid);
q^B = [R_O q_1; W q_2]   (eqs. trans q 1, trans q 2);  w_b = q^B - c_gc  (eq. w Gv);
v = G_b^T (G_b G_b^T)^{-1} w_b  (eq. psudo2).

Anti-windup (not in the paper): conditional integration. While an actuator was clamped during
the last control period, a channel's integral stops growing in the direction of its error
(it may still unwind), so a saturated climb or a strong wind does not charge the integral
that later overshoots. ``anti_windup = 0`` gives the paper's plain integral.

Eq. (trans q 2) prints the y' column as R_y R_x e_2; the y' axis in body coordinates is
R_x R_y e_2 (the middle column of W, eq. omegaxyz), which is what is used here.

On SO(3) (``attitude: so3``, ``wrench_so3``) the rotational channels act on the rotation error
vector in body axes: M = -k_P e_R - k_D e_w + k_I int(-e_R) dt (docs/SO3.md).
"""
from typing import NamedTuple

import jax.numpy as jnp

from .. import frames, quaternion


class PIDGains(NamedTuple):
    kP: jnp.ndarray  # (6,) N/m and N m/rad
    kD: jnp.ndarray  # (6,) N s/m and N m s/rad
    kI: jnp.ndarray  # (6,) N/(m s) and N m/(rad s)
    anti_windup: jnp.ndarray  # (6,) 1: conditional integration while saturated, 0: plain integral


DEFAULT_GAINS = dict(kP=(36.0, 36.0, 36.0, 4.0, 4.0, 6.0), kD=(12.0, 12.0, 12.0, 0.4, 0.4, 0.6),
                     kI=(10.0, 10.0, 10.0, 4.0, 4.0, 6.0), anti_windup=(1.0,) * 6)
Gains = PIDGains
ROBUST_GAIN = None  # no sliding-mode switching gain: bisection (the UIF) is undefined for it
POSITIVE = ("kP", "kD")
SWITCHES = ("anti_windup",)


def init(model):
    """Controller state: the integral of the pose error (6,)."""
    return jnp.zeros(6, dtype=model.nominal.m.dtype)


def _integrate(g, integral, err, dt_c, saturated):
    """The integral with conditional integration (module docstring)."""
    winding = saturated & (g.anti_windup > 0) & (err * integral > 0)
    return integral + jnp.where(winding, 0.0, err * dt_c)


def wrench(model, integral, x, ref, dt_c, saturated=False):
    """Body wrench demanded by the PID-based controller (G_b v = w_b)."""
    g, p = model.gains, model.nominal
    xd, xd_dot, _ = ref
    err = xd - x[0:6]
    integral = _integrate(g, integral, err, dt_c, saturated)
    q = g.kP * err + g.kD * (xd_dot - x[6:12]) + g.kI * integral
    o = frames.trig(x[3:6])
    R = frames.R_O(o)
    c_gc = R @ jnp.array([0.0, 0.0, -1.0], dtype=x.dtype) * (p.m * p.g)  # eq. (grav comp)
    return integral, jnp.concatenate([R @ q[0:3] - c_gc, frames.W(o) @ q[3:6]])


def wrench_so3(model, integral, x, ref, dt_c, saturated=False):
    """The PID-based wrench on x = [p, q, p', omega_B]: force R_O (q_1 + m g e_z) as eq. (pid),
    moment -k_P e_R - k_D e_w + k_I int(-e_R) (module docstring)."""
    g, p = model.gains, model.nominal
    xd, xd_dot, xd_ddot = ref
    q, w = x[3:7], x[10:13]
    r = quaternion.rotation_error(q, w, xd[3:6], xd_dot[3:6], xd_ddot[3:6])
    err = jnp.concatenate([xd[0:3] - x[0:3], -r.e_R])
    integral = _integrate(g, integral, err, dt_c, saturated)
    q1 = g.kP[0:3] * err[0:3] + g.kD[0:3] * (xd_dot[0:3] - x[7:10]) + g.kI[0:3] * integral[0:3]
    moment = g.kP[3:6] * err[3:6] - g.kD[3:6] * r.e_w + g.kI[3:6] * integral[3:6]
    force = quaternion.R_O(q) @ (q1 + jnp.array([0.0, 0.0, 1.0], dtype=x.dtype) * (p.m * p.g))
    return integral, jnp.concatenate([force, moment])
