"""Newton-Euler equations of motion (eqs. positioneq, orient dyn, dyn disturb) and their
input-affine form x_ddot = b(x) + G(x) v (eq. affine), in closed form.

State x = [X, Y, Z, phi, theta, psi, X', Y', Z', phi', theta', psi'] (12,).
"""
import jax.numpy as jnp

from . import configs, frames
from .params import Params


def body_rate(x):
    """omega_B = W(o) o_dot, (3,)."""
    return frames.W(x[3:6]) @ x[9:12]


def rotor_momentum(cfg, p: Params, u):
    """Angular momentum of the propellers in body axes, sum_n J_r s_n omega_n a_n (3,), with a_n
    the rotor axis and s_n its spin sign."""
    axes = configs.rotor_axes(cfg, u)  # (4, 3)
    spin = jnp.asarray(configs.SPIN_SIGN, dtype=u.dtype) * u[0:4]
    return p.J_r * (spin[:, None] * axes).sum(axis=0)


def gyroscopic_moment(cfg, p: Params, x, u):
    """Moment of the spinning propellers on the body, -omega_B x h (rotor and servo
    accelerations neglected)."""
    return -frames.cross(body_rate(x), rotor_momentum(cfg, p, u))


def accelerations_from_wrench(p: Params, x, wrench_B, a_d=None):
    """x_ddot (6,) from the body wrench about the CoG, plus the disturbance a_d (6,)."""
    o, od = x[3:6], x[9:12]
    R = frames.R_O(o)
    p_dd = R.T @ (wrench_B[0:3] / p.m) + jnp.array([0.0, 0.0, -1.0], dtype=x.dtype) * p.g
    w = frames.W(o) @ od
    Jw = p.J * w
    alpha_B = (wrench_B[3:6] - frames.cross(w, Jw)) / p.J
    o_dd = frames.W_inv(o) @ (alpha_B - frames.W_dot_odot(o, od))
    acc = jnp.concatenate([p_dd, o_dd])
    return acc if a_d is None else acc + a_d


def accelerations(cfg, p: Params, x, u, a_d=None, gyroscopic: bool = False):
    """x_ddot (6,) from actuator values u (eq. dyn, with a_d of eq. dyn disturb)."""
    wr = configs.wrench(cfg, p, u)
    if gyroscopic:
        wr = wr.at[3:6].add(gyroscopic_moment(cfg, p, x, u))
    return accelerations_from_wrench(p, x, wr, a_d)


def affine_b(p: Params, x):
    """b(x) (6,): the accelerations with v = 0 (gravity, Coriolis and Euler-rate terms)."""
    return accelerations_from_wrench(p, x, jnp.zeros(6, dtype=x.dtype))


def T_matrix(p: Params, x):
    """T(x) = blkdiag(R_O^T / m, W^{-1} J^{-1}) (6, 6), so that G = T G_b."""
    o = x[3:6]
    top = frames.R_O(o).T / p.m
    bot = frames.W_inv(o) / p.J[None, :]
    z = jnp.zeros((3, 3), dtype=x.dtype)
    return jnp.block([[top, z], [z, bot]])


def affine_G(cfg, p: Params, x):
    """G(x) = T(x) G_b (6, nv)."""
    return T_matrix(p, x) @ configs.G_b(cfg, p)


def state_derivative(p: Params, x, wrench_B, a_d):
    """x_dot = [x_dot_bar; x_ddot_bar] for a body wrench held constant over the step."""
    return jnp.concatenate([x[6:12], accelerations_from_wrench(p, x, wrench_B, a_d)])


def inverse_dynamics(p: Params, x, acc):
    """The body wrench that gives x_ddot = acc, T(x)^{-1} (acc - b(x)), in closed form:
    [m R_O (p_ddot + g e_z); J (W o_ddot + W_dot o_dot) + omega x J omega]. No 1/cos(theta)."""
    o, od = x[3:6], x[9:12]
    Wm = frames.W(o)
    w = Wm @ od
    force = p.m * (frames.R_O(o) @ (acc[0:3] + jnp.array([0.0, 0.0, 1.0], dtype=x.dtype) * p.g))
    moment = p.J * (Wm @ acc[3:6] + frames.W_dot_odot(o, od)) + frames.cross(w, p.J * w)
    return jnp.concatenate([force, moment])
