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


def rotor_momentum_rate(cfg, p: Params, u, u_dot):
    """dh/dt in body axes, sum_n J_r s_n (omega_n' a_n + omega_n a_n'), (3,): rotors speeding
    up, and rotor axes turning with the servos."""
    axes = configs.rotor_axes(cfg, u)
    axes_dot = configs.rotor_axes_rate(cfg, u, u_dot)
    s = jnp.asarray(configs.SPIN_SIGN, dtype=u.dtype)
    return p.J_r * ((s * u_dot[0:4])[:, None] * axes + (s * u[0:4])[:, None] * axes_dot).sum(axis=0)


def gyroscopic_moment(cfg, p: Params, x, u, u_dot):
    """The propellers' full reaction on the body, -(omega_B x h + dh/dt) (3,), body axes.

    From the total angular momentum J omega_B + h of body plus rotors (rotor inertia J_r about
    the spin axis only): d/dt (J omega_B + h) + omega_B x (J omega_B + h) = M_ext. ``u_dot`` holds
    the rotor accelerations and servo rates (from the actuator model)."""
    h = rotor_momentum(cfg, p, u)
    return -(frames.cross(body_rate(x), h) + rotor_momentum_rate(cfg, p, u, u_dot))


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


def accelerations(cfg, p: Params, x, u, a_d=None, u_dot=None):
    """x_ddot (6,) from actuator values u (eq. dyn, with a_d of eq. dyn disturb); with the
    propellers' gyroscopic reaction when ``u_dot`` (actuator rates) is given."""
    wr = configs.wrench(cfg, p, u)
    if u_dot is not None:
        wr = wr.at[3:6].add(gyroscopic_moment(cfg, p, x, u, u_dot))
    return accelerations_from_wrench(p, x, wr, a_d)


def state_derivative_u(cfg, p: Params, Gb, x, u, u_dot, a_d, M_d):
    """x_dot for actuator values u and rates u_dot at one instant (the rollout's RK4 stages):
    body wrench G_b v(u) (``Gb`` = G_b of ``p``, precomputed), the propellers' gyroscopic
    reaction, the external torque M_d (body axes) and the disturbance a_d (eq. dyn disturb)."""
    wr = Gb @ configs.forward(cfg, u)
    moment = wr[3:6] + gyroscopic_moment(cfg, p, x, u, u_dot) + M_d
    return jnp.concatenate([x[6:12], accelerations_from_wrench(p, x, jnp.concatenate([wr[0:3], moment]), a_d)])


def rotor_exchange(cfg, p: Params, x, u_before, u_after):
    """The state after an instantaneous jump of the actuators (no lag): the rotors' momentum
    changes by dh, so the body's changes by -dh (total angular momentum kept):
    omega_B <- omega_B - J^{-1} dh, i.e. o_dot <- o_dot - W^{-1} J^{-1} dh. Zero when u is continuous."""
    dh = rotor_momentum(cfg, p, u_after) - rotor_momentum(cfg, p, u_before)
    return x.at[9:12].add(-(frames.W_inv(x[3:6]) @ (dh / p.J)))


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
